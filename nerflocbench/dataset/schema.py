"""The shard schema: ``data_specs/shard_schema.yaml`` read once, and the checks of arrays and
attributes against it (shapes, dtypes, attribute types), the one definition a shard's writer
(:mod:`.writer`), reader (:mod:`.reader`) and value checks (:mod:`.shard_checks`) share.

Also here: what every shard records of the toolkit's conventions (:data:`CONVENTIONS`), the
density ceiling of stored samples (:data:`SIGMA_MAX`), the class list every shard's
``classes`` attribute starts with (:data:`OBJECTRON_CLASSES`, defined once in
:mod:`nerflocbench.geometry.conventions`), and :class:`ShardError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Mapping

import h5py
import numpy as np
import yaml

from ..errors import NerfLocBenchError
#: Classes every shard's ``classes`` attribute starts with (alphabetical); defined once in
#: :mod:`nerflocbench.geometry.conventions`.
from ..geometry.conventions import OBJECTRON_CLASSES

__all__ = ["OBJECTRON_CLASSES", "SIGMA_MAX", "CONVENTIONS", "ShardError", "Schema",
           "load_schema", "check_arrays", "attribute_problems"]

#: Sigma is clamped to this before storing as float16 (float16 max is 65504).
SIGMA_MAX = 60000.0

CONVENTIONS = {
    "camera": "OpenCV: x right, y down, z forward; intrinsics in pixels, pixel centres at +0.5",
    "world": "the clip's world frame (ARKit for Objectron: +y up), metres",
    "box": "9 keypoints: centre, then the 8 unit-cube corners in Objectron order "
           "(---, --+, -+-, -++, +--, +-+, ++-, +++ for x, y, z)",
    "sigma": "per metre",
    "samples": "rays through pixel centres with unit camera-z direction; slice k is the plane z = t_k",
}


class ShardError(NerfLocBenchError):
    """A shard is missing, malformed, or written with a schema this reader does not know."""


@dataclass(frozen=True)
class Schema:
    version: int
    streams: tuple[str, ...]
    attributes: dict[str, dict]
    datasets: dict[str, dict]  # expanded: one entry per stream

    def dataset_names(self) -> list[str]:
        return list(self.datasets)


@lru_cache(maxsize=1)
def load_schema() -> Schema:
    """The shard schema from ``data_specs/shard_schema.yaml``, with ``{stream}`` expanded."""
    from ..data_specs import spec_path
    raw = yaml.safe_load(spec_path("shard_schema.yaml").read_text())
    streams = tuple(raw["streams"])
    datasets: dict[str, dict] = {}
    for name, spec in raw["datasets"].items():
        for stream in (streams if "{stream}" in name else (None,)):
            datasets[name.format(stream=stream) if stream else name] = dict(spec)
    return Schema(int(raw["schema_version"]), streams, dict(raw["attributes"]), datasets)


def _dtype_ok(expected: str, actual: np.dtype) -> bool:
    if expected == "str":
        return h5py.check_string_dtype(actual) is not None or actual.kind in ("U", "S", "O")
    return np.dtype(expected) == actual


def check_arrays(arrays: Mapping[str, np.ndarray], schema: Schema | None = None) -> dict[str, int]:
    """Check shapes and dtypes of ``arrays`` against the schema; return the dimension sizes.

    Raises :class:`ShardError` listing every problem.
    """
    schema = schema or load_schema()
    dims: dict[str, int] = {}
    problems = []
    for name, spec in schema.datasets.items():
        if name not in arrays:
            problems.append(f"missing dataset {name}")
            continue
        arr = arrays[name]
        shape = tuple(arr.shape)
        want = spec["shape"]
        if len(shape) != len(want):
            problems.append(f"{name}: shape {shape}, schema wants {want}")
            continue
        for size, sym in zip(shape, want):
            if isinstance(sym, int):
                if size != sym:
                    problems.append(f"{name}: shape {shape}, schema wants {want}")
            elif dims.setdefault(sym, size) != size:
                problems.append(f"{name}: dimension {sym} is {size}, elsewhere {dims[sym]}")
        if not _dtype_ok(spec["dtype"], arr.dtype):
            problems.append(f"{name}: dtype {arr.dtype}, schema wants {spec['dtype']}")
    if problems:
        raise ShardError("; ".join(problems))
    return dims


def attribute_problems(attrs: Mapping[str, Any], schema: Schema) -> list[str]:
    """Every attribute of ``schema`` missing from ``attrs`` or not of its type, and a
    ``classes`` attribute not starting with :data:`OBJECTRON_CLASSES`, as ``"<problem>"``
    lines (empty when they conform)."""
    problems = []
    for key, spec in schema.attributes.items():
        if key not in attrs:
            problems.append(f"missing attribute {key}")
            continue
        value = attrs[key]
        kind = spec["type"]
        ok = {"int": lambda v: isinstance(v, (int, np.integer)),
              "float": lambda v: isinstance(v, (float, int, np.floating, np.integer)),
              "str": lambda v: isinstance(v, (str, bytes)),
              "str_list": lambda v: len(v) > 0 and all(isinstance(x, (str, bytes)) for x in v),
              }[kind](value)
        if not ok:
            problems.append(f"attribute {key}: {value!r} is not of type {kind}")
    classes = attrs.get("classes")
    if classes is not None:
        head = tuple(c.decode() if isinstance(c, bytes) else str(c)
                     for c in list(classes)[:len(OBJECTRON_CLASSES)])
        if head != OBJECTRON_CLASSES:
            problems.append("attribute classes must start with the nine Objectron classes in "
                            "alphabetical order")
    return problems
