"""The JSON Schemas of ``data_specs/`` (predictions, metrics, nerfstudio objects), checked with
the ``jsonschema`` package.

A document is validated by the validator its schema's ``$schema`` names (draft 2020-12), with
stricter JSON types than the standard ones, so that what passes can be used without further
checks:

- ``number``: an int or float that is finite (no NaN or infinity, which Python's ``json``
  reads) and within float range (``10**400`` is no number); ``true`` is never a number;
- ``integer``: an int (not ``1.0``, not ``true``) within float range;
- ``string``: printable (no NUL or other control characters).

A deviation is reported as one line ``"<where>: <path>: <problem>"``, ``<path>`` being
jsonschema's path of the error (``views[3].boxes[0].corners``; an entry of a predictions file
also names its shard and view), ``<problem>`` the first error found, in words the toolkit
uses everywhere (``missing key 'score'``, ``expected 8 items, got 7``, ``expected number,
got string``, ``non-finite number nan``, ``-1 is below the minimum 0``).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from typing import Mapping

import jsonschema
import numpy as np
from jsonschema import validators

from .errors import NerfLocBenchError

__all__ = ["load_json_schema", "first_problem", "validate_against_schema"]

_FLOAT_MAX = 1.7976931348623157e308


@lru_cache(maxsize=None)
def load_json_schema(name: str) -> dict:
    """A JSON Schema of ``data_specs/`` (``predictions.schema.json``, ``metrics.schema.json``,
    ``nerfstudio_objects.schema.json``)."""
    from .data_specs import spec_path
    return json.loads(spec_path(name).read_text())


# ------------------------------------------------------------------------- the strict types
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(checker, v) -> bool:
    if _is_int(v):
        return abs(v) <= _FLOAT_MAX
    return isinstance(v, float) and math.isfinite(v)


def _is_integer(checker, v) -> bool:
    return _is_int(v) and abs(v) <= _FLOAT_MAX


def _is_string(checker, v) -> bool:
    return isinstance(v, str) and v.isprintable()


def _json_type(v) -> str:
    """The JSON type of a Python value, by its kind alone (finiteness, range not considered)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "array"
    if isinstance(v, dict):
        return "object"
    return type(v).__name__


# ---------------------------------------------------------------------- a fast path for arrays
def _numeric_shape(schema: Mapping) -> tuple[int, ...] | None:
    """Shape of a fixed-size nested array of numbers described by ``schema``, else None."""
    shape = []
    s = schema
    while isinstance(s, Mapping) and s.get("type") == "array":
        lo, hi = s.get("minItems"), s.get("maxItems")
        if lo is None or lo != hi or not isinstance(s.get("items"), Mapping):
            return None
        shape.append(int(lo))
        s = s["items"]
    if not isinstance(s, Mapping) or s.get("type") != "number" or not shape or \
            set(s) - {"type", "description"}:
        return None
    return tuple(shape)


def _holds_bool(value) -> bool:
    """Whether a nested list holds a JSON ``true`` / ``false`` anywhere."""
    return any(_holds_bool(v) if isinstance(v, list) else isinstance(v, bool) for v in value)


def _conforms_fast(instance, shape: tuple[int, ...]) -> bool:
    """Whether ``instance`` is a nested list of that shape of finite numbers (one numpy
    conversion instead of one validation per number; e.g. a box's 8 x 3 corners)."""
    try:
        arr = np.asarray(instance)
    except (ValueError, TypeError, OverflowError):
        return False
    return (arr.shape == shape and arr.dtype.kind in "iuf" and bool(np.isfinite(arr).all())
            and not _holds_bool(instance))     # (numpy reads true among numbers as 1.0)


def _make_validator_class(schema: Mapping):
    """The validator class of ``schema``'s draft with the strict types and the fast path."""
    base = validators.validator_for(schema)
    checker = base.TYPE_CHECKER.redefine_many({
        "number": _is_number, "integer": _is_integer, "string": _is_string})
    items = base.VALIDATORS["items"]

    def fast_items(validator, value, instance, schema_):
        shape = _numeric_shape(schema_)
        if shape is not None and isinstance(instance, list) and _conforms_fast(instance, shape):
            return
        yield from items(validator, value, instance, schema_)

    return validators.extend(base, validators={"items": fast_items}, type_checker=checker)


@lru_cache(maxsize=None)
def _validator(name: str):
    schema = load_json_schema(name)
    return _make_validator_class(schema)(schema)


# ------------------------------------------------------------------------------- the messages
def _path(error: jsonschema.ValidationError, doc) -> str:
    """jsonschema's path of ``error`` (``views[0].boxes[1].corners``), a list entry that is
    an object with a ``shard`` labelled with its shard and view."""
    out = ""
    node = doc
    for elem in error.absolute_path:
        try:
            node = node[elem]
        except (KeyError, IndexError, TypeError):
            node = None
        if isinstance(elem, int):
            out += f"[{elem}]"
            if isinstance(node, dict) and "shard" in node:
                out += f" (shard {node.get('shard')!r}, view {node.get('view')!r})"
        else:
            out += f".{elem}" if out else str(elem)
    return out


def _problem(error: jsonschema.ValidationError) -> str:
    """The one-line problem of a jsonschema error, in the toolkit's words."""
    kind, want, value, schema = error.validator, error.validator_value, error.instance, \
        error.schema
    if kind == "type":
        allowed = [want] if isinstance(want, str) else list(want)
        have = _json_type(value)
        if have in allowed or (have == "integer" and "number" in allowed):
            if isinstance(value, float):
                return f"non-finite number {value}"
            if isinstance(value, int):
                return f"integer out of range ({len(str(abs(value)))} digits)"
            if isinstance(value, str):
                return f"string holds a non-printable character ({value!r:.60})"
        if have == "number" and not math.isfinite(value) and "integer" in allowed:
            return f"non-finite number {value}"
        return f"expected {' or '.join(allowed)}, got {have}"
    if kind == "required":
        missing = [k for k in want if isinstance(value, dict) and k not in value]
        return f"missing key {missing[0]!r}" if missing else error.message
    if kind in ("minItems", "maxItems"):
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        expected = f"{lo}" if lo == hi else f"{lo or 0} to {hi if hi is not None else 'any'}"
        return f"expected {expected} items, got {len(value)}"
    if kind == "minimum":
        return f"{value} is below the minimum {want}"
    if kind == "exclusiveMinimum":
        return f"{value} must be above {want}"
    if kind == "maximum":
        return f"{value} is above the maximum {want}"
    if kind == "exclusiveMaximum":
        return f"{value} must be below {want}"
    return " ".join(error.message.split())[:200]


def first_problem(doc, schema: Mapping | str) -> str | None:
    """The first deviation of ``doc`` from ``schema`` (a dict or a ``data_specs`` file name)
    as ``"path: problem"`` (just ``"problem"`` at the top level), or None when it conforms."""
    if isinstance(schema, str):
        validator = _validator(schema)
    else:
        validator = _make_validator_class(schema)(schema)
    error = next(iter(validator.iter_errors(doc)), None)
    if error is None:
        return None
    path, problem = _path(error, doc), _problem(error)
    return f"{path}: {problem}" if path else problem


def validate_against_schema(doc, schema: Mapping | str, where: str,
                            error: type[Exception] = NerfLocBenchError) -> None:
    """Raise ``error`` with one line ``"where: path: problem"`` at the first deviation of
    ``doc`` from ``schema`` (a dict or a ``data_specs`` file name); see the module docstring
    for the types and the words."""
    problem = first_problem(doc, schema)
    if problem:
        raise error(f"{where}: {problem}")
