"""Benchmark: the training loop's exact speed-ups, the old path and the new side by side (CPU).

    python benchmarks/train_speedups.py --bench demo_out/bench [--methods nerfloc,3detr,cdpn,detr3d]
                                        [--batches 9] [--rounds 5] [--busy 0]

For each method (its tiny preset's network, built as ``train-model`` builds it, on the bench's
training split; batch 4, one thread) three parts of a training step:

- ``items``: ``--batches`` batches of augmented training items read from the shards every time
  (``cache_mb=0``, the old path) against read from the item cache (filled beforehand);
- ``crop``: the crop cascade on the batch's ground-truth boxes (jittered, as many as the
  cascade refines), each step computing its own opacity volumes (the old path) against the
  volumes computed once for all steps;
- ``optim``: gradient clip and AdamW over the network's parameters with the per-parameter loop
  (the old path) against the multi-tensor (foreach) kernels;
- ``jitter``: the colour augmentation of a batch's items (both streams) on the interleaved
  (rgb, sigma) channels (the old path) against on a channel-major copy;
- ``fps`` (methods that sample point clouds, 3detr): every farthest-point sampling of a
  forward pass on the batch (the same clouds, sizes and counts) with the torch loop (the old
  path) against the numpy loop the CPU takes now.

Before timing, each new path's results are checked equal to the old one's, bit for bit (items,
refined boxes and logits, parameters after three updates, jittered items, sampled indices). Old and new alternate within each
of ``--rounds`` rounds; the table gives the median milliseconds per batch and old / new.
``--busy N`` keeps N ``python -c "while True: pass"`` processes running for the whole run (the
machine is only as quiet as it is otherwise: the load average is printed).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time

import numpy as np
import torch

import busy
import nerflocbench.baselines.common as baseline_common
from nerflocbench.allocator import keep_freed_memory
from nerflocbench.dataset.torch_dataset import (STREAM_CHOICES, NeRFLocDataset, collate_views,
                                                jitter_colour)
from nerflocbench.model.crop import refine_top
from nerflocbench.detection.frame import normalise
from nerflocbench.training.config import TrainConfig, build_model
from nerflocbench.training.trainer import dataset_info

BATCH = 4


def datasets(bench: str, model_cfg: dict, batches: int):
    kw = dict(streams=STREAM_CHOICES[model_cfg["streams"]], modality=model_cfg["modality"],
              augment=True, seed=0)
    old, new = NeRFLocDataset(bench, "train", **kw), NeRFLocDataset(bench, "train",
                                                                    cache_mb=1024, **kw)
    idx = [i % len(old) for i in range(batches * BATCH)]
    for i in idx:                                     # fill the cache (and the OS file cache)
        new[i], old[i]
    return old, new, idx


def read_batches(ds, idx):
    return [collate_views([ds[i] for i in idx[s:s + BATCH]]) for s in range(0, len(idx), BATCH)]


def crop_inputs(cascade, batch, num_classes: int):
    """Each view's ground-truth boxes (normalised), jittered, as many as the cascade refines,
    with random logits over the classes and no-object."""
    g = torch.Generator().manual_seed(0)
    gt = normalise(batch["gt_corners"][:, :, 1:].float(), batch["t"].float())   # (B, O, 8, 3)
    j = cascade.top
    reps = -(-j // gt.shape[1])
    corners = gt.repeat(1, reps, 1, 1)[:, :j]
    corners = corners + 0.03 * torch.randn(corners.shape[:2] + (1, 3), generator=g)
    logits = torch.randn(corners.shape[0], j, num_classes + 1, generator=g)
    return corners, logits


def crop_old(cascade, corners, logits, batch):
    for step in cascade:                              # each step reads its own volumes
        corners, logits = refine_top(step, corners, logits, batch, cascade.top)
    return corners, logits


def crop_new(cascade, corners, logits, batch):
    return cascade(corners, logits, batch)[:2]


def optimiser(model, foreach: bool):
    params = [p for p in model.parameters() if p.requires_grad]
    g = torch.Generator().manual_seed(1)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g) * 1e-3
    opt = torch.optim.AdamW(params, lr=1e-3, weight_decay=1e-4, foreach=foreach)

    def step():
        torch.nn.utils.clip_grad_norm_(params, 1.0, foreach=foreach)
        opt.step()
    return params, step


def jitter_old(item: dict, rng, strength: float = 0.15) -> dict:
    """The colour jitter as it was: the same draws and numbers, on the interleaved channels."""
    gain = torch.as_tensor(1.0 + rng.uniform(-strength, strength, 3), dtype=torch.float32)
    offset = float(rng.uniform(-strength, strength) * 0.5)
    out = dict(item)
    for key, val in item.items():
        if key.endswith("_samples"):
            s = val.clone()
            s[..., :3] = (val[..., :3].float() * gain + offset).clamp(0, 1).to(val.dtype)
            out[key] = s
        elif key.endswith("_rgb"):
            out[key] = (val * gain + offset).clamp(0, 1)
    return out


def jitter_items(fn, items: list[dict]) -> list[dict]:
    return [fn(it, np.random.default_rng(i)) for i, it in enumerate(items)]


def fps_calls(model, batch) -> list[tuple[torch.Tensor, int]]:
    """The (cloud, count) of every farthest-point sampling of ``model``'s forward on ``batch``
    (none for a method that samples no clouds)."""
    calls, real = [], baseline_common.farthest_point_sample

    def record(xyz, m):
        calls.append((xyz.detach().clone(), m))
        return real(xyz, m)
    modules = [sys.modules[name] for name in ("nerflocbench.baselines.common",
                                               "nerflocbench.baselines.threedetr")
               if name in sys.modules]
    saved = [getattr(mod, "farthest_point_sample", None) for mod in modules]
    for mod in modules:
        mod.farthest_point_sample = record
    try:
        with torch.no_grad():
            model(batch)
    finally:
        for mod, fn in zip(modules, saved):
            mod.farthest_point_sample = fn
    return calls


def timed(fn, n: int = 1) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1000.0


def bench_method(bench: str, method: str, batches: int, rounds: int) -> list[tuple]:
    cfg = TrainConfig(bench=bench, method=method, preset="tiny").resolve()
    old_ds, new_ds, idx = datasets(bench, cfg["model"], batches)
    info = dataset_info(old_ds)
    torch.manual_seed(0)
    model = build_model(cfg, info).train()
    rows = []

    a, b = read_batches(old_ds, idx), read_batches(new_ds, idx)
    assert all(torch.equal(x[k], y[k]) for x, y in zip(a, b) for k in x if torch.is_tensor(x[k]))
    times = {"old": [], "new": []}
    for _ in range(rounds):
        times["old"].append(timed(lambda: read_batches(old_ds, idx)) / batches)
        times["new"].append(timed(lambda: read_batches(new_ds, idx)) / batches)
    rows.append(("items", times))

    cascade = getattr(model, "refiners", None)
    if cascade is not None:
        batch = a[0]
        corners, logits = crop_inputs(cascade, batch, int(info["num_classes"]))
        with torch.no_grad():
            co, lo = crop_old(cascade, corners, logits, batch)
            cn, ln = crop_new(cascade, corners, logits, batch)
            assert torch.equal(co, cn) and torch.equal(lo, ln)
            times = {"old": [], "new": []}
            for _ in range(rounds):
                times["old"].append(timed(lambda: crop_old(cascade, corners, logits, batch), 3))
                times["new"].append(timed(lambda: crop_new(cascade, corners, logits, batch), 3))
        rows.append(("crop", times))

    m_old, m_new = copy.deepcopy(model), copy.deepcopy(model)
    (p_old, s_old), (p_new, s_new) = optimiser(m_old, False), optimiser(m_new, True)
    for _ in range(3):
        s_old()
        s_new()
    assert all(torch.equal(x, y) for x, y in zip(p_old, p_new))
    times = {"old": [], "new": []}
    for _ in range(rounds):
        times["old"].append(timed(s_old, 10))
        times["new"].append(timed(s_new, 10))
    rows.append(("optim", times))

    items = [new_ds._cache[i] for i in idx[:BATCH]]      # as read, before any augmentation
    ja, jb = jitter_items(jitter_old, items), jitter_items(jitter_colour, items)
    assert all(torch.equal(x[k], y[k]) and x[k].dtype == y[k].dtype
               for x, y in zip(ja, jb) for k in x if torch.is_tensor(x[k]))
    times = {"old": [], "new": []}
    for _ in range(rounds):
        times["old"].append(timed(lambda: jitter_items(jitter_old, items), 5))
        times["new"].append(timed(lambda: jitter_items(jitter_colour, items), 5))
    rows.append(("jitter", times))

    calls = fps_calls(model, a[0])
    if calls:
        fps_old = lambda: [baseline_common._fps_torch(x, m) for x, m in calls]  # noqa: E731
        fps_new = lambda: [baseline_common._fps_numpy(x, m) for x, m in calls]  # noqa: E731
        assert all(torch.equal(x, y) for x, y in zip(fps_old(), fps_new()))
        times = {"old": [], "new": []}
        for _ in range(rounds):
            times["old"].append(timed(fps_old, 3))
            times["new"].append(timed(fps_new, 3))
        rows.append(("fps", times))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", required=True, help="a built benchmark (e.g. demo_out/bench)")
    ap.add_argument("--methods", default="nerfloc,3detr,cdpn,detr3d")
    ap.add_argument("--batches", type=int, default=9)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--busy", type=int, default=0, help="busy-loop processes during the run")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    keep_freed_memory()                  # as in a training (both paths alike)
    with busy.running(args.busy):
        print(f"== training-loop speed-ups: ms per batch of {BATCH} (median of {args.rounds} "
              f"rounds), old path / new path; one thread; busy processes: {args.busy}; load "
              f"average {os.getloadavg()[0]:.2f}")
        print(f"{'method':8s} {'part':6s} {'old ms':>9s} {'new ms':>9s} {'old/new':>8s}")
        for method in args.methods.split(","):
            for part, t in bench_method(args.bench, method, args.batches, args.rounds):
                o, n = statistics.median(t["old"]), statistics.median(t["new"])
                print(f"{method:8s} {part:6s} {o:9.2f} {n:9.2f} {o / n:8.2f}", flush=True)
        print("(every new path gave the old path's numbers bit for bit before it was timed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
