"""The files of a built benchmark folder: :class:`BenchLayout`, the one definition of where
its manifest, shards, fields and failures are (shard names: :mod:`nerflocbench.names`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..names import clip_shard_name

__all__ = ["BenchLayout"]


@dataclass(frozen=True)
class BenchLayout:
    """The files of a built benchmark folder, the one definition of its layout::

        ROOT/manifest.json                  the manifest (:mod:`.manifest`, its one reader)
        ROOT/shards/<name>.h5               one shard per clip (:func:`~nerflocbench.names.clip_shard_name`)
        ROOT/fields/<name>/field.pt         the clip's fitted NeRF (and its metrics.json)
        ROOT/build_failures.json            clips that failed (``build --keep-going``)

    A manifest entry's ``file`` is the shard's path relative to ROOT (``shards/<name>.h5``);
    the field folder of a shard is named by the shard file's stem.
    """

    root: Path

    MANIFEST_NAME = "manifest.json"
    SHARDS_DIR = "shards"
    FIELDS_DIR = "fields"
    FIELD_NAME = "field.pt"
    FAILURES_NAME = "build_failures.json"

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    @property
    def manifest(self) -> Path:
        return self.root / self.MANIFEST_NAME

    @property
    def shards_dir(self) -> Path:
        return self.root / self.SHARDS_DIR

    @property
    def fields_dir(self) -> Path:
        return self.root / self.FIELDS_DIR

    @property
    def failures(self) -> Path:
        return self.root / self.FAILURES_NAME

    def is_bench(self) -> bool:
        """Whether ROOT holds a manifest (a built, or partly built, benchmark)."""
        return self.manifest.is_file()

    @classmethod
    def shard_file(cls, shard) -> str:
        """The manifest's ``file`` of a shard in ROOT/shards, given its file name or path
        (only the name counts): ``shards/<name>``."""
        return f"{cls.SHARDS_DIR}/{Path(str(shard)).name}"

    def shard_entry_file(self, clip_id: str) -> str:
        """The manifest's ``file`` of ``clip_id``'s shard: ``shards/<clip_shard_name>``."""
        return self.shard_file(clip_shard_name(clip_id))

    def shard_path(self, clip_id: str) -> Path:
        """ROOT/shards/<clip_shard_name(clip_id)>."""
        return self.root / self.shard_entry_file(clip_id)

    def entry_path(self, entry) -> Path:
        """The shard file a manifest entry (a dict with ``file``) names."""
        return self.root / str(entry.get("file", "") if isinstance(entry, dict) else entry)

    def field_dir(self, shard, fields_dir: str | os.PathLike | None = None) -> Path:
        """ROOT/fields/<stem>: the field folder of a shard (its file name, manifest ``file``
        or path; only the stem counts); with ``fields_dir``, ``fields_dir/<stem>`` (the same
        layout outside the bench: ``fit --fields-dir``, ``score --refine-fields``)."""
        return (self.fields_dir if fields_dir is None else Path(fields_dir)) / Path(str(shard)).stem

    def field_path(self, shard, fields_dir: str | os.PathLike | None = None) -> Path:
        """ROOT/fields/<stem>/field.pt of a shard (see :meth:`field_dir`), the one home of a
        field's path."""
        return self.field_dir(shard, fields_dir) / self.FIELD_NAME

    def clip_field_path(self, clip_id: str, fields_dir: str | os.PathLike | None = None) -> Path:
        """ROOT/fields/<stem of clip_shard_name(clip_id)>/field.pt (or under ``fields_dir``)."""
        return self.field_path(clip_shard_name(clip_id), fields_dir)

    def entry_field_path(self, clip_id: str, shard_file: str | None = None,
                         fields_dir: str | os.PathLike | None = None) -> Path:
        """The field of a clip: of its manifest entry's ``shard_file`` when given, else of
        :func:`~nerflocbench.names.clip_shard_name` (see :meth:`field_path`)."""
        return (self.field_path(shard_file, fields_dir) if shard_file
                else self.clip_field_path(clip_id, fields_dir))
