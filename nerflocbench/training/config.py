"""A run's configuration: typed train options, presets, override checks, the resolved config.

Options. A preset (:class:`TrainPreset`, named in :data:`PRESETS`, a
:class:`~nerflocbench.presets.PresetTable`) is a ``model`` mapping (network options shared by
every method: each reads the ones it declared, :data:`~.registry.METHOD_OPTIONS`), the
baselines' ``baseline_sizes`` and a ``train`` :class:`TrainOptions` (optimisation, data and
loss options, one documented field each); ``TrainConfig.train_overrides`` and a
checkpoint's ``config["train"]`` are read through it, so an unknown key is a one-line error.
The ``default`` preset's model options are
:class:`~nerflocbench.model.nerfloc.NeRFLocConfig`'s defaults (documented there, one field
each), the ``tiny`` preset overrides some. ``TrainConfig.model_overrides`` may only set options
the chosen method reads, and a checkpoint's ``config["model"]`` only options some method
reads (older checkpoints stored the other methods' preset options too; those are left out
when the network is built): anything else is a one-line error naming the method and its
options.

The resolved configuration (:meth:`TrainConfig.resolve`) is the JSON dict stored in
checkpoints and ``config.json``: ``method``, ``preset``, ``seed``, ``model`` (the options the
method reads, and :data:`~.registry.RUN_OPTIONS`), ``train`` (:meth:`TrainOptions.to_dict`),
``top_k``, ``min_visibility``. :func:`build_model` turns one into the network.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields
from types import MappingProxyType
from typing import Any, Iterable, Mapping

from torch import nn

from ..dataset.torch_dataset import STREAM_CHOICES, parse_modality
from ..errors import NerfLocBenchError
from ..model.nerfloc import NeRFLocConfig
from ..presets import PresetTable
from . import registry
from ..detection.losses import SetCriterion
from .registry import RUN_OPTIONS, default_modality

#: Model options a method sets on top of every preset's (then a run's overrides on top of
#: those): ``nerfloc-paper`` is NeRF-Loc with the paper's design choices whatever the
#: preset's size, where the toolkit's ``nerfloc`` row takes the tiny preset's measured ones.
METHOD_PRESETS: dict[str, dict] = {
    "nerfloc-paper": {"tokens": "slice", "decoder": "queries", "head": "corners",
                      "class_sizes": False, "metric_sizes": False, "upright": False,
                      "crop_refine": 0, "crop_steps": 1, "crop_min_next": None,
                      "crop_classify": False, "depth_group": 8},
}


@dataclass(frozen=True, kw_only=True)
class TrainOptions:
    """The optimisation options of a run: a preset's ``train`` part with the run's overrides.

    Stored in checkpoints and ``config.json`` as the JSON dict :meth:`to_dict` (these field
    names are its keys); :meth:`from_dict` reads one back and refuses keys it does not know.
    The fields without a default are set by every preset; the loss options default to
    :class:`~nerflocbench.detection.losses.SetCriterion`'s own.
    """

    #: Epochs of the run (passes over the train split); the cosine reaches ``min_lr`` at the
    #: end of the last.
    epochs: int
    #: Views per optimiser step, per process (the global batch is ``batch_size`` x processes).
    batch_size: int
    #: Peak learning rate of AdamW, reached at the end of the warm-up.
    lr: float
    #: Length of the linear warm-up, in epochs (the schedule is a function of the global step,
    #: so fractions of an epoch work).
    warmup_epochs: float
    #: Learning rate at step 0, where the warm-up starts.
    warmup_lr: float
    #: Learning rate the cosine ends at, at the end of the last epoch.
    min_lr: float
    #: AdamW's decoupled weight decay coefficient (per step, scaled by the learning rate).
    weight_decay: float
    #: Largest global L2 norm of the gradients (larger ones are scaled down to it); 0: no
    #: clipping.
    clip_norm: float
    #: Validate every this many epochs (and after the last one).
    val_every: int
    #: Average-pool factor of the views' H x W rays (intrinsics scaled by 1/k; 1: as built);
    #: scoring and tracking read the views with the checkpoint's factor too.
    downsample: int
    #: DataLoader worker processes per training process (0: load in the process itself).
    num_workers: int
    #: Mirror (probability 1/2) and colour-jitter each training view, drawn from
    #: (seed, epoch, item) (:class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset`).
    augment: bool = False
    #: With ``augment``: also scale each training view's world about its camera by a factor
    #: in [1 / (1 + j), 1 + j] (log-uniform; exact:
    #: :func:`~nerflocbench.dataset.torch_dataset.scale_world`); 0: no scaling.
    scale_jitter: float = 0.0
    #: Weight of the rotation term (mean absolute difference of the unit box axes) of the set
    #: criterion; 0: no such term.
    weight_rot: float = SetCriterion.weight_rot
    #: Weight of the corner L1 term (normalised units) of the set criterion.
    weight_l1: float = SetCriterion.weight_l1
    #: Weight of the (1 - GIoU) term of the set criterion.
    weight_iou: float = SetCriterion.weight_iou
    #: Weight of the size term (absolute difference of the log half sizes); 0: no such term.
    weight_size: float = SetCriterion.weight_size
    #: Positives per box of a dense decoder: the anchors nearest its centre.
    anchor_k: int = SetCriterion.anchor_k
    #: Corner orders a prediction is compared in: ``symmetries``, ``quarter_turns`` or
    #: ``rotations``
    #: (:func:`~nerflocbench.detection.symmetry.admissible_orders`).
    box_orders: str = SetCriterion.box_orders
    #: The class term's target of a matched prediction: its box's IoU on its class, the rest
    #: on no-object (IoU-aware scores; :class:`~nerflocbench.detection.losses.SetCriterion`); False: one-hot.
    iou_class_target: bool = SetCriterion.iou_class_target

    @classmethod
    def from_dict(cls, options: Mapping[str, Any], where: str = "train options") -> TrainOptions:
        """The options of a JSON dict (a checkpoint's ``config["train"]``, a preset merged
        with overrides); a key it does not know or a required one missing is a one-line
        :class:`NerfLocBenchError` starting with ``where``."""
        known = [f.name for f in fields(cls)]
        unknown = [k for k in options if k not in known]
        if unknown:
            raise NerfLocBenchError(f"{where}: unknown train option(s) "
                                    f"{', '.join(map(repr, unknown))}; known: {', '.join(known)}")
        missing = [f.name for f in fields(cls)
                   if f.default is MISSING and f.name not in options]
        if missing:
            raise NerfLocBenchError(f"{where}: train option(s) {', '.join(missing)} missing")
        return cls(**options)

    def to_dict(self) -> dict:
        """The JSON dict stored in checkpoints (``config["train"]``)."""
        return asdict(self)


#: The model options the presets set: the transformer's, which the baselines read too, and
#: NeRF-Loc's token options and head (the options left out keep NeRFLocConfig's defaults, or
#: a baseline's own). A checkpoint's ``config["model"]`` stores those its method reads.
PRESET_MODEL_OPTIONS = ("d_model", "num_heads", "enc_layers", "dec_layers", "ff_dim", "dropout",
                        "proj_hidden", "num_queries", "patch", "slice_pool", "tokens", "up",
                        "head")
#: The ``default`` preset's model options: NeRFLocConfig's defaults, the paper's network (its
#: values live in the dataclass, so the two cannot disagree).
DEFAULT_MODEL = {k: v for k, v in NeRFLocConfig().options().items() if k in PRESET_MODEL_OPTIONS}


@dataclass(frozen=True, kw_only=True)
class TrainPreset:
    """A training preset: what a run of it starts from before the method's and the run's own
    options (:meth:`TrainConfig.resolve`)."""

    #: The preset's name (``--preset``), stored in the resolved config.
    name: str
    #: Model options (architecture), every method's: each reads those it declared
    #: (:data:`~.registry.METHOD_OPTIONS`); a read-only mapping.
    model: Mapping[str, Any]
    #: The size preset of the baselines' own options (point counts, radii, CNN widths), one
    #: of :data:`nerflocbench.baselines.common.BASELINE_SIZES` (``tiny``, ``full``): the model
    #: option of that name of the methods that read it.
    baseline_sizes: str
    #: Optimisation, data and loss options.
    train: TrainOptions
    #: Model options of one method in this preset, on top of ``model`` and the method's
    #: :data:`METHOD_PRESETS` (a value chosen for that method alone, e.g. on val); method
    #: name -> options it reads; read-only.
    methods: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "model", MappingProxyType(dict(self.model)))
        object.__setattr__(self, "methods", MappingProxyType(
            {m: MappingProxyType(dict(o)) for m, o in self.methods.items()}))

    def method_model(self, method: str) -> dict:
        """The model options a run of ``method`` starts from: ``model``, then
        :data:`METHOD_PRESETS`, then this preset's ``methods[method]``."""
        return {**self.model, **METHOD_PRESETS.get(method, {}), **self.methods.get(method, {})}


#: The training presets, a :class:`~nerflocbench.presets.PresetTable` of :class:`TrainPreset`
#: (a name -> preset mapping).
PRESETS: PresetTable[TrainPreset] = PresetTable("training preset", TrainPreset, {
    # The paper's: d = 256, 4 encoder layers per stream, 4 decoder layers, J = 100, depth
    # slices pooled 6 x 6 with the up direction, corner head (NeRFLocConfig's defaults);
    # AdamW lr 5e-4, 9 warm-up epochs from 1e-6, batch 8, 500 epochs; the baselines' own
    # options at their full sizes.
    "default": TrainPreset(
        name="default",
        model=dict(DEFAULT_MODEL),
        baseline_sizes="full",
        train=TrainOptions(epochs=500, batch_size=8, lr=5e-4, warmup_epochs=9,
                           warmup_lr=1e-6, min_lr=0.0, weight_decay=1e-4, clip_norm=0.1,
                           val_every=10, downsample=1, num_workers=2, augment=True)),
    # Small enough to train on the tiny demo shards on 2 CPU cores within minutes. NeRF-Loc's
    # tokens, decoder, head, sizes and refinement chosen by measurement on the demo's bench
    # (README, "Choices"): spatial cells of 4 x 4 rays x 16 samples, the dense decoder (one box
    # per cell), upright boxes with per-class sizes in metres, then four crop refinement steps
    # (8^3 opacity grid around each of the 32 likeliest boxes, a cube of half side >= 0.15 m in
    # the first step and >= 0.10 m after it; classes corrected too), which the baselines
    # share; NeRF-Loc alone runs three of the steps and reads depth groups of 8 samples, both
    # chosen on val (benchmarks/selection.py --selection nerfloc-crop: val Average 41.9
    # against 41.5 for four steps; then --selection nerfloc-design: 42.7 against 41.9 for
    # groups of 16; docs/MEASUREMENTS.md); the criterion's rotation and size terms (weight 1 each) for every method trained
    # with the set criterion; the baselines' own options at their small sizes.
    "tiny": TrainPreset(
        name="tiny",
        model={**DEFAULT_MODEL,
               "d_model": 64, "num_heads": 4, "enc_layers": 2, "dec_layers": 2,
               "ff_dim": 128, "dropout": 0.0, "proj_hidden": 128, "num_queries": 12,
               "patch": 4, "slice_pool": 3, "tokens": "spatial", "depth_group": 16,
               "up": True, "head": "box", "class_sizes": True, "decoder": "dense",
               "metric_sizes": True, "upright": True, "crop_refine": 8, "crop_steps": 4,
               "crop_min_next": 0.10, "crop_classify": True},
        baseline_sizes="tiny",
        train=TrainOptions(epochs=200, batch_size=4, lr=1e-3, warmup_epochs=2,
                           warmup_lr=1e-6, min_lr=1e-5, weight_decay=1e-4, clip_norm=1.0,
                           val_every=20, downsample=1, num_workers=0, augment=True,
                           weight_rot=1.0, weight_size=1.0),
        methods={"nerfloc": {"crop_steps": 3, "depth_group": 8}}),
})


def _names(keys: Iterable[str]) -> str:
    return ", ".join(map(repr, keys))


def _listed(method: str) -> str:
    """``method``'s options, for an error message (those of :data:`RUN_OPTIONS` left out)."""
    return ", ".join(sorted(set(registry.METHOD_OPTIONS.get(method) or ()) - set(RUN_OPTIONS)))


def _readers(key: str) -> list[str]:
    return sorted(m for m, opts in registry.METHOD_OPTIONS.items()
                  if opts is not None and key in opts)


def check_model_overrides(method: str, overrides: Mapping[str, Any],
                          where: str = "model_overrides") -> None:
    """Refuse (one-line :class:`NerfLocBenchError` starting with ``where``) an override that
    ``method`` does not read, or one of :data:`RUN_OPTIONS` (``TrainConfig``'s own fields)."""
    run = [k for k in overrides if k in RUN_OPTIONS]
    if run:
        raise NerfLocBenchError(f"{where}: {_names(run)} {'is' if len(run) == 1 else 'are'} "
                                f"set by TrainConfig's own field(s) (--{', --'.join(run)}), "
                                f"not by a model override")
    declared = registry.METHOD_OPTIONS.get(method)
    if declared is None:
        return
    unknown = [k for k in overrides if k not in declared]
    if unknown:
        shown = ", ".join(repr(k) + (f" (read by {', '.join(_readers(k))})" if _readers(k)
                                     else "") for k in unknown)
        raise NerfLocBenchError(f"{where}: {method} does not read model option(s) {shown}; "
                                f"its options: {_listed(method)}")


def method_options(method: str, model: Mapping[str, Any], where: str = "config") -> dict:
    """The options of a run's ``model`` dict that ``method`` reads (what its build function
    gets). The other keys must belong to another method (or a preset), as the preset options
    older checkpoints stored for every method do; any other key is a one-line
    :class:`NerfLocBenchError` starting with ``where``."""
    declared = registry.METHOD_OPTIONS.get(method)
    if declared is None:
        return dict(model)
    extra = [k for k in model if k not in declared]
    if extra:   # only then are the other methods' options needed (their modules imported)
        known = set(RUN_OPTIONS).union(*(opts for opts in registry.METHOD_OPTIONS.values()
                                         if opts),
                                       *(p.model for p in PRESETS.values()))
        unknown = [k for k in extra if k not in known]
        if unknown:
            raise NerfLocBenchError(f"{where}: model option(s) {_names(unknown)} read by no "
                                    f"method; {method}'s options: {_listed(method)}")
    return {k: v for k, v in model.items() if k in declared}


def stored_options(method: str, model: Mapping[str, Any]) -> dict:
    """The part of a ``model`` dict a checkpoint of ``method`` stores: the options the method
    reads and :data:`~.registry.RUN_OPTIONS` (the other methods' preset options are left
    out; a method that declared no options keeps them all)."""
    declared = registry.METHOD_OPTIONS.get(method)
    if declared is None:
        return dict(model)
    return {k: v for k, v in model.items() if k in declared or k in RUN_OPTIONS}


@dataclass
class TrainConfig:
    """What ``train-model`` was asked; None fields come from the preset."""

    bench: str
    out: str = "runs/nerfloc"
    method: str = "nerfloc"
    preset: str = "default"
    modality: str | None = None        # None: default_modality(method)
    fusion: str = "attention"
    streams: str = "both"
    head: str | None = None            # None: the preset's (tiny box, default corners)
    seed: int = 0
    device: str = "auto"
    epochs: int | None = None
    batch_size: int | None = None
    resume: bool = False
    stop_after: int | None = None      # stop after this many epochs in this invocation
    model_overrides: dict = field(default_factory=dict)   # options ``method`` reads: values
    train_overrides: dict = field(default_factory=dict)   # TrainOptions fields: values
    top_k: int = 10
    min_visibility: float = 0.0
    progress: bool = True

    def resolve(self) -> dict:
        """The JSON-able configuration stored in checkpoints."""
        if self.method not in registry.METHODS:
            raise NerfLocBenchError(f"unknown method {self.method!r}; registered: "
                                    f"{', '.join(sorted(registry.METHODS))}")
        preset = PRESETS.get(self.preset)   # an unknown name: a one-line error naming the known
        if self.streams not in STREAM_CHOICES:
            raise NerfLocBenchError(f"streams must be both, fine or coarse, got {self.streams!r}")
        modality = "+".join(parse_modality(self.modality or default_modality(self.method)))
        check_model_overrides(self.method, self.model_overrides)
        base = preset.method_model(self.method)
        if "baseline_sizes" in (registry.METHOD_OPTIONS.get(self.method) or ()):
            base["baseline_sizes"] = preset.baseline_sizes   # only a method reading it
        model = {**base, **self.model_overrides,
                 "modality": modality, "fusion": self.fusion, "streams": self.streams,
                 "head": self.head or base.get("head", "corners")}
        model = stored_options(self.method, model)
        train = {**preset.train.to_dict(), **self.train_overrides}
        if self.epochs is not None:
            train["epochs"] = int(self.epochs)
        if self.batch_size is not None:
            train["batch_size"] = int(self.batch_size)
        train = TrainOptions.from_dict(train, "train_overrides").to_dict()
        if train["epochs"] < 1 or train["batch_size"] < 1:
            raise NerfLocBenchError("epochs and batch size must be at least 1")
        return {"method": self.method, "preset": self.preset, "seed": int(self.seed),
                "model": model, "train": train, "top_k": int(self.top_k),
                "min_visibility": float(self.min_visibility)}


def build_model(config: dict, info: dict, where: str = "config") -> nn.Module:
    """The network of a resolved config (``TrainConfig.resolve()``, a checkpoint's) for a
    benchmark's ``info``; its build function gets the options it reads
    (:func:`method_options`; an option no method reads is an error starting with ``where``)."""
    method = config["method"]
    if method not in registry.METHODS:
        raise NerfLocBenchError(f"{where}: unknown method {method!r}; registered: "
                                f"{', '.join(sorted(registry.METHODS))}")
    return registry.METHODS[method](method_options(method, config["model"], where), dict(info))


