"""The shared training loop: any method of the registry, one or many processes, resumable.

The parts live beside it, one concept a module: :mod:`.registry` (the methods, their default
modality and the options each reads), :mod:`.config` (``TrainOptions``, the presets, the
override checks, ``TrainConfig`` and ``build_model``) and :mod:`.checkpoint` (writing and
reading checkpoints, ``Checkpoint``, ``load_model``, the resume check). ``TrainConfig`` and
``load_model`` are re-exported here, where the documentation names them.

The network's ``forward(batch)`` takes a batch of
:func:`~nerflocbench.dataset.torch_dataset.collate_views` on the device (float16 samples cast
to float32) and returns ``{"logits": (B, J, C+1), "corners": (B, J, 8, 3)}`` in the
normalised frame of :mod:`.detections`; the input adapter (how samples become tokens or
features) is the network's own business. A network may define ``loss(batch, outputs,
targets) -> dict`` (``targets`` from
:func:`~nerflocbench.detection.losses.targets_from_batch`; the dict holds the
scalar ``loss`` to minimise and optionally ``loss_ce``, ``loss_l1``, ``loss_iou``, logged as 0
when absent): training then uses it instead of the shared set criterion (validation always
reports the set criterion on the eval-mode outputs ``{"logits", "corners"}``).

Schedule. AdamW; the learning rate is a pure function of the global step: linear warm-up from
``warmup_lr`` to ``lr`` over ``warmup_epochs`` epochs, then a cosine to ``min_lr`` at the last
epoch; gradients clipped to ``clip_norm`` (global L2 norm).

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch import nn
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from ..allocator import keep_freed_memory
from ..atomic import write_text_atomic
from ..dataset.bench import Bench
from ..dataset.schema import OBJECTRON_CLASSES
from ..dataset.torch_dataset import STREAM_CHOICES, NeRFLocDataset, collate_views
from ..errors import NerfLocBenchError
from ..devices import resolve_device
from ..locking import holds_folder_lock
from ..progress import Progress
from .checkpoint import Checkpoint, checkpoint_state, load_model, resumed_or_new, save_checkpoint
from .config import TrainConfig, TrainOptions, build_model
from .detections import decode, gt_ignore, gt_record, model_inputs, to_device
from ..detection.losses import SetCriterion, targets_from_batch

__all__ = ["TrainConfig", "TrainRun", "load_model", "setup_run", "train", "train_one_epoch",
           "validate", "validate_epoch"]

#: MiB of shard items each training split keeps in memory per process (NeRFLocDataset's
#: ``cache_mb``): the tiny demo's whole training split (about 65 MiB) and more.
CACHE_MB = 512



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


def setup_run(cfg: TrainConfig, log: Callable[[str], None] = print,
              open_checkpoint: Callable[[Path], Checkpoint] | None = None) -> TrainRun:
    """The setup step of :func:`train`: device (and process group), configuration (new or
    resumed), datasets, network (seeded), optimiser, criterion and loaders; restores a
    resumed run's weights, optimiser, step, history and RNG states; writes ``config.json``.

    ``cfg.bench`` is a :class:`~nerflocbench.dataset.bench.Bench` or its folder (opened once
    here): verified for train and val, hashed and read by both datasets through that one
    object. ``open_checkpoint`` reads ``OUT/last.pt`` of a resume, once
    (:func:`~.checkpoint.resumed_or_new`)."""
    world, rank, local_rank = _dist_info()
    device = resolve_device(cfg.device, local_rank)
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    is_main = rank == 0
    say = log if is_main else (lambda *_: None)
    out = Path(cfg.out)
    # the one verification, before anything is read (free when the caller's Bench had it)
    bench = Bench.of(cfg.bench, ["train", "val"], checksums=True)
    bench_hash = bench.manifest_hash
    bench_config = bench.config_hash
    state, config = resumed_or_new(cfg, out / "last.pt", bench_hash, say, bench=bench,
                                   open_checkpoint=open_checkpoint)
    tr, mo = TrainOptions.from_dict(config["train"]), config["model"]

    streams = STREAM_CHOICES[mo["streams"]]
    # items as read stay in memory (the epochs after the first skip the shard reads) up to
    # CACHE_MB per split, when the loader has no worker processes (theirs end with each
    # epoch); the results do not depend on it
    cache = CACHE_MB if tr.num_workers == 0 else 0
    train_ds = NeRFLocDataset(bench, "train", streams=streams, modality=mo["modality"],
                              downsample=tr.downsample, augment=bool(tr.augment),
                              scale_jitter=float(tr.scale_jitter),
                              seed=config["seed"], cache_mb=cache)
    info = dataset_info(train_ds) if state is None else state["info"]
    val_ds = NeRFLocDataset(bench, "val", streams=streams, modality=mo["modality"],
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
        write_text_atomic(out / "config.json", json.dumps(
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
    ckpt = checkpoint_state(config=run.config, info=run.info, manifest_hash=run.bench_hash,
                            bench_config_hash=run.bench_config, epoch=rec["epoch"],
                            step=run.step, history=run.history, model=run.model,
                            optimizer=run.opt, device=run.device)
    save_checkpoint(run.ckpt_path, ckpt)
    score = rec.get("val_average")
    if score is not None and (best_before is None or score > best_before
                              or not (run.out / "best.pt").is_file()):
        save_checkpoint(run.out / "best.pt", ckpt)
    # the whole file rewritten atomically (a reader never sees half a line): the records
    # of the epochs before, as written, then this one
    log = run.out / "metrics.jsonl"
    before = log.read_text() if log.is_file() else ""
    write_text_atomic(log, before + json.dumps(rec) + "\n")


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
          on_epoch: Callable[[dict], None] | None = None,
          open_checkpoint: Callable[[Path], Checkpoint] | None = None) -> dict:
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

    ``cfg.bench``: a :class:`~nerflocbench.dataset.bench.Bench` or its folder (opened once);
    ``open_checkpoint``: how a resume reads ``OUT/last.pt``, once, under the lock (default
    :meth:`~.checkpoint.Checkpoint.load`).

    The main process holds the lock of ``OUT`` (:mod:`nerflocbench.locking`) for the whole
    run: a second run into the same folder is refused, a dead run's lock taken over."""
    keep_freed_memory()   # freed tensors reused, not zero-filled anew (no number changes)
    run = setup_run(cfg, log, open_checkpoint)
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
