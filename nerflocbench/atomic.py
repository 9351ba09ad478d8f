"""Atomic file writes: write beside the output under a temporary name, then rename onto it.

Every writer of a finished output (a shard, ``manifest.json``, ``predictions.json``,
``metrics.json``, a track document) goes through :func:`atomic_path`: readers see the old file
or the new one, never a partial one, and a failed write leaves neither a partial output nor a
temporary behind. The temporary's name (:func:`temporary_path`) is unique per process and per
call, so two processes (or threads) writing the same output never write into each other's
temporary: the last rename wins, whole. A writer killed outright (``kill -9``) leaves its
temporary behind; :func:`remove_temporaries` clears those where one writer owns the folder.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "remove_temporaries", "temporary_path",
           "write_json_atomic", "write_text_atomic"]


def temporary_path(path: str | os.PathLike) -> Path:
    """A fresh temporary name in ``path``'s folder: ``<name>.<pid>.<8 hex digits>.tmp``
    (the same folder, so that the final :func:`os.replace` is a rename, never a copy)."""
    path = Path(path)
    return path.with_name(f"{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def remove_temporaries(folder: str | os.PathLike, names: str = "*") -> list[Path]:
    """Remove the temporaries that writers killed mid-write left in ``folder`` for outputs
    whose names match the glob ``names`` (``<name>.<pid>.<hex>.tmp``); returns them. Only for
    a folder nobody else is writing into (e.g. while holding its
    :class:`~nerflocbench.locking.FolderLock`): a live writer's temporary would go too."""
    folder = Path(folder)
    gone = sorted(folder.glob(f"{names}.*.tmp")) if folder.is_dir() else []
    for tmp in gone:
        if tmp.is_dir() and not tmp.is_symlink():     # a keep_name folder
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
    return gone


@contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = False,
                keep_name: bool = False) -> Iterator[Path]:
    """Yield a :func:`temporary_path` for the caller to write; when the block ends normally it
    is renamed onto ``path`` (flushed to disk first with ``fsync=True``); when it raises, the
    temporary is removed and ``path`` is left as it was. The folder must exist.

    ``keep_name=True`` yields a file of ``path``'s own name inside a fresh temporary folder
    instead, for writers whose bytes depend on the name they are given (``torch.save`` names
    its zip archive's records after the file's stem, so a file saved under a temporary name
    differs from one saved under its own)."""
    path = Path(path)
    folder = temporary_path(path) if keep_name else None
    if folder is not None:
        folder.mkdir()
    tmp = folder / path.name if folder is not None else temporary_path(path)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)   # gone already after a successful rename
        if folder is not None:
            folder.rmdir()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``text`` to ``path`` through :func:`atomic_path`; returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_json_atomic(path: str | os.PathLike, doc, **dumps_kwargs) -> Path:
    """``json.dumps(doc, **dumps_kwargs)`` to ``path`` through :func:`atomic_path`. The document
    is serialised before any file is made, so an unserialisable one leaves nothing behind."""
    return write_text_atomic(path, json.dumps(doc, **dumps_kwargs))
