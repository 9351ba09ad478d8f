"""JSON-safe values: the one conversion of the toolkit's values into what :mod:`json` writes.

Metrics, configurations and documents carry numpy scalars and arrays (a fit's metrics, a
scored run's counts) and paths (a command's options). The rules, in one place:

- a numpy scalar becomes the Python number (or bool, str) it holds (``.item()``), so that
  ``np.float64(0.5)`` and ``0.5`` write the same text;
- a numpy array becomes nested lists (``.tolist()``);
- a path (any ``os.PathLike``) becomes its string;
- dicts (keys turned into strings), lists and tuples (both written as lists) are walked.

:func:`json_value` is the leaf rule alone, for ``json.dumps(..., default=json_value)`` on large
documents (it is called only for the values json cannot write itself); :func:`to_jsonable`
walks a whole value, with an optional ``fallback`` (e.g. ``str``) for leaves no rule covers.

numpy is never imported here: a value can only be a numpy value once numpy is loaded, so the
module costs nothing to a caller that never loads it (``nerflocbench --help``).
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable

__all__ = ["json_value", "to_jsonable"]


def _numpy():
    """The numpy module if some code has imported it, else None (then no value is numpy's)."""
    return sys.modules.get("numpy")


def json_value(value: Any) -> Any:
    """The JSON-writable form of one leaf json cannot write itself: a numpy scalar's
    ``.item()``, a numpy array's ``.tolist()``, a path's string. Raises :class:`TypeError`
    for anything else (the contract of ``json.dumps``'s ``default`` hook)."""
    np = _numpy()
    if np is not None:
        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def to_jsonable(value: Any, fallback: Callable[[Any], Any] | None = None) -> Any:
    """``value`` as plain JSON types: dicts with string keys, lists, str, int, float, bool and
    None, converted by the rules of the module docstring.

    A leaf that no rule covers goes through ``fallback`` (``str``: a command's options are
    recorded whatever their type) or, with ``fallback=None``, raises :class:`TypeError`
    naming its type. Floats keep their value (NaN and infinities too: whether they may be
    written is the writer's choice, ``allow_nan``).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, fallback) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, fallback) for v in value]
    np = _numpy()
    if np is not None and isinstance(value, (np.generic, np.ndarray)):
        return to_jsonable(json_value(value), fallback)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    try:
        return to_jsonable(json_value(value), fallback)
    except TypeError:
        if fallback is None:
            raise
        return fallback(value)
