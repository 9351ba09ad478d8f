"""The shared trainer: any registered method, one or many processes, resumable.

Methods. ``register_method(name, build_fn)`` adds a method to ``METHODS``; ``build_fn(options,
info) -> nn.Module`` gets ``options`` (the preset's ``model`` dict plus ``modality``,
``streams``, ``fusion``, ``head``) and ``info`` (``num_samples`` N, ``height`` H, ``width`` W,
``num_classes`` from the benchmark). The network's ``forward(batch)`` takes a batch of
:func:`~nerflocbench.dataset.torch_dataset.collate_views` on the device (float16 samples cast to
float32) and returns ``{"logits": (B, J, C+1), "corners": (B, J, 8, 3)}`` in the normalised
frame of :mod:`.detections`; the input adapter (how samples become tokens or features) is the
network's own business. ``nerfloc`` is registered here. A network may define
``loss(batch, outputs, targets) -> dict`` (``targets`` from
:func:`~.losses.targets_from_batch`; the dict holds the scalar ``loss`` to minimise and
optionally ``loss_ce``, ``loss_l1``, ``loss_iou``, logged as 0 when absent): training then uses it
instead of the shared set criterion (validation always reports the set criterion on the eval-mode
outputs ``{"logits", "corners"}``).

Schedule. AdamW; the learning rate is a pure function of the global step: linear warm-up from
``warmup_lr`` to ``lr`` over ``warmup_epochs`` epochs, then a cosine to ``min_lr`` at the last
epoch; gradients clipped to ``clip_norm`` (global L2 norm).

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch import nn
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from ..dataset.manifest import manifest_hash
from ..dataset.shards import OBJECTRON_CLASSES
from ..dataset.torch_dataset import NeRFLocDataset, collate_views, parse_modality
from ..errors import NerfLocBenchError, one_line
from ..locking import holds_folder_lock
from ..progress import Progress
from .detections import decode, gt_ignore, gt_record, to_device
from .losses import SetCriterion, targets_from_batch

CHECKPOINT_FORMAT = "nerflocbench-checkpoint"
CHECKPOINT_VERSION = 1
STREAM_CHOICES = {"both": ("fine", "coarse"), "fine": ("fine",), "coarse": ("coarse",)}
#: A method's modality when none is asked: NeRF-Loc's headline row uses the samples X alone
#: (the paper's Table 1 equals the X row of its modality table); the baselines all three.
DEFAULT_MODALITY = {"nerfloc": "X"}
FALLBACK_MODALITY = "X+C+D"


def default_modality(method: str) -> str:
    """The modality ``method`` trains on when none is given (see :data:`DEFAULT_MODALITY`)."""
    return DEFAULT_MODALITY.get(method, FALLBACK_MODALITY)

METHODS: dict[str, Callable[[dict, dict], nn.Module]] = {}


def register_method(name: str, build_fn: Callable[[dict, dict], nn.Module]) -> None:
    """Make ``name`` trainable: ``build_fn(options, info) -> nn.Module`` (see the module doc)."""
    METHODS[name] = build_fn


def _build_nerfloc(options: dict, info: dict) -> nn.Module:
    from nerflocbench.model import build_nerfloc
    return build_nerfloc(options, info)


register_method("nerfloc", _build_nerfloc)


def load_plugins() -> None:
    """Import ``nerflocbench.baselines`` so that its methods register themselves; a broken
    install (an ImportError inside it) is reported, not swallowed."""
    try:
        import nerflocbench.baselines  # noqa: F401
    except ImportError as exc:
        raise NerfLocBenchError(f"cannot load the baselines (nerflocbench.baselines): "
                                f"{one_line(exc)}") from exc

#: Presets: ``model`` options (architecture) and ``train`` options (optimisation).
PRESETS: dict[str, dict] = {
    # The paper's: d = 256, 4 encoder layers per stream, 4 decoder layers, J = 100,
    # AdamW lr 5e-4, 9 warm-up epochs from 1e-6, batch 8, 500 epochs.
    "default": {
        "model": {"d_model": 256, "num_heads": 8, "enc_layers": 4, "dec_layers": 4,
                  "ff_dim": 1024, "dropout": 0.1, "proj_hidden": 256, "num_queries": 100,
                  "patch": 10, "slice_pool": 6, "tokens": "auto", "up": True, "head": "corners"},
        "train": {"epochs": 500, "batch_size": 8, "lr": 5e-4, "warmup_epochs": 9,
                  "warmup_lr": 1e-6, "min_lr": 0.0, "weight_decay": 1e-4, "clip_norm": 0.1,
                  "val_every": 10, "downsample": 1, "num_workers": 2, "augment": True},
    },
    # Small enough to train on the tiny demo shards on 2 CPU cores within minutes. NeRF-Loc's
    # tokens, decoder, head, sizes and refinement chosen by measurement on the demo's bench
    # (README, "Choices"): spatial cells of 4 x 4 rays x 8 samples, the dense decoder (one box
    # per cell), upright boxes with per-class sizes in metres, then two crop refinement steps
    # (8^3 opacity grid around each of the 32 likeliest boxes; classes corrected too); the
    # criterion's rotation term (weight 1) for every method trained with the set criterion.
    "tiny": {
        "model": {"d_model": 64, "num_heads": 4, "enc_layers": 2, "dec_layers": 2,
                  "ff_dim": 128, "dropout": 0.0, "proj_hidden": 128, "num_queries": 12,
                  "patch": 4, "slice_pool": 3, "tokens": "spatial", "depth_group": 8,
                  "up": True, "head": "box", "class_sizes": True, "decoder": "dense",
                  "metric_sizes": True, "upright": True, "crop_refine": 8, "crop_steps": 2,
                  "crop_classify": True},
        "train": {"epochs": 200, "batch_size": 4, "lr": 1e-3, "warmup_epochs": 2,
                  "warmup_lr": 1e-6, "min_lr": 1e-5, "weight_decay": 1e-4, "clip_norm": 1.0,
                  "val_every": 20, "downsample": 1, "num_workers": 0, "augment": True,
                  "weight_rot": 1.0},
    },
}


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
    model_overrides: dict = field(default_factory=dict)
    train_overrides: dict = field(default_factory=dict)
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
        model = {**PRESETS[self.preset]["model"], **self.model_overrides,
                 "modality": modality, "fusion": self.fusion, "streams": self.streams,
                 "head": self.head or PRESETS[self.preset]["model"].get("head", "corners")}
        train = {**PRESETS[self.preset]["train"], **self.train_overrides}
        if self.epochs is not None:
            train["epochs"] = int(self.epochs)
        if self.batch_size is not None:
            train["batch_size"] = int(self.batch_size)
        if train["epochs"] < 1 or train["batch_size"] < 1:
            raise NerfLocBenchError("epochs and batch size must be at least 1")
        return {"method": self.method, "preset": self.preset, "seed": int(self.seed),
                "model": model, "train": train, "top_k": int(self.top_k),
                "min_visibility": float(self.min_visibility)}


def lr_at(step: int, steps_per_epoch: int, train: dict) -> float:
    """Learning rate at global step ``step`` (warm-up, then cosine; see the module doc)."""
    e = step / max(1, steps_per_epoch)
    warm, total = float(train["warmup_epochs"]), float(train["epochs"])
    base, low = float(train["lr"]), float(train["min_lr"])
    if e < warm:
        return float(train["warmup_lr"]) + (base - float(train["warmup_lr"])) * e / warm
    frac = min(1.0, (e - warm) / max(1e-12, total - warm))
    return low + 0.5 * (base - low) * (1.0 + math.cos(math.pi * frac))


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA (this process's local rank) when available, else CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise NerfLocBenchError("--device cuda but no CUDA device is available")
        return torch.device("cuda", local_rank)
    return torch.device(name)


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
    from ..dataset.torch_dataset import load_manifest
    return load_manifest(bench_dir).get("config_hash")


def check_bench_config(state: dict, bench_dir: str | os.PathLike, where: str) -> None:
    """Refuse to run a checkpoint on shards built with another configuration than the ones it
    was trained on (checkpoints from before this check carry no hash and pass)."""
    trained = state.get("bench_config_hash")
    here = bench_config_hash(bench_dir)
    if trained and here and trained != here:
        raise NerfLocBenchError(f"{where} was trained on shards of build configuration "
                                f"{trained[:12]}..., {bench_dir} holds {here[:12]}...: build the "
                                f"clips with `nerflocbench build --like <training bench>`")


def build_model(config: dict, info: dict) -> nn.Module:
    """The network of a resolved config (``TrainConfig.resolve()``) for a benchmark's ``info``."""
    if config["method"] not in METHODS:
        load_plugins()
    return METHODS[config["method"]](dict(config["model"]), dict(info))


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save`` to ``path.<pid>.tmp`` (unique per process), fsync, then ``os.replace``
    onto ``path``."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        torch.save(state, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint, read with ``weights_only=True`` (no pickled objects)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise NerfLocBenchError(f"{path}: not a nerflocbench checkpoint")
    return state


def load_model(path: str | os.PathLike) -> tuple[nn.Module, dict]:
    """(network in eval mode with the checkpoint's weights, checkpoint dict)."""
    state = load_checkpoint(path)
    model = build_model(state["config"], state["info"])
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
        out = model(dev)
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


@holds_folder_lock(lambda a: a["cfg"].out if _dist_info()[1] == 0 else None, "train-model")
def train(cfg: TrainConfig, log: Callable[[str], None] = print,
          score_val: ScoreVal | None = None) -> dict:
    """Train (or resume) one run; returns ``{"out", "checkpoint", "epoch", "history",
    "best_checkpoint"}`` (``best_checkpoint``: ``OUT/best.pt`` or None).

    ``score_val`` (:data:`ScoreVal`) scores each validation, e.g.
    :func:`nerflocbench.evaluation.validation.validation_callback` (mAP, ``best.pt`` and
    ``predictions_val.json``); None: validation reports the losses only.

    The main process holds the lock of ``OUT`` (:mod:`nerflocbench.locking`) for the whole
    run: a second run into the same folder is refused, a dead run's lock taken over."""
    world, rank, local_rank = _dist_info()
    distributed = world > 1
    device = pick_device(cfg.device, local_rank)
    if distributed and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    is_main = rank == 0
    say = log if is_main else (lambda *_: None)
    out = Path(cfg.out)
    ckpt_path = out / "last.pt"
    bench_hash = manifest_hash(cfg.bench)
    bench_config = bench_config_hash(cfg.bench)

    state = None
    if ckpt_path.is_file():
        if not cfg.resume:
            raise NerfLocBenchError(f"{ckpt_path} exists: pass --resume to continue it, or "
                                    f"choose another --out")
        state = load_checkpoint(ckpt_path)
        if state["manifest_hash"] != bench_hash:
            raise NerfLocBenchError(f"{ckpt_path} was trained on a benchmark with another "
                                    f"manifest (hash {state['manifest_hash'][:12]}...)")
        config = state["config"]

        def flat(d, prefix=""):  # {"model": {"fusion": ...}} -> {"model.fusion": ...}
            items = {}
            for key, value in d.items():
                if isinstance(value, dict):
                    items.update(flat(value, f"{prefix}{key}."))
                else:
                    items[f"{prefix}{key}"] = value
            return items

        def canonical(d):
            return flat(json.loads(json.dumps(d, sort_keys=True, default=str)))

        # Everything but the epoch count (more epochs continue the run) must be the run's:
        # checked before anything in OUT is written, so a refused resume changes nothing.
        ran, asked = canonical(config), canonical(cfg.resolve())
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
                                    f"options (see {out / 'config.json'}) or choose another "
                                    f"--out")
        if cfg.epochs is not None:
            config["train"]["epochs"] = int(cfg.epochs)
        say(f"resuming {ckpt_path} after epoch {state['epoch']}")
    else:
        if cfg.resume:
            say(f"no checkpoint in {out}: starting a new run")
        config = cfg.resolve()
    tr, mo = config["train"], config["model"]

    streams = STREAM_CHOICES[mo["streams"]]
    train_ds = NeRFLocDataset(cfg.bench, "train", streams=streams, modality=mo["modality"],
                              downsample=tr["downsample"], augment=bool(tr.get("augment")),
                              seed=config["seed"])
    info = dataset_info(train_ds) if state is None else state["info"]
    val_ds = NeRFLocDataset(cfg.bench, "val", streams=streams, modality=mo["modality"],
                            downsample=tr["downsample"])

    torch.manual_seed(config["seed"])
    model = build_model(config, info).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=tr["lr"], weight_decay=tr["weight_decay"])
    start_epoch, step, history = 0, 0, []
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start_epoch, step, history = int(state["epoch"]), int(state["step"]), list(state["history"])
        torch.set_rng_state(state["rng_cpu"])
        if device.type == "cuda" and state.get("rng_cuda"):
            torch.cuda.set_rng_state_all(state["rng_cuda"])
    net = model
    if distributed:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    weights = {k: float(tr[k]) for k in ("weight_l1", "weight_iou", "weight_size", "weight_rot") if k in tr}
    criterion = SetCriterion(num_classes=info["num_classes"], anchor_k=int(tr.get("anchor_k", 4)),
                             box_orders=str(tr.get("box_orders", "symmetries")), **weights)
    method_loss = getattr(model, "loss", None)  # a method's own training loss, if it has one
    if not callable(method_loss):
        method_loss = None
    if isinstance(getattr(model, "criterion", None), SetCriterion):
        model.criterion = criterion   # a method's own loss built on the set criterion: the
        #                               train options' weights and orders apply to it too
    sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True,
                                 seed=config["seed"], drop_last=False)
    loader = _loader(train_ds, tr["batch_size"], sampler, tr["num_workers"])
    val_loader = _loader(val_ds, tr["batch_size"], None, tr["num_workers"]) if len(val_ds) else None
    steps_per_epoch = len(loader)
    epochs = int(tr["epochs"])
    end_epoch = epochs if cfg.stop_after is None else min(epochs, start_epoch + cfg.stop_after)

    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(
            {"config": config, "info": info, "manifest_hash": bench_hash,
             "bench": str(cfg.bench)}, indent=2))
        nparam = sum(p.numel() for p in model.parameters())
        say(f"{config['method']} ({config['preset']}, {mo['modality']}, streams {mo['streams']}, "
            f"fusion {mo['fusion']}, head {mo['head']}): {nparam / 1e6:.2f} M parameters, "
            f"{len(train_ds)} train / {len(val_ds)} val views, {world} process(es) on {device}")

    t_start = time.perf_counter()
    done_steps = 0
    total_steps = (end_epoch - start_epoch) * steps_per_epoch
    with Progress(f"train {config['method']}", total=total_steps,
                  enabled=is_main and cfg.progress) as bar:
        for epoch in range(start_epoch, end_epoch):
            sampler.set_epoch(epoch)
            train_ds.set_epoch(epoch)
            net.train()
            sums = {"loss": 0.0, "loss_ce": 0.0, "loss_l1": 0.0, "loss_iou": 0.0}
            nb = 0
            for batch in loader:
                lr = lr_at(step, steps_per_epoch, tr)
                for g in opt.param_groups:
                    g["lr"] = lr
                dev = to_device(batch, device)
                outputs = net(dev)
                targets = targets_from_batch(dev, config["min_visibility"], info["num_classes"])
                losses = (method_loss(dev, outputs, targets) if method_loss is not None
                          else criterion(outputs, targets))
                opt.zero_grad(set_to_none=True)
                losses["loss"].backward()
                if tr["clip_norm"]:
                    nn.utils.clip_grad_norm_(model.parameters(), tr["clip_norm"])
                opt.step()
                step += 1
                nb += 1
                done_steps += 1
                for k in sums:
                    v = losses.get(k, 0.0)
                    sums[k] += float(v.detach() if torch.is_tensor(v) else v)
                bar.advance(info=f"epoch {epoch + 1}/{epochs} loss {float(losses['loss'].detach()):.3f}")
            rec = {"epoch": epoch + 1, "step": step, "lr": lr_at(step, steps_per_epoch, tr),
                   **{k: v / max(1, nb) for k, v in sums.items()}}
            last = epoch + 1 == epochs
            if val_loader is not None and ((epoch + 1) % int(tr["val_every"]) == 0 or last):
                if is_main:
                    metrics, views = validate(model, val_loader, criterion, device,
                                              config["top_k"], config["min_visibility"])
                    rec.update(metrics)
                    if score_val is not None:
                        rec.update(score_val(views, epoch=epoch + 1, last=last, out=out))
                if distributed:
                    torch.distributed.barrier()
            best_before = _best_val(history)
            history.append(rec)
            if is_main:
                ckpt = {
                    "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                    "config": config, "info": info, "manifest_hash": bench_hash,
                    "bench_config_hash": bench_config, "epoch": epoch + 1, "step": step, "history": history,
                    "model": model.state_dict(), "optimizer": opt.state_dict(),
                    "rng_cpu": torch.get_rng_state(),
                    "rng_cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else [],
                }
                save_checkpoint(ckpt_path, ckpt)
                score = rec.get("val_average")
                if score is not None and (best_before is None or score > best_before
                                          or not (out / "best.pt").is_file()):
                    save_checkpoint(out / "best.pt", ckpt)
                with open(out / "metrics.jsonl", "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                elapsed = time.perf_counter() - t_start
                eta = elapsed / max(1, done_steps) * (total_steps - done_steps)
                val = ""
                if "val_mAP" in rec and rec["val_mAP"]:
                    val = f" val mAP@0.1 {rec['val_mAP'].get('0.1') or 0:.3f}"
                elif "val_loss" in rec:
                    val = f" val loss {rec['val_loss']:.3f}"
                say(f"epoch {epoch + 1}/{epochs} loss {rec['loss']:.4f} (ce {rec['loss_ce']:.3f}"
                    f" l1 {rec['loss_l1']:.3f} iou {rec['loss_iou']:.3f}) lr {rec['lr']:.2e}"
                    f"{val} elapsed {_fmt_time(elapsed)} eta {_fmt_time(eta)}")
            if distributed:
                torch.distributed.barrier()
    train_ds.close()
    val_ds.close()
    best = out / "best.pt"
    return {"out": str(out), "checkpoint": str(ckpt_path), "epoch": end_epoch,
            "history": history, "best_checkpoint": str(best) if best.is_file() else None}


def _best_val(history: list[dict]) -> float | None:
    """The highest ``val_average`` in ``history`` so far (None before any validation)."""
    vals = [r["val_average"] for r in history if r.get("val_average") is not None]
    return max(vals) if vals else None
