"""Reading one shard: :class:`Shard` (lazy datasets, decoded attributes) and
:func:`open_shard`, which refuses files written with an unknown, older or newer schema version
(:mod:`.schema`) in one line naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from .schema import ShardError, load_schema

__all__ = ["Shard", "open_shard"]


def _attr(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.dtype.kind in ("O", "S", "U"):
        return [v.decode() if isinstance(v, bytes) else str(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


class Shard:
    """Read access to one shard; datasets are read lazily (``shard['views/fine/samples'][i]``).

    Attributes:
        path, attrs (dict, decoded), num_views V, num_objects O, classes (list of str).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise ShardError(f"{self.path}: no such shard")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as exc:
            raise ShardError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        self.attrs = {k: _attr(v) for k, v in self.file.attrs.items()}
        schema = load_schema()
        version = self.attrs.get("schema_version")
        if not isinstance(version, int):
            self.close()
            raise ShardError(f"{self.path}: no schema_version attribute; not a NeRFLocBench shard")
        if version > schema.version:
            self.close()
            raise ShardError(f"{self.path}: written with shard schema version {version}, newer "
                             f"than this toolkit's {schema.version}; upgrade nerflocbench")
        if version < 1:
            self.close()
            raise ShardError(f"{self.path}: unknown shard schema version {version}")
        if version < schema.version:
            self.close()
            raise ShardError(f"{self.path}: written with shard schema version {version}; this "
                             f"toolkit reads version {schema.version} (per-view sample ranges):"
                             f" rebuild the benchmark")

    def __getitem__(self, name: str) -> h5py.Dataset:
        try:
            return self.file[name]
        except KeyError:
            raise ShardError(f"{self.path}: no dataset {name}") from None

    @property
    def num_views(self) -> int:
        return int(self.file["views/frame_index"].shape[0])

    @property
    def num_objects(self) -> int:
        return int(self.file["objects/instance_id"].shape[0])

    @property
    def classes(self) -> list[str]:
        return list(self.attrs["classes"])

    def categories(self) -> list[str]:
        return [c.decode() if isinstance(c, bytes) else str(c)
                for c in self.file["objects/category"][()]]

    def read_view(self, i: int, names: list[str] | None = None) -> dict[str, np.ndarray]:
        """All (or the named) per-view datasets of view ``i`` as numpy arrays."""
        names = names or [n for n in load_schema().datasets if n.startswith("views/")]
        out = {}
        for n in names:
            ds = self.file[n]
            out[n] = ds[i]
        return out

    def close(self) -> None:
        try:
            self.file.close()
        except Exception:  # noqa: BLE001 - closing a half-open file must not mask the real error
            pass

    def __enter__(self) -> "Shard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_shard(path: str | os.PathLike) -> Shard:
    """Open a shard for reading; refuses unknown or newer schema versions with a clear message."""
    return Shard(path)
