"""JSON Schemas of ``data_specs/`` checked by hand (the subset the toolkit's schemas use).

``jsonschema`` is not a dependency; the schema files stay standard JSON Schema, so other tools
can validate against them too. Checked keywords: ``type`` (also lists of types), ``required``,
``properties``, ``items``, ``minItems`` / ``maxItems``, ``minimum`` / ``exclusiveMinimum``;
every number must also be finite (an integer within float range; ``true`` is never a number)
and every string printable (no NUL or other control characters).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from typing import Mapping

import numpy as np

from .errors import NerfLocBenchError


@lru_cache(maxsize=None)
def load_json_schema(name: str) -> dict:
    """A JSON Schema of ``data_specs/`` (``predictions.schema.json``, ``metrics.schema.json``)."""
    from .data_specs import spec_path
    return json.loads(spec_path(name).read_text())


_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def _type_name(v) -> str:
    for name in ("null", "boolean", "integer", "number", "string", "array", "object"):
        if _TYPES[name](v):
            return name
    return type(v).__name__


def _numeric_shape(schema: Mapping) -> tuple[int, ...] | None:
    """Shape of a fixed-size nested array of numbers described by ``schema``, else None."""
    shape = []
    s = schema
    while s.get("type") == "array":
        lo, hi = s.get("minItems"), s.get("maxItems")
        if lo is None or lo != hi or "items" not in s:
            return None
        shape.append(int(lo))
        s = s["items"]
    if s.get("type") != "number" or not shape or set(s) - {"type", "description"}:
        return None
    return tuple(shape)


_FLOAT_MAX = 1.7976931348623157e308


def _holds_bool(value) -> bool:
    """Whether a nested list holds a JSON ``true`` / ``false`` anywhere."""
    return any(_holds_bool(v) if isinstance(v, list) else isinstance(v, bool) for v in value)


def _entry_label(path: str, item) -> str:
    if isinstance(item, dict) and "shard" in item:
        return f"{path} (shard {item.get('shard')!r}, view {item.get('view')!r})"
    return path


def _check(value, schema: Mapping, path: str) -> str | None:
    """First problem of ``value`` against ``schema`` as ``"path: problem"``, or None."""
    types = schema.get("type")
    if types is not None:
        allowed = [types] if isinstance(types, str) else list(types)
        if not any(_TYPES[t](value) for t in allowed):
            return f"{path}: expected {' or '.join(allowed)}, got {_type_name(value)}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{path}: non-finite number {value}"
    if _TYPES["integer"](value) and abs(value) > _FLOAT_MAX:    # e.g. 10**400: no float
        return f"{path}: integer out of range ({len(str(abs(value)))} digits)"
    if isinstance(value, str) and not value.isprintable():
        return f"{path}: string holds a non-printable character ({value!r:.60})"
    if _TYPES["number"](value):
        if "minimum" in schema and value < schema["minimum"]:
            return f"{path}: {value} is below the minimum {schema['minimum']}"
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            return f"{path}: {value} must be above {schema['exclusiveMinimum']}"
    if isinstance(value, list):
        shape = _numeric_shape(schema)
        if shape is not None:  # fast path: one numpy conversion for e.g. 8 x 3 corners
            try:
                arr = np.asarray(value)
            except (ValueError, TypeError):
                arr = None
            if (arr is not None and arr.shape == shape and arr.dtype.kind in "iuf"
                    and np.isfinite(arr).all() and not _holds_bool(value)):
                return None       # (true among numbers becomes 1.0 in numpy: slow path)
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        if lo is not None and len(value) < lo or hi is not None and len(value) > hi:
            want = f"{lo}" if lo == hi else f"{lo or 0} to {hi if hi is not None else 'any'}"
            return f"{path}: expected {want} items, got {len(value)}"
        items = schema.get("items")
        if items is not None:
            for i, item in enumerate(value):
                problem = _check(item, items, _entry_label(f"{path}[{i}]", item))
                if problem:
                    return problem
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                return f"{path}: missing key {key!r}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                problem = _check(value[key], sub, f"{path}.{key}" if path else key)
                if problem:
                    return problem
    return None


def first_problem(doc, schema: Mapping | str) -> str | None:
    """The first deviation of ``doc`` from ``schema`` (a dict or a ``data_specs`` file name)
    as ``"path: problem"``, or None when it conforms."""
    if isinstance(schema, str):
        schema = load_json_schema(schema)
    problem = _check(doc, schema, "")
    if problem and problem.startswith(":"):
        problem = problem.lstrip(": ")
    return problem


def validate_against_schema(doc, schema: Mapping | str, where: str,
                            error: type[Exception] = NerfLocBenchError) -> None:
    """Raise ``error`` with one line ``"where: path: problem"`` at the first deviation of
    ``doc`` from ``schema`` (a dict or a ``data_specs`` file name). Checks ``type`` (also
    lists of types), ``required``, ``properties``, ``items``, ``minItems`` / ``maxItems``,
    ``minimum`` / ``exclusiveMinimum``, and that every number is finite."""
    problem = first_problem(doc, schema)
    if problem:
        raise error(f"{where}: {problem}")


