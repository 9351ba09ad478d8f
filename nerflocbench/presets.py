"""Named presets, one mechanism for every kind: a :class:`PresetTable` of frozen dataclasses.

Each kind of named configuration (the NeRF fit presets of ``nerflocbench/nerf/presets.py``,
the build presets of ``nerflocbench/dataset/build_config.py``, the training presets of
``nerflocbench/training/config.py``, the demo's suites of ``nerflocbench/demo.py``) is one
table: a name -> frozen dataclass instance mapping, in the order the presets are listed (the
order error messages name them in). The same three operations serve every kind:

- :meth:`PresetTable.get`: a preset by name (or an instance of the kind, returned as it is);
  an unknown name is a one-line :class:`~nerflocbench.errors.NerfLocBenchError` naming the
  known ones;
- :meth:`PresetTable.with_overrides`: a preset with some fields replaced
  (:func:`dataclasses.replace`, no value converted, so that whatever a hash reads of it is
  what the caller gave); a field the dataclass does not have, or a value of a type its
  annotation excludes, is a one-line error naming the field and the known ones;
- :meth:`PresetTable.names`: the names, in order.

A table is a mapping (``table[name]``, ``name in table``, iteration over the names), so
code that indexed the plain dicts the presets used to be keeps working. Setting an entry
(registering a preset, or a test patching one) accepts only an instance of the table's
dataclass whose name field is the key.

Imports only :mod:`nerflocbench.errors` (foundation layer).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterator, Mapping, MutableMapping
from typing import Any, Generic, TypeVar

from .errors import NerfLocBenchError

__all__ = ["PresetTable"]

P = TypeVar("P")
_NO_DEFAULT = object()


def _type_name(hint) -> str:
    """``hint`` as written in the dataclass (``int``, ``float | None``, ``tuple[int, ...]``)."""
    if isinstance(hint, type) and typing.get_origin(hint) is None:
        return "None" if hint is type(None) else hint.__name__
    return str(hint).replace("typing.", "")


def _accepts(value, hint) -> bool:
    """Whether ``value`` is of the type ``hint`` says. ``int`` is no ``bool``, ``float``
    takes an ``int`` (never a ``bool``), a tuple's items are checked where its annotation
    gives them; an annotation this does not read (a generic it does not know, a string)
    accepts anything."""
    if hint is Any:
        return True
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is tuple or origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_accepts(v, args[0]) for v in value)
        if args and args != ((),):
            return len(value) == len(args) and all(map(_accepts, value, args))
        return True
    if origin is not None:
        base = origin if isinstance(origin, type) else None
        return base is None or isinstance(value, base)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True


class PresetTable(MutableMapping, Generic[P]):
    """The named presets of one kind: instances of the frozen dataclass ``cls``.

    Args:
        kind: what a preset of the table is called in messages (``"fit preset"``, ``"suite"``).
        cls: the dataclass every preset is an instance of.
        presets: name -> instance, in the order they are listed; each instance's
            ``name_field`` must equal its name.
        name_field: the field that holds a preset's own name (``name``; the demo's suites
            ``suite``).
    """

    def __init__(self, kind: str, cls: type[P], presets: Mapping[str, P], *,
                 name_field: str = "name"):
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{kind}: {cls!r} is not a dataclass")
        self.kind = kind
        self.cls = cls
        self.name_field = name_field
        self._presets: dict[str, P] = {}
        for name, preset in presets.items():
            self[name] = preset

    # ------------------------------------------------------------------ the mapping
    def __getitem__(self, name: str) -> P:
        return self._presets[name]

    def __setitem__(self, name: str, preset: P) -> None:
        if not isinstance(preset, self.cls):
            raise TypeError(f"{self.kind} {name!r}: a preset must be a {self.cls.__name__}, "
                            f"got {type(preset).__name__}")
        own = getattr(preset, self.name_field)
        if own != name:
            raise ValueError(f"{self.kind} {name!r}: its {self.name_field} is {own!r}")
        self._presets[name] = preset

    def __delitem__(self, name: str) -> None:
        del self._presets[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._presets)

    def __len__(self) -> int:
        return len(self._presets)

    def __repr__(self) -> str:
        return f"PresetTable({self.kind!r}, {', '.join(self._presets)})"

    # ------------------------------------------------------------------ the operations
    def names(self) -> tuple[str, ...]:
        """The presets' names, in the order they are listed."""
        return tuple(self._presets)

    def get(self, preset, default=_NO_DEFAULT):
        """The preset named ``preset``, or ``preset`` itself when it is an instance of the
        table's dataclass. An unknown name is a one-line :class:`NerfLocBenchError` listing
        the known ones, unless a ``default`` is given (then returned, as a mapping's
        ``get`` does)."""
        if isinstance(preset, self.cls):
            return preset
        if isinstance(preset, str) and preset in self._presets:
            return self._presets[preset]
        if default is not _NO_DEFAULT:
            return default
        raise NerfLocBenchError(f"unknown {self.kind} {preset!r}; choose one of "
                                f"{', '.join(self._presets)}")

    def with_overrides(self, preset, **overrides) -> P:
        """:meth:`get`'s preset with the fields ``overrides`` names set to its values (the
        same instance when there are none). A key that is no field of the dataclass, or a
        value its annotation excludes, is a one-line :class:`NerfLocBenchError` naming the
        field and the known ones; values are stored as given, never converted."""
        p = self.get(preset)
        if not overrides:
            return p
        known = [f.name for f in dataclasses.fields(self.cls) if f.init]
        label = f"{self.kind} {getattr(p, self.name_field)!r}"
        unknown = [k for k in overrides if k not in known]
        if unknown:
            raise NerfLocBenchError(f"{label}: unknown field(s) {', '.join(map(repr, unknown))};"
                                    f" known: {', '.join(known)}")
        hints = typing.get_type_hints(self.cls)
        for key, value in overrides.items():
            hint = hints.get(key, Any)
            if not _accepts(value, hint):
                raise NerfLocBenchError(f"{label}: {key} must be {_type_name(hint)}, got "
                                        f"{value!r} ({type(value).__name__})")
        return dataclasses.replace(p, **overrides)
