"""Writing one shard: samples as stored (:func:`store_samples`) and the atomic, schema-checked
:func:`write_shard`.

Storage choices (measured with ``benchmarks/shard_storage.py`` and ``benchmarks/shard_read.py``):

- ``samples`` are float16 (rgb in [0, 1] loses nothing a network sees; sigma is clamped to
  ``[0, sigma_max]`` with ``sigma_max`` = :data:`~.schema.SIGMA_MAX` per metre, inside
  float16's range), one HDF5 chunk per view and stream, so reading a view is one chunk read;
- no compression: a fitted field's density is small but rarely exactly 0, so LZF saves
  nearly nothing and gzip a little, while both slow every read of the data loader, every
  epoch (figures: README, "Measurements behind the defaults");
- no pickled objects anywhere: strings are stored as UTF-8 variable-length HDF5 strings.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .. import __version__
from ..atomic import atomic_path
from .schema import CONVENTIONS, SIGMA_MAX, ShardError, attribute_problems, check_arrays, load_schema

__all__ = ["store_samples", "write_shard"]


def store_samples(samples) -> np.ndarray:
    """Samples (..., 4) rgb + sigma as stored: rgb clipped to [0, 1], sigma to [0, SIGMA_MAX]
    (NaN -> 0, +inf -> SIGMA_MAX), float16."""
    s = np.array(samples, dtype=np.float32)
    s = np.nan_to_num(s, nan=0.0, posinf=SIGMA_MAX, neginf=0.0)
    s[..., :3] = np.clip(s[..., :3], 0.0, 1.0)
    s[..., 3] = np.clip(s[..., 3], 0.0, SIGMA_MAX)
    return s.astype(np.float16)


def write_shard(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                attrs: Mapping[str, Any]) -> Path:
    """Write one shard atomically: to a temporary beside ``path`` (unique per process and call,
    :func:`nerflocbench.atomic.atomic_path`), flushed to disk, then renamed into place; a failed
    write leaves no temporary and no partial shard.

    Args:
        arrays: every dataset of the schema, by path (``views/fine/samples`` ...). ``samples``
            may be given as float32; sigma is clamped to [0, SIGMA_MAX] and stored as float16.
        attrs: every attribute of the schema except ``schema_version`` and ``toolkit_version``,
            which the writer sets, and ``conventions`` / ``sigma_max`` (defaults provided).
    """
    schema = load_schema()
    path = Path(path)
    arrays = dict(arrays)
    for stream in schema.streams:
        key = f"views/{stream}/samples"
        if key in arrays and np.asarray(arrays[key]).dtype != np.float16:
            arrays[key] = store_samples(arrays[key])
    for name, spec in schema.datasets.items():
        if name not in arrays:
            continue
        if spec["dtype"] == "str":
            arrays[name] = np.asarray([str(v) for v in arrays[name]], dtype=str)
        else:
            arrays[name] = np.asarray(arrays[name]).astype(spec["dtype"], copy=False)
    check_arrays(arrays, schema)
    full_attrs = {"conventions": json.dumps(CONVENTIONS, sort_keys=True), "sigma_max": SIGMA_MAX,
                  **dict(attrs), "schema_version": schema.version,
                  "toolkit_version": __version__}
    problems = attribute_problems(full_attrs, schema)
    if problems:
        raise ShardError(f"{path.name}: " + "; ".join(problems))

    path.parent.mkdir(parents=True, exist_ok=True)
    str_dtype = h5py.string_dtype(encoding="utf-8")
    with atomic_path(path, fsync=True) as tmp, h5py.File(tmp, "w") as f:
        for key, value in full_attrs.items():
            if isinstance(value, (list, tuple)):
                f.attrs.create(key, [str(v) for v in value], dtype=str_dtype)
            else:
                f.attrs[key] = value
        for name, spec in schema.datasets.items():
            arr = arrays[name]
            if spec["dtype"] == "str":
                f.create_dataset(name, data=[str(v) for v in arr], dtype=str_dtype)
                continue
            kwargs = {}
            if arr.ndim >= 3 and arr.shape[0] > 0 and arr.size > 4096:
                kwargs = {"chunks": (1,) + arr.shape[1:]}
            f.create_dataset(name, data=arr, **kwargs)
        f.flush()
    return path
