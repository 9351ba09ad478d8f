"""The method registry: every trainable method in one table, imported on first use.

A method is a name with a build function ``build(options, info) -> nn.Module`` and the model
options it reads. :data:`METHOD_TABLE` declares every method of the toolkit as import paths
(``"module:attribute"``); nothing registers itself by being imported, and a method's module is
imported the first time its builder or its options are asked for (so importing the trainer
imports no baseline, and importing a baseline imports no trainer).

``build(options, info)`` gets ``options`` (those of the run's ``model`` dict it reads: the
preset's, the overrides, and ``modality``, ``streams``, ``fusion``, ``head``) and ``info``
(``num_samples`` N, ``height`` H, ``width`` W, ``num_classes`` from the benchmark). The
``options`` path names either a class with an ``option_names()`` class method (a method's
typed config, such as :class:`~nerflocbench.model.nerfloc.NeRFLocConfig`) or an iterable of
names.

:data:`METHODS` (name -> build function) and :data:`METHOD_OPTIONS` (name -> frozenset of the
option names, or None for a method that declared none) are mappings over the table;
:func:`register_method` adds a method at run time (tests, experiments) to both.
"""

from __future__ import annotations

import importlib
from collections.abc import MutableMapping
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from ..errors import NerfLocBenchError, one_line


@dataclass(frozen=True)
class MethodEntry:
    """One row of :data:`METHOD_TABLE`: import paths ``"module:attribute"``."""

    #: The build function ``build(options, info) -> nn.Module``.
    build: str
    #: A config class with ``option_names()``, or an iterable of option names.
    options: str


#: Every method of the toolkit. ``nerfloc-paper`` is the paper's own design (RA-L 2023) on the
#: same network code (its design choices: :data:`~.config.METHOD_PRESETS`).
METHOD_TABLE: dict[str, MethodEntry] = {
    "nerfloc": MethodEntry("nerflocbench.model.nerfloc:build_nerfloc",
                           "nerflocbench.model.nerfloc:NeRFLocConfig"),
    "nerfloc-paper": MethodEntry("nerflocbench.model.nerfloc:build_nerfloc",
                                 "nerflocbench.model.nerfloc:NeRFLocConfig"),
    "3detr": MethodEntry("nerflocbench.baselines.threedetr:build_3detr",
                         "nerflocbench.baselines.threedetr:ThreeDETRConfig"),
    "cdpn": MethodEntry("nerflocbench.baselines.cdpn:build_cdpn",
                        "nerflocbench.baselines.cdpn:CDPNConfig"),
    "detr3d": MethodEntry("nerflocbench.baselines.detr3d:build_detr3d",
                          "nerflocbench.baselines.detr3d:DETR3DConfig"),
}

#: A method's modality when none is asked: NeRF-Loc's headline row uses the samples X alone
#: (the paper's Table 1 equals the X row of its modality table); the baselines all three.
DEFAULT_MODALITY = {"nerfloc": "X", "nerfloc-paper": "X"}
FALLBACK_MODALITY = "X+C+D"
#: Model options every run stores whatever its method (leaderboards and reports read them):
#: set by ``TrainConfig``'s own fields (``--modality``, ``--streams``, ``--fusion``,
#: ``--head``), never by ``model_overrides``. A method reads those it declares.
RUN_OPTIONS = ("modality", "streams", "fusion", "head")


def default_modality(method: str) -> str:
    """The modality ``method`` trains on when none is given (see :data:`DEFAULT_MODALITY`)."""
    return DEFAULT_MODALITY.get(method, FALLBACK_MODALITY)


def _resolve(path: str, method: str) -> Any:
    """The attribute an import path ``"module:attr.attr"`` names; a module that fails to
    import is a one-line :class:`NerfLocBenchError` naming the method."""
    module, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise NerfLocBenchError(f"cannot load method {method!r} ({module}): "
                                f"{one_line(exc)}") from exc
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _option_set(declared: Any) -> frozenset[str]:
    names = declared.option_names() if hasattr(declared, "option_names") else declared
    return frozenset(names)


class _TableView(MutableMapping):
    """A dict over :data:`METHOD_TABLE`: a table row is resolved by ``load(name)`` on first
    access; entries set at run time win over the table, deleted ones hide it."""

    def __init__(self, load: Callable[[str], Any]):
        self._load = load
        self._values: dict[str, Any] = {}
        self._hidden: set[str] = set()

    def _in_table(self, name: str) -> bool:
        return name in METHOD_TABLE and name not in self._hidden

    def __getitem__(self, name: str) -> Any:
        if name not in self._values:
            if not self._in_table(name):
                raise KeyError(name)
            self._values[name] = self._load(name)
        return self._values[name]

    def __setitem__(self, name: str, value: Any) -> None:
        self._values[name] = value
        self._hidden.discard(name)

    def __delitem__(self, name: str) -> None:
        if name not in self:
            raise KeyError(name)
        self._values.pop(name, None)
        if name in METHOD_TABLE:
            self._hidden.add(name)

    def __contains__(self, name: object) -> bool:
        return name in self._values or (isinstance(name, str) and self._in_table(name))

    def __iter__(self) -> Iterator[str]:
        yield from [n for n in METHOD_TABLE if self._in_table(n)]
        yield from [n for n in self._values if n not in METHOD_TABLE]

    def __len__(self) -> int:
        return sum(1 for _ in self)


#: name -> build function (``build(options, info) -> nn.Module``).
METHODS: MutableMapping[str, Callable[[dict, dict], Any]] = _TableView(
    lambda name: _resolve(METHOD_TABLE[name].build, name))
#: name -> the model options the method reads; None: a method registered without declaring
#: them, which gets the whole ``model`` dict and any override unchecked.
METHOD_OPTIONS: MutableMapping[str, frozenset[str] | None] = _TableView(
    lambda name: _option_set(_resolve(METHOD_TABLE[name].options, name)))


def register_method(name: str, build_fn: Callable[[dict, dict], Any],
                    options: Iterable[str] | None = None) -> None:
    """Make ``name`` trainable beside the table's methods: ``build_fn(options, info) ->
    nn.Module`` (see the module doc). ``options``: the names of the model options
    ``build_fn`` reads; ``TrainConfig.resolve`` refuses an override outside them and
    ``build_fn`` gets only them. None: undeclared (everything passes, unchecked)."""
    METHODS[name] = build_fn
    METHOD_OPTIONS[name] = None if options is None else frozenset(options)


def load_methods() -> None:
    """Import every method of the table now (a broken install, such as an ImportError in a
    baseline, is a one-line :class:`NerfLocBenchError` here rather than at first use)."""
    for name in list(METHODS):
        METHODS[name]
        METHOD_OPTIONS.get(name)
