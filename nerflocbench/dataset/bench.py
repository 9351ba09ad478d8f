"""A built benchmark, opened once: :class:`Bench`.

Every command and API function that reads a benchmark takes a :class:`Bench` (or a path,
turned into one once at the top with :meth:`Bench.of`) and hands it down, so that one run reads
``manifest.json`` once (:func:`~.manifest.load_manifest`, the one reader), verifies it once per
need (:func:`~.verify.verify_bench`, the one verification: a later call asking for no more
splits and no more checks than an earlier one is answered without checking again), and keeps
what the readers derive from it: its layout (:class:`~.layout.BenchLayout`), the manifest
dict and its hashes, the split lists, the shard entries, and whatever a reader above asks it
to remember (:meth:`Bench.memo`: the ground truth of a split, loaded on first use).

A :class:`Bench` is a path too (``os.PathLike``, ``str(bench)`` is its folder as given), so a
function that still takes a folder accepts one unchanged. What it remembers is what it read
when opened: a benchmark rebuilt on disk is read again by opening a new one.
"""

from __future__ import annotations

import hashlib
import os
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Iterable

from ..errors import NerfLocBenchError
from .layout import BenchLayout
from .manifest import load_manifest, manifest_doc_hash
from .schema import ShardError
from .verify import verify_bench

__all__ = ["Bench"]


class Bench(os.PathLike):
    """A benchmark folder with its manifest read once (see the module docstring).

    Attributes:
        root: the folder (``Path``, as given); layout: its :class:`~.layout.BenchLayout`;
        manifest: the manifest dict as read (never re-read; do not change it).
    """

    def __init__(self, root: str | os.PathLike, manifest: dict, raw: bytes):
        """Use :meth:`open`, :meth:`read` or :meth:`of`; ``raw`` are the manifest file's bytes
        that ``manifest`` was parsed from."""
        self.layout = BenchLayout(root)
        self.root = self.layout.root
        self.manifest = manifest
        self._raw = raw
        self._verified: list[tuple[frozenset | None, bool]] = []   # (splits or all, checksums)
        self._memo: dict[Any, Any] = {}

    # ---------------------------------------------------------------- opening
    @classmethod
    def read(cls, path: str | os.PathLike) -> "Bench":
        """The benchmark at ``path`` with its manifest read, not verified yet (the torch
        dataset's way: it reads what it is given; the readers above verify what they read
        through :meth:`verify`).

        Raises:
            ShardError: one line, when the manifest is missing, not JSON or not an object (the
                lines :func:`~.verify.verify_bench` gives for them).
        """
        try:
            doc, raw = load_manifest(path)
        except ShardError:
            raise
        except NerfLocBenchError as exc:
            raise ShardError(str(exc)) from None
        return cls(path, doc, raw)

    @classmethod
    def open(cls, path: str | os.PathLike, splits: Iterable[str] | None = None, *,
             checksums: bool = True) -> "Bench":
        """The benchmark at ``path``, read once and verified for ``splits`` (None: every shard)
        with or without the shards' ``checksums`` (:meth:`verify`).

        Raises:
            ShardError: one line naming the file and its first problem (a missing or unreadable
                manifest included), as :func:`~.verify.verify_bench` gives it.
        """
        return cls.read(path).verify(splits, checksums=checksums)

    @classmethod
    def of(cls, bench: "Bench | str | os.PathLike", splits: Iterable[str] | None = None, *,
           checksums: bool = False, verify: bool = True) -> "Bench":
        """``bench`` itself when it is a :class:`Bench` (verified for ``splits`` when
        ``verify``, which costs nothing when an earlier verification covers them), else the
        benchmark at that path, opened once: :meth:`open` when ``verify``, else :meth:`read`.
        The checksums are off by default: the commands verify them at the top
        (:func:`~.verify.verify_bench`'s ``checksums``)."""
        if isinstance(bench, Bench):
            return bench.verify(splits, checksums=checksums) if verify else bench
        return cls.open(bench, splits, checksums=checksums) if verify else cls.read(bench)

    def verify(self, splits: Iterable[str] | None = None, *, checksums: bool = True) -> "Bench":
        """Run :func:`~.verify.verify_bench` on the manifest read (never read again) for the
        shards with views in ``splits`` (None: every shard), unless an earlier verification of
        this object covered them (every shard, or a superset of the splits) with at least
        these checks; return self.

        Raises:
            ShardError: one line naming the file and the problem, the first found.
        """
        want = None if splits is None else frozenset(splits)
        for done, summed in self._verified:
            if (done is None or (want is not None and want <= done)) and (summed or not checksums):
                return self
        verify_bench(self.root, None if want is None else sorted(want), checksums=checksums,
                     manifest=self.manifest)
        self._verified.append((want, bool(checksums)))
        return self

    # ---------------------------------------------------------------- what it holds
    @property
    def opened_manifest(self) -> tuple[dict, bytes]:
        """(manifest, the file's bytes) as read when opened: what
        :func:`~.manifest.load_manifest` returns for this object instead of reading again."""
        return self.manifest, self._raw

    @cached_property
    def manifest_hash(self) -> str:
        """:func:`~.manifest.manifest_doc_hash` of the manifest (the hash runs record)."""
        return manifest_doc_hash(self.manifest)

    @cached_property
    def manifest_file_hash(self) -> str:
        """sha256 (hex) of the manifest file's bytes as read (what older runs recorded)."""
        return hashlib.sha256(self._raw).hexdigest()

    @property
    def config(self) -> dict | None:
        """The build configuration (the manifest's ``config``)."""
        return self.manifest.get("config")

    @property
    def config_hash(self) -> str | None:
        """The build configuration's hash (the manifest's ``config_hash``)."""
        return self.manifest.get("config_hash")

    @property
    def schema_version(self):
        """The shard schema version the manifest names."""
        return self.manifest.get("schema_version")

    @property
    def splits(self) -> dict[str, list[str]]:
        """Clip ids per clip split (``train``, ``val``, ``test-scenes``), as the manifest lists
        them."""
        return self.manifest.get("splits") or {}

    @property
    def entries(self) -> list[dict]:
        """The shard entries (the manifest's ``shards``), in manifest order."""
        return self.manifest.get("shards") or []

    @cached_property
    def files(self) -> dict[str, str]:
        """clip id -> its entry's ``file`` (relative to :attr:`root`)."""
        return {e["clip_id"]: e["file"] for e in self.entries}

    def shard_file(self, clip_id: str) -> str:
        """The ``file`` of ``clip_id``'s shard: its entry's, else the one
        :class:`~.layout.BenchLayout` names it by."""
        return self.files.get(clip_id, self.layout.shard_entry_file(clip_id))

    def shard_path(self, clip_id: str) -> Path:
        """The shard file of ``clip_id`` (see :meth:`shard_file`)."""
        return self.root / self.shard_file(clip_id)

    def field_path(self, clip_id: str, fields_dir: str | os.PathLike | None = None) -> Path:
        """``ROOT/fields/<stem of its shard file>/field.pt`` (or under ``fields_dir``) of
        ``clip_id`` (:meth:`~.layout.BenchLayout.entry_field_path`)."""
        return self.layout.entry_field_path(clip_id, self.files.get(clip_id), fields_dir)

    def memo(self, key, make: Callable[[], Any]):
        """``make()``, computed on the first call with ``key`` and remembered on this object
        (e.g. a split's ground truth); callers must not change what it returns."""
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    # ---------------------------------------------------------------- a path too
    def __fspath__(self) -> str:
        return os.fspath(self.root)

    def __str__(self) -> str:
        return str(self.root)

    def __repr__(self) -> str:
        return f"Bench({str(self.root)!r})"
