"""The shared trainer: any registered method, one or many processes, resumable.

Methods. ``register_method(name, build_fn, options)`` adds a method to ``METHODS``;
``options`` names the model options it reads (:data:`METHOD_OPTIONS`). ``build_fn(options,
info) -> nn.Module`` gets ``options`` (those of the run's ``model`` dict: the preset's, the
overrides, and ``modality``, ``streams``, ``fusion``, ``head``) and ``info`` (``num_samples``
N, ``height`` H, ``width`` W, ``num_classes`` from the benchmark). The network's
``forward(batch)`` takes a batch of :func:`~nerflocbench.dataset.torch_dataset.collate_views`
on the device (float16 samples cast to float32) and returns ``{"logits": (B, J, C+1),
"corners": (B, J, 8, 3)}`` in the normalised frame of :mod:`.detections`; the input adapter
(how samples become tokens or features) is the network's own business. ``nerfloc`` is
registered here. A network may define ``loss(batch, outputs, targets) -> dict`` (``targets`` from
:func:`~nerflocbench.detection.losses.targets_from_batch`; the dict holds the scalar
``loss`` to minimise and
optionally ``loss_ce``, ``loss_l1``, ``loss_iou``, logged as 0 when absent): training then uses it
instead of the shared set criterion (validation always reports the set criterion on the eval-mode
outputs ``{"logits", "corners"}``).

Schedule. AdamW; the learning rate is a pure function of the global step: linear warm-up from
``warmup_lr`` to ``lr`` over ``warmup_epochs`` epochs, then a cosine to ``min_lr`` at the last
epoch; gradients clipped to ``clip_norm`` (global L2 norm).

Options. A preset is a ``model`` dict (network options shared by every method: each reads
the ones it declared and leaves the others to the other methods) and a ``train``
:class:`TrainOptions` (optimisation, data and loss options, one documented field each);
``TrainConfig.train_overrides`` and a checkpoint's ``config["train"]`` are read through it, so
an unknown key is a one-line error. The ``default`` preset's model options are
:class:`~nerflocbench.model.nerfloc.NeRFLocConfig`'s defaults (documented there, one field
each), the ``tiny`` preset overrides some. ``TrainConfig.model_overrides`` may only set options
the chosen method reads, and a checkpoint's ``config["model"]`` only options some method
reads (the other methods' preset options, which checkpoints store too, are left out when the
network is built): anything else is a one-line error naming the method and its options.

Steps, as DETR's engine has them: :func:`setup_run` (data, network, optimiser, resume), then
per epoch :func:`train_one_epoch`, :func:`validate_epoch` and :func:`save_epoch`; :func:`train`
is the loop over them.

Augmentation (``train.augment``, on in both presets): each training view is mirrored with
probability 1/2 and colour-jittered, drawn from (seed, epoch, item) (see
:class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset`), so a resumed run sees the same
augmentations. Validation and scoring never augment.

Determinism and resume. The model is initialised after ``torch.manual_seed(seed)``; the data
order of epoch e is that of ``DistributedSampler(seed=seed).set_epoch(e)`` (also with one
process); after every epoch a checkpoint (model, optimiser, CPU/CUDA RNG states, epoch, step,
history, config, manifest hash) is written atomically (tmp + ``os.replace``) to
``OUT/last.pt`` holding only tensors, dicts, lists, strings and numbers, and is read back with
``torch.load(weights_only=True)``. ``--resume`` therefore continues exactly: on CPU a run
stopped after 2 of 4 epochs and resumed ends with the same weights as 4 epochs in one go.

Processes. Under ``torchrun`` (``WORLD_SIZE`` > 1) the process group is initialised (NCCL on
CUDA, gloo on CPU), the model is wrapped in DistributedDataParallel, each process reads its
``DistributedSampler`` share and only rank 0 validates and writes files; ``batch_size`` is per
process.

Validation every ``val_every`` epochs (and after the last) on the ``val`` split when it has
views: mean loss and the predicted views with their ground truth, handed to the caller's
``score_val`` hook (the trainer does not import :mod:`nerflocbench.evaluation`; the callers
that wire the two pass :func:`nerflocbench.evaluation.validation.validation_callback`: mAP
(``ranked`` protocol) of the fitted corners as ``val_mAP`` / ``val_average``, and
``predictions_val.json`` in the shared detection format after the last epoch). Outputs in OUT:
``last.pt``, ``best.pt`` (the checkpoint of the validation with the highest ``val_average``,
the mean mAP over the IoU thresholds; ties keep the earlier; none without val views or
without a ``score_val`` that reports it), ``config.json``, ``metrics.jsonl`` (one line per
epoch) and what ``score_val`` writes.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import torch
from torch import nn
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from ..allocator import keep_freed_memory
from ..dataset.manifest import is_manifest_hash, manifest_hash
from ..dataset.schema import OBJECTRON_CLASSES
from ..dataset.torch_dataset import STREAM_CHOICES, NeRFLocDataset, collate_views, parse_modality
from ..devices import resolve_device
from ..atomic import atomic_path
from ..errors import NerfLocBenchError, one_line
from ..locking import holds_folder_lock
from ..model.nerfloc import NeRFLocConfig
from ..progress import Progress
from .detections import decode, gt_ignore, gt_record, model_inputs, to_device
from ..detection.losses import SetCriterion, targets_from_batch

CHECKPOINT_FORMAT = "nerflocbench-checkpoint"
CHECKPOINT_VERSION = 1
#: A method's modality when none is asked: NeRF-Loc's headline row uses the samples X alone
#: (the paper's Table 1 equals the X row of its modality table); the baselines all three.
DEFAULT_MODALITY = {"nerfloc": "X", "nerfloc-paper": "X"}
FALLBACK_MODALITY = "X+C+D"


def default_modality(method: str) -> str:
    """The modality ``method`` trains on when none is given (see :data:`DEFAULT_MODALITY`)."""
    return DEFAULT_MODALITY.get(method, FALLBACK_MODALITY)


METHODS: dict[str, Callable[[dict, dict], nn.Module]] = {}
#: The model options each registered method reads (``register_method``'s ``options``); None: a
#: method that declared none, which gets the whole ``model`` dict and any override unchecked.
METHOD_OPTIONS: dict[str, frozenset[str] | None] = {}
#: Model options every run stores whatever its method (leaderboards and reports read them):
#: set by ``TrainConfig``'s own fields (``--modality``, ``--streams``, ``--fusion``,
#: ``--head``), never by ``model_overrides``. A method reads those it declares.
RUN_OPTIONS = ("modality", "streams", "fusion", "head")


def register_method(name: str, build_fn: Callable[[dict, dict], nn.Module],
                    options: Iterable[str] | None = None) -> None:
    """Make ``name`` trainable: ``build_fn(options, info) -> nn.Module`` (see the module doc).

    ``options``: the names of the model options ``build_fn`` reads (preset keys, overrides and
    those of :data:`RUN_OPTIONS` it uses); ``TrainConfig.resolve`` refuses an override outside
    them and ``build_fn`` gets only them. None: undeclared (everything passes, unchecked)."""
    METHODS[name] = build_fn
    METHOD_OPTIONS[name] = None if options is None else frozenset(options)


def _build_nerfloc(options: dict, info: dict) -> nn.Module:
    from nerflocbench.model import build_nerfloc   # (defined after nerflocbench.model imports us)
    return build_nerfloc(options, info)


register_method("nerfloc", _build_nerfloc, options=NeRFLocConfig.option_names())
# The paper's own design (RA-L 2023) on the same network code: depth-slice tokens, J learned
# queries matched by the Hungarian matcher, the corner head, no crop cascade, no class sizes,
# no upright head; at the preset's size (:data:`METHOD_PRESETS`).
register_method("nerfloc-paper", _build_nerfloc, options=NeRFLocConfig.option_names())

#: Model options a method sets on top of every preset's (then a run's overrides on top of
#: those): ``nerfloc-paper`` is NeRF-Loc with the paper's design choices whatever the
#: preset's size, where the toolkit's ``nerfloc`` row takes the tiny preset's measured ones.
METHOD_PRESETS: dict[str, dict] = {
    "nerfloc-paper": {"tokens": "slice", "decoder": "queries", "head": "corners",
                      "class_sizes": False, "metric_sizes": False, "upright": False,
                      "crop_refine": 0, "crop_steps": 1, "crop_min_next": None,
                      "crop_classify": False, "depth_group": 8},
}


def load_plugins() -> None:
    """Import ``nerflocbench.baselines`` so that its methods register themselves; a broken
    install (an ImportError inside it) is reported, not swallowed."""
    try:
        import nerflocbench.baselines  # noqa: F401
    except ImportError as exc:
        raise NerfLocBenchError(f"cannot load the baselines (nerflocbench.baselines): "
                                f"{one_line(exc)}") from exc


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
    #: Corner orders a prediction is compared in: ``symmetries`` or ``quarter_turns``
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
#: a baseline's own). Stored in every checkpoint's ``config["model"]``.
PRESET_MODEL_OPTIONS = ("d_model", "num_heads", "enc_layers", "dec_layers", "ff_dim", "dropout",
                        "proj_hidden", "num_queries", "patch", "slice_pool", "tokens", "up",
                        "head")
#: The ``default`` preset's model options: NeRFLocConfig's defaults, the paper's network (its
#: values live in the dataclass, so the two cannot disagree).
DEFAULT_MODEL = {k: v for k, v in NeRFLocConfig().options().items() if k in PRESET_MODEL_OPTIONS}

#: MiB of shard items each training split keeps in memory per process (NeRFLocDataset's
#: ``cache_mb``): the tiny demo's whole training split (about 65 MiB) and more.
CACHE_MB = 512

#: Presets: ``model`` options (architecture, a dict) and ``train`` options (optimisation).
PRESETS: dict[str, dict] = {
    # The paper's: d = 256, 4 encoder layers per stream, 4 decoder layers, J = 100, depth
    # slices pooled 6 x 6 with the up direction, corner head (NeRFLocConfig's defaults);
    # AdamW lr 5e-4, 9 warm-up epochs from 1e-6, batch 8, 500 epochs.
    "default": {
        "model": dict(DEFAULT_MODEL),
        "train": TrainOptions(epochs=500, batch_size=8, lr=5e-4, warmup_epochs=9,
                              warmup_lr=1e-6, min_lr=0.0, weight_decay=1e-4, clip_norm=0.1,
                              val_every=10, downsample=1, num_workers=2, augment=True),
    },
    # Small enough to train on the tiny demo shards on 2 CPU cores within minutes. NeRF-Loc's
    # tokens, decoder, head, sizes and refinement chosen by measurement on the demo's bench
    # (README, "Choices"): spatial cells of 4 x 4 rays x 16 samples, the dense decoder (one box
    # per cell), upright boxes with per-class sizes in metres, then four crop refinement steps
    # (8^3 opacity grid around each of the 32 likeliest boxes, a cube of half side >= 0.15 m in
    # the first step and >= 0.10 m after it; classes corrected too), which the baselines
    # share; the criterion's rotation and size terms (weight 1 each) for every method trained
    # with the set criterion.
    "tiny": {
        "model": {**DEFAULT_MODEL,
                  "d_model": 64, "num_heads": 4, "enc_layers": 2, "dec_layers": 2,
                  "ff_dim": 128, "dropout": 0.0, "proj_hidden": 128, "num_queries": 12,
                  "patch": 4, "slice_pool": 3, "tokens": "spatial", "depth_group": 16,
                  "up": True, "head": "box", "class_sizes": True, "decoder": "dense",
                  "metric_sizes": True, "upright": True, "crop_refine": 8, "crop_steps": 4,
                  "crop_min_next": 0.10, "crop_classify": True},
        "train": TrainOptions(epochs=200, batch_size=4, lr=1e-3, warmup_epochs=2,
                              warmup_lr=1e-6, min_lr=1e-5, weight_decay=1e-4, clip_norm=1.0,
                              val_every=20, downsample=1, num_workers=0, augment=True,
                              weight_rot=1.0, weight_size=1.0),
    },
}


def _names(keys: Iterable[str]) -> str:
    return ", ".join(map(repr, keys))


def _listed(method: str) -> str:
    """``method``'s options, for an error message (those of :data:`RUN_OPTIONS` left out)."""
    return ", ".join(sorted(set(METHOD_OPTIONS.get(method) or ()) - set(RUN_OPTIONS)))


def _readers(key: str) -> list[str]:
    return sorted(m for m, opts in METHOD_OPTIONS.items() if opts is not None and key in opts)


def check_model_overrides(method: str, overrides: Mapping[str, Any],
                          where: str = "model_overrides") -> None:
    """Refuse (one-line :class:`NerfLocBenchError` starting with ``where``) an override that
    ``method`` does not read, or one of :data:`RUN_OPTIONS` (``TrainConfig``'s own fields)."""
    run = [k for k in overrides if k in RUN_OPTIONS]
    if run:
        raise NerfLocBenchError(f"{where}: {_names(run)} {'is' if len(run) == 1 else 'are'} "
                                f"set by TrainConfig's own field(s) (--{', --'.join(run)}), "
                                f"not by a model override")
    declared = METHOD_OPTIONS.get(method)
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
    a checkpoint stores for every method do; any other key is a one-line
    :class:`NerfLocBenchError` starting with ``where``."""
    declared = METHOD_OPTIONS.get(method)
    if declared is None:
        return dict(model)

    def foreign():
        known = set(RUN_OPTIONS).union(*(opts for opts in METHOD_OPTIONS.values() if opts),
                                       *(p["model"] for p in PRESETS.values()))
        return [k for k in model if k not in declared and k not in known]

    unknown = foreign()
    if unknown:
        load_plugins()   # a baseline's option, with the baselines not yet registered?
        unknown = foreign()
    if unknown:
        raise NerfLocBenchError(f"{where}: model option(s) {_names(unknown)} read by no "
                                f"method; {method}'s options: {_listed(method)}")
    return {k: v for k, v in model.items() if k in declared}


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
        load_plugins()
        if self.method not in METHODS:
            raise NerfLocBenchError(f"unknown method {self.method!r}; registered: "
                                    f"{', '.join(sorted(METHODS))}")
        if self.preset not in PRESETS:
            raise NerfLocBenchError(f"unknown preset {self.preset!r}; choose from "
                                    f"{', '.join(PRESETS)}")
        if self.streams not in STREAM_CHOICES:
            raise NerfLocBenchError(f"streams must be both, fine or coarse, got {self.streams!r}")
        modality = "+".join(parse_modality(self.modality or default_modality(self.method)))
        check_model_overrides(self.method, self.model_overrides)
        base = {**PRESETS[self.preset]["model"], **METHOD_PRESETS.get(self.method, {})}
        model = {**base, **self.model_overrides,
                 "modality": modality, "fusion": self.fusion, "streams": self.streams,
                 "head": self.head or base.get("head", "corners")}
        train = {**PRESETS[self.preset]["train"].to_dict(), **self.train_overrides}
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


def lr_at(step: int, steps_per_epoch: int, train: TrainOptions) -> float:
    """Learning rate at global step ``step`` (warm-up, then cosine; see the module doc)."""
    e = step / max(1, steps_per_epoch)
    warm, total = float(train.warmup_epochs), float(train.epochs)
    base, low = float(train.lr), float(train.min_lr)
    if e < warm:
        return float(train.warmup_lr) + (base - float(train.warmup_lr)) * e / warm
    frac = min(1.0, (e - warm) / max(1e-12, total - warm))
    return low + 0.5 * (base - low) * (1.0 + math.cos(math.pi * frac))


def build_criterion(options: TrainOptions, num_classes: int) -> SetCriterion:
    """The shared set criterion with a run's loss options (weights, ``anchor_k``,
    ``box_orders``)."""
    return SetCriterion(num_classes=num_classes, weight_l1=float(options.weight_l1),
                        weight_iou=float(options.weight_iou),
                        weight_size=float(options.weight_size),
                        weight_rot=float(options.weight_rot), anchor_k=int(options.anchor_k),
                        box_orders=str(options.box_orders),
                        iou_class_target=bool(options.iou_class_target))


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def dataset_info(ds: NeRFLocDataset) -> dict:
    """N, H, W of a benchmark's views (after downsampling) and the class count."""
    if len(ds) == 0:
        raise NerfLocBenchError(f"split {ds.split!r} of {ds.bench_dir} has no views")
    item = ds[0]
    s = ds.streams[0]
    for key in (f"{s}_samples", f"{s}_rgb", f"{s}_depth"):
        if key in item:
            h, w = item[key].shape[:2]
            break
    return {"num_samples": int(item["t"].shape[0]), "height": int(h), "width": int(w),
            "num_classes": len(OBJECTRON_CLASSES)}


def bench_config_hash(bench_dir: str | os.PathLike) -> str | None:
    """The build configuration hash of a benchmark (its manifest's ``config_hash``): shards
    of equal hashes were sampled alike, so a model trained on one bench can be scored on the
    other (``nerflocbench build --like``)."""
    from ..dataset.manifest import read_manifest
    return read_manifest(bench_dir).get("config_hash")


def check_bench_config(state: dict, bench_dir: str | os.PathLike, where: str) -> None:
    """Refuse to run a checkpoint on shards built with another configuration than the ones it
    was trained on (checkpoints from before this check carry no hash and pass)."""
    trained = state.get("bench_config_hash")
    here = bench_config_hash(bench_dir)
    if trained and here and trained != here:
        raise NerfLocBenchError(f"{where} was trained on shards of build configuration "
                                f"{trained[:12]}..., {bench_dir} holds {here[:12]}...: build the "
                                f"clips with `nerflocbench build --like <training bench>`")


def build_model(config: dict, info: dict, where: str = "config") -> nn.Module:
    """The network of a resolved config (``TrainConfig.resolve()``, a checkpoint's) for a
    benchmark's ``info``; its build function gets the options it reads
    (:func:`method_options`; an option no method reads is an error starting with ``where``)."""
    method = config["method"]
    if method not in METHODS:
        load_plugins()
    if method not in METHODS:
        raise NerfLocBenchError(f"{where}: unknown method {method!r}; registered: "
                                f"{', '.join(sorted(METHODS))}")
    return METHODS[method](method_options(method, config["model"], where), dict(info))


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save`` to a temporary beside ``path`` (unique per process and call,
    :func:`nerflocbench.atomic.atomic_path`), fsync, then ``os.replace`` onto ``path``."""
    with atomic_path(path, fsync=True) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint, read with ``weights_only=True`` (no pickled objects); its
    ``config["train"]`` is read through :class:`TrainOptions` (an unknown key is a one-line
    error; the options a checkpoint predates get their defaults) and its ``config["model"]``
    checked by :func:`method_options` (kept as stored: a resume compares it with the asked
    configuration); the dimensions of ``config["model"]`` and ``info`` are bounded
    (:func:`nerflocbench.limits.check_dimensions`) before any network is built."""
    from ..limits import check_dimensions
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise NerfLocBenchError(f"{path}: not a nerflocbench checkpoint")
    config = state.get("config")
    for part, values in (("config.model", config.get("model") if isinstance(config, dict)
                          else None), ("info", state.get("info"))):
        if isinstance(values, dict):
            check_dimensions(values, f"{path} ({part})")
    if isinstance(config, dict) and isinstance(config.get("train"), dict):
        config["train"] = TrainOptions.from_dict(config["train"], str(path)).to_dict()
    if isinstance(config, dict) and isinstance(config.get("model"), dict):
        if config.get("method") not in METHODS:
            load_plugins()
        if config.get("method") in METHODS:   # else building it says the method is unknown
            method_options(config["method"], config["model"], str(path))
    return state


def load_model(path: str | os.PathLike) -> tuple[nn.Module, dict]:
    """(network in eval mode with the checkpoint's weights, checkpoint dict). The network
    its configuration describes is sized on the meta device first
    (:func:`nerflocbench.limits.check_network_size`): too large a one, or one whose tensors
    the stored weights do not fit, is refused before anything is allocated."""
    from ..limits import check_network_size
    state = load_checkpoint(path)
    weights = state.get("model")
    check_network_size(lambda: build_model(state["config"], state["info"], str(path)),
                       str(path), weights if isinstance(weights, dict) else None,
                       network=str(state["config"].get("method", "?")))
    model = build_model(state["config"], state["info"], str(path))
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:   # the weights of another version's network
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise NerfLocBenchError(f"{path}: its weights do not fit this toolkit's "
                                f"{state.get('config', {}).get('method', '?')} network "
                                f"(written by another version?): {first[:160]}") from exc
    return model.eval(), state


#: The validation hook of :func:`train`: ``score_val(views, *, epoch, last, out) -> entries``
#: gets the views of one validation (:func:`validate`: ``shard``, ``view``, ``boxes`` in the
#: shared detection format, ``gt_corners``, ``gt_categories``, ``gt_ignore``), the epoch
#: (1-based), whether it is the run's last and the output folder; the entries it returns are
#: added to the epoch's record (``best.pt`` follows ``val_average``).
ScoreVal = Callable[..., Mapping[str, Any]]


@torch.no_grad()
def validate(model: nn.Module, loader, criterion: SetCriterion, device, top_k: int = 10,
             min_visibility: float = 0.0) -> tuple[dict, list[dict]]:
    """Mean loss terms over a loader (``val_loss``, ``val_loss_ce``, ...) and the predicted
    views with their ground truth (see :data:`ScoreVal`)."""
    was = model.training
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    views = []
    for batch in loader:
        dev = to_device(batch, device)
        out = model(model_inputs(dev))
        losses = criterion(out, targets_from_batch(dev, min_visibility))
        nb = dev["t"].shape[0]
        for k in ("loss", "loss_ce", "loss_l1", "loss_iou"):
            sums[k] = sums.get(k, 0.0) + float(losses[k].detach()) * nb
        count += nb
        ign = gt_ignore(batch)
        for b, boxes in enumerate(decode(out, dev["t"], top_k)):
            views.append({"shard": batch["shard"][b], "view": int(batch["view"][b]),
                          "boxes": boxes, **gt_record(batch, b, ign)})
    model.train(was)
    metrics = {f"val_{k}": v / max(1, count) for k, v in sums.items()}
    return metrics, views


def _loader(ds, batch_size, sampler, num_workers):
    return DataLoader(ds, batch_size=batch_size, sampler=sampler, collate_fn=collate_views,
                      num_workers=num_workers, persistent_workers=False)


def _fmt_time(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


@dataclass
class TrainRun:
    """What the steps of one :func:`train` invocation share (made by :func:`setup_run`)."""

    config: dict                  # the resolved configuration (stored in checkpoints)
    options: TrainOptions         # config["train"], typed
    info: dict                    # num_samples N, height H, width W, num_classes
    device: torch.device
    world: int                    # processes of the run
    is_main: bool                 # rank 0: validates, writes and logs
    say: Callable[[str], None]    # the log (silent on the other processes)
    out: Path                     # the output folder
    bench_hash: str               # the benchmark's manifest hash
    bench_config: str | None      # the benchmark's build configuration hash
    model: nn.Module              # the network
    net: nn.Module                # ``model``, in DistributedDataParallel with several processes
    opt: torch.optim.Optimizer
    criterion: SetCriterion
    method_loss: Callable | None  # the network's own training loss, if it has one
    train_ds: NeRFLocDataset
    val_ds: NeRFLocDataset
    sampler: DistributedSampler
    loader: DataLoader
    val_loader: DataLoader | None  # None: the val split has no views
    steps_per_epoch: int
    start_epoch: int              # epochs done before this invocation
    end_epoch: int                # epochs done when it ends (``stop_after``)
    step: int                     # global optimiser steps done so far
    history: list[dict]           # one record per epoch done

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @property
    def ckpt_path(self) -> Path:
        return self.out / "last.pt"


def _flat(d: dict, prefix: str = "") -> dict:
    """``{"model": {"fusion": ...}}`` -> ``{"model.fusion": ...}``."""
    items = {}
    for key, value in d.items():
        if isinstance(value, dict):
            items.update(_flat(value, f"{prefix}{key}."))
        else:
            items[f"{prefix}{key}"] = value
    return items


def _canonical(d: dict) -> dict:
    return _flat(json.loads(json.dumps(d, sort_keys=True, default=str)))


def _as_read(config: dict) -> dict:
    """``config`` with the model options its method reads (and :data:`RUN_OPTIONS`) only: the
    ones a resume must keep (another method's preset options do not change the network)."""
    model = config["model"]
    read = method_options(config["method"], model)
    return {**config, "model": {k: v for k, v in model.items() if k in read or k in RUN_OPTIONS}}


def _resumed_or_new(cfg: TrainConfig, ckpt_path: Path, bench_hash: str,
                    say: Callable[[str], None]) -> tuple[dict | None, dict]:
    """(checkpoint to resume or None, the run's configuration). A resume must ask for the
    run's configuration (more epochs excepted; of the model options, those the method reads):
    checked before anything in OUT is written, so a refused resume changes nothing."""
    if not ckpt_path.is_file():
        if cfg.resume:
            say(f"no checkpoint in {ckpt_path.parent}: starting a new run")
        return None, cfg.resolve()
    if not cfg.resume:
        raise NerfLocBenchError(f"{ckpt_path} exists: pass --resume to continue it, or "
                                f"choose another --out")
    state = load_checkpoint(ckpt_path)
    if not is_manifest_hash(state["manifest_hash"], cfg.bench, bench_hash):
        raise NerfLocBenchError(f"{ckpt_path} was trained on a benchmark with another "
                                f"manifest (hash {state['manifest_hash'][:12]}...)")
    config = state["config"]
    ran, asked = _canonical(_as_read(config)), _canonical(_as_read(cfg.resolve()))
    absent = object()
    differ = sorted((k for k in set(ran) | set(asked)
                     if k != "train.epochs" and ran.get(k, absent) != asked.get(k, absent)),
                    key=lambda k: (k.count("."), k))  # method, preset, seed first

    def shown_value(d, k):
        return repr(d[k]) if k in d else "unset"

    if differ:
        shown = ", ".join(f"{k} ({shown_value(ran, k)} in the run, {shown_value(asked, k)} "
                          f"asked)" for k in differ[:4])
        more = f" and {', '.join(differ[4:])}" if len(differ) > 4 else ""
        raise NerfLocBenchError(f"{ckpt_path}: --resume asks for another configuration "
                                f"than the run's: {shown}{more}; resume with the run's "
                                f"options (see {ckpt_path.parent / 'config.json'}) or choose "
                                f"another --out")
    if cfg.epochs is not None:
        config["train"]["epochs"] = int(cfg.epochs)
    say(f"resuming {ckpt_path} after epoch {state['epoch']}")
    return state, config


def setup_run(cfg: TrainConfig, log: Callable[[str], None] = print) -> TrainRun:
    """The setup step of :func:`train`: device (and process group), configuration (new or
    resumed), datasets, network (seeded), optimiser, criterion and loaders; restores a
    resumed run's weights, optimiser, step, history and RNG states; writes ``config.json``."""
    world, rank, local_rank = _dist_info()
    device = resolve_device(cfg.device, local_rank)
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    is_main = rank == 0
    say = log if is_main else (lambda *_: None)
    out = Path(cfg.out)
    from ..dataset.verify import verify_bench
    verify_bench(cfg.bench, ["train", "val"])  # the one verification, before anything is read
    bench_hash = manifest_hash(cfg.bench)
    bench_config = bench_config_hash(cfg.bench)
    state, config = _resumed_or_new(cfg, out / "last.pt", bench_hash, say)
    tr, mo = TrainOptions.from_dict(config["train"]), config["model"]

    streams = STREAM_CHOICES[mo["streams"]]
    # items as read stay in memory (the epochs after the first skip the shard reads) up to
    # CACHE_MB per split, when the loader has no worker processes (theirs end with each
    # epoch); the results do not depend on it
    cache = CACHE_MB if tr.num_workers == 0 else 0
    train_ds = NeRFLocDataset(cfg.bench, "train", streams=streams, modality=mo["modality"],
                              downsample=tr.downsample, augment=bool(tr.augment),
                              scale_jitter=float(tr.scale_jitter),
                              seed=config["seed"], cache_mb=cache)
    info = dataset_info(train_ds) if state is None else state["info"]
    val_ds = NeRFLocDataset(cfg.bench, "val", streams=streams, modality=mo["modality"],
                            downsample=tr.downsample, cache_mb=cache)

    torch.manual_seed(config["seed"])
    model = build_model(config, info).to(device)
    # foreach: one multi-tensor update instead of a loop over the parameters (the same numbers;
    # torch only picks it by itself on CUDA)
    opt = torch.optim.AdamW(model.parameters(), lr=tr.lr, weight_decay=tr.weight_decay,
                            foreach=True)
    start_epoch, step, history = 0, 0, []
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start_epoch, step, history = int(state["epoch"]), int(state["step"]), list(state["history"])
        torch.set_rng_state(state["rng_cpu"])
        if device.type == "cuda" and state.get("rng_cuda"):
            torch.cuda.set_rng_state_all(state["rng_cuda"])
    net = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    criterion = build_criterion(tr, info["num_classes"])
    method_loss = getattr(model, "loss", None)  # a method's own training loss, if it has one
    if not callable(method_loss):
        method_loss = None
    if isinstance(getattr(model, "criterion", None), SetCriterion):
        model.criterion = criterion   # a method's own loss built on the set criterion: the
        #                               train options' weights and orders apply to it too
    sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True,
                                 seed=config["seed"], drop_last=False)
    loader = _loader(train_ds, tr.batch_size, sampler, tr.num_workers)
    val_loader = _loader(val_ds, tr.batch_size, None, tr.num_workers) if len(val_ds) else None
    epochs = int(tr.epochs)
    end_epoch = epochs if cfg.stop_after is None else min(epochs, start_epoch + cfg.stop_after)

    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(
            {"config": config, "info": info, "manifest_hash": bench_hash,
             "bench": str(cfg.bench),
             # what the run changed from its preset, as asked (the resolved values are in
             # "config"): a table of variants can be rebuilt from these
             "overrides": {"model": dict(cfg.model_overrides),
                           "train": dict(cfg.train_overrides), "epochs": cfg.epochs,
                           "batch_size": cfg.batch_size}}, indent=2))
        nparam = sum(p.numel() for p in model.parameters())
        say(f"{config['method']} ({config['preset']}, {mo['modality']}, streams {mo['streams']}, "
            f"fusion {mo['fusion']}, head {mo['head']}): {nparam / 1e6:.2f} M parameters, "
            f"{len(train_ds)} train / {len(val_ds)} val views, {world} process(es) on {device}")
    return TrainRun(config=config, options=tr, info=info, device=device, world=world,
                    is_main=is_main, say=say, out=out, bench_hash=bench_hash,
                    bench_config=bench_config, model=model, net=net, opt=opt,
                    criterion=criterion, method_loss=method_loss, train_ds=train_ds,
                    val_ds=val_ds, sampler=sampler, loader=loader, val_loader=val_loader,
                    steps_per_epoch=len(loader), start_epoch=start_epoch, end_epoch=end_epoch,
                    step=step, history=history)


def train_one_epoch(run: TrainRun, epoch: int, bar: Progress) -> dict:
    """The epoch step of :func:`train`: one pass over this process's share of the train split
    in the order of epoch ``epoch`` (0-based), one optimiser step per batch at the scheduled
    learning rate; advances ``run.step``. Returns the epoch's record: ``epoch`` (1-based),
    ``step``, ``lr`` (the schedule's after the epoch) and the mean ``loss``, ``loss_ce``,
    ``loss_l1``, ``loss_iou`` over its batches."""
    tr = run.options
    run.sampler.set_epoch(epoch)
    run.train_ds.set_epoch(epoch)
    run.net.train()
    sums = {"loss": 0.0, "loss_ce": 0.0, "loss_l1": 0.0, "loss_iou": 0.0}
    nb = 0
    for batch in run.loader:
        lr = lr_at(run.step, run.steps_per_epoch, tr)
        for g in run.opt.param_groups:
            g["lr"] = lr
        dev = to_device(batch, run.device)
        outputs = run.net(model_inputs(dev))
        targets = targets_from_batch(dev, run.config["min_visibility"], run.info["num_classes"])
        losses = (run.method_loss(dev, outputs, targets) if run.method_loss is not None
                  else run.criterion(outputs, targets))
        run.opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        if tr.clip_norm:
            nn.utils.clip_grad_norm_(run.model.parameters(), tr.clip_norm, foreach=True)
        run.opt.step()
        run.step += 1
        nb += 1
        for k in sums:
            v = losses.get(k, 0.0)
            sums[k] += float(v.detach() if torch.is_tensor(v) else v)
        bar.advance(info=f"epoch {epoch + 1}/{int(tr.epochs)} "
                         f"loss {float(losses['loss'].detach()):.3f}")
    return {"epoch": epoch + 1, "step": run.step,
            "lr": lr_at(run.step, run.steps_per_epoch, tr),
            **{k: v / max(1, nb) for k, v in sums.items()}}


def validate_epoch(run: TrainRun, epoch: int, last: bool,
                   score_val: ScoreVal | None) -> dict:
    """The validation step of :func:`train` after epoch ``epoch`` (0-based): on the main
    process the val losses (:func:`validate`) and what ``score_val`` adds; the other processes
    wait for it. Returns the entries for the epoch's record (none on the other processes)."""
    entries: dict = {}
    if run.is_main:
        metrics, views = validate(run.model, run.val_loader, run.criterion, run.device,
                                  run.config["top_k"], run.config["min_visibility"])
        entries.update(metrics)
        if score_val is not None:
            entries.update(score_val(views, epoch=epoch + 1, last=last, out=run.out))
    if run.distributed:
        torch.distributed.barrier()
    return entries


def save_epoch(run: TrainRun, rec: dict, best_before: float | None) -> None:
    """The save step of :func:`train` (main process) after the epoch of record ``rec``:
    ``last.pt``; ``best.pt`` too when ``rec``'s ``val_average`` beats ``best_before`` (the
    best of the epochs before) or there is none yet; ``rec`` appended to ``metrics.jsonl``."""
    ckpt = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
        "config": run.config, "info": run.info, "manifest_hash": run.bench_hash,
        "bench_config_hash": run.bench_config, "epoch": rec["epoch"], "step": run.step,
        "history": run.history, "model": run.model.state_dict(),
        "optimizer": run.opt.state_dict(), "rng_cpu": torch.get_rng_state(),
        "rng_cuda": torch.cuda.get_rng_state_all() if run.device.type == "cuda" else [],
    }
    save_checkpoint(run.ckpt_path, ckpt)
    score = rec.get("val_average")
    if score is not None and (best_before is None or score > best_before
                              or not (run.out / "best.pt").is_file()):
        save_checkpoint(run.out / "best.pt", ckpt)
    with open(run.out / "metrics.jsonl", "a") as fh:
        fh.write(json.dumps(rec) + "\n")


def _epoch_line(rec: dict, epochs: int, elapsed: float, eta: float) -> str:
    """The log line of an epoch's record (seconds ``elapsed`` and ``eta``)."""
    val = ""
    if "val_mAP" in rec and rec["val_mAP"]:
        val = f" val mAP@0.1 {rec['val_mAP'].get('0.1') or 0:.3f}"
    elif "val_loss" in rec:
        val = f" val loss {rec['val_loss']:.3f}"
    return (f"epoch {rec['epoch']}/{epochs} loss {rec['loss']:.4f} (ce {rec['loss_ce']:.3f}"
            f" l1 {rec['loss_l1']:.3f} iou {rec['loss_iou']:.3f}) lr {rec['lr']:.2e}"
            f"{val} elapsed {_fmt_time(elapsed)} eta {_fmt_time(eta)}")


@holds_folder_lock(lambda a: a["cfg"].out if _dist_info()[1] == 0 else None, "train-model")
def train(cfg: TrainConfig, log: Callable[[str], None] = print,
          score_val: ScoreVal | None = None,
          on_epoch: Callable[[dict], None] | None = None) -> dict:
    """Train (or resume) one run; returns ``{"out", "checkpoint", "epoch", "history",
    "best_checkpoint"}`` (``best_checkpoint``: ``OUT/best.pt`` or None).

    The steps, as DETR's engine has them: :func:`setup_run`, then per epoch
    :func:`train_one_epoch`, :func:`validate_epoch` (every ``val_every`` epochs and after the
    last, when the val split has views) and :func:`save_epoch`.

    ``score_val`` (:data:`ScoreVal`) scores each validation, e.g.
    :func:`nerflocbench.evaluation.validation.validation_callback` (mAP, ``best.pt`` and
    ``predictions_val.json``); None: validation reports the losses only.

    ``on_epoch(rec)`` (main process) receives each epoch's record once it is appended to
    ``metrics.jsonl``, e.g. :func:`nerflocbench.training.tensorboard.tensorboard_scalars`.

    The main process holds the lock of ``OUT`` (:mod:`nerflocbench.locking`) for the whole
    run: a second run into the same folder is refused, a dead run's lock taken over."""
    keep_freed_memory()   # freed tensors reused, not zero-filled anew (no number changes)
    run = setup_run(cfg, log)
    epochs = int(run.options.epochs)
    first_step, t_start = run.step, time.perf_counter()
    total_steps = (run.end_epoch - run.start_epoch) * run.steps_per_epoch
    with Progress(f"train {run.config['method']}", total=total_steps,
                  enabled=run.is_main and cfg.progress) as bar:
        for epoch in range(run.start_epoch, run.end_epoch):
            rec = train_one_epoch(run, epoch, bar)
            last = epoch + 1 == epochs
            if run.val_loader is not None and ((epoch + 1) % int(run.options.val_every) == 0
                                               or last):
                rec.update(validate_epoch(run, epoch, last, score_val))
            best_before = _best_val(run.history)
            run.history.append(rec)
            if run.is_main:
                save_epoch(run, rec, best_before)
                if on_epoch is not None:
                    on_epoch(rec)
                done = run.step - first_step
                elapsed = time.perf_counter() - t_start
                run.say(_epoch_line(rec, epochs, elapsed,
                                    elapsed / max(1, done) * (total_steps - done)))
            if run.distributed:
                torch.distributed.barrier()
    run.train_ds.close()
    run.val_ds.close()
    best = run.out / "best.pt"
    return {"out": str(run.out), "checkpoint": str(run.ckpt_path), "epoch": run.end_epoch,
            "history": run.history, "best_checkpoint": str(best) if best.is_file() else None}


def _best_val(history: list[dict]) -> float | None:
    """The highest ``val_average`` in ``history`` so far (None before any validation)."""
    vals = [r["val_average"] for r in history if r.get("val_average") is not None]
    return max(vals) if vals else None
