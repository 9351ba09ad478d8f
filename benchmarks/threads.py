"""Benchmark: torch intra-op thread counts on a quiet and on a busy machine, side by side.

Two workloads, each timed with every thread count of ``--threads`` (CPU, float32 / float64 as
the toolkit runs them):

- ``iou_3d``: exact 3D IoU of ``--pairs`` random overlapping box pairs (the small-kernel case:
  many short torch operations, as in matching and scoring);
- ``step``: forward + backward of a transformer of NeRF-Loc's ``default`` preset size
  (``d_model``, heads, encoder / decoder layers, feed-forward width and queries from
  ``nerflocbench.training.trainer.PRESETS``) on ``--tokens`` input tokens, batch ``--batch``
  (the matmul-heavy case).

Each cell runs the workload for about ``--seconds`` after a warm-up and reports work done per
wall-clock second. The ``busy`` column repeats everything while one ``python -c "while True:
pass"`` per usable CPU keeps the machine loaded (started before and killed right after that
column). The ``quiet`` column is only as quiet as the machine is: the load average is printed.

    python benchmarks/threads.py [--threads 1,2] [--pairs 4000] [--seconds 3] [--busy 1]

``--busy 1`` on a 2-core machine is the issue's case: one of the two cores busy.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import torch

import busy

from nerflocbench.geometry import iou_3d
from nerflocbench.threads import default_threads, usable_cpus
from nerflocbench.training.trainer import PRESETS


def iou_workload(pairs: int, seed: int):
    from iou3d import overlapping_pairs    # this folder's IoU benchmark (on sys.path)
    a, b = (torch.from_numpy(np.asarray(x)) for x in overlapping_pairs(pairs, seed))

    def run() -> float:
        iou_3d(a, b)
        return float(pairs)
    return run, "pairs/s", f"iou_3d, {pairs} pairs"


def step_workload(tokens: int, batch: int, seed: int):
    m = PRESETS["default"]["model"]
    torch.manual_seed(seed)
    net = torch.nn.Transformer(d_model=m["d_model"], nhead=m["num_heads"],
                               num_encoder_layers=m["enc_layers"],
                               num_decoder_layers=m["dec_layers"],
                               dim_feedforward=m["ff_dim"], dropout=0.0, batch_first=True)
    src = torch.randn(batch, tokens, m["d_model"])
    tgt = torch.randn(batch, m["num_queries"], m["d_model"])

    def run() -> float:
        net.zero_grad(set_to_none=True)
        net(src, tgt).square().mean().backward()
        return 1.0
    label = (f"step, d{m['d_model']} {m['enc_layers']}+{m['dec_layers']} layers, "
             f"{tokens} tokens x{batch}")
    return run, "steps/s", label


def fit_workload(seed: int):
    from nerflocbench.nerf.field import GridField
    from nerflocbench.nerf.presets import get_preset
    p = get_preset("tiny")
    torch.manual_seed(seed)
    field = GridField(np.zeros(3), np.ones(3), res=p.res_schedule[-1][1],
                      inner_fraction=p.inner_fraction, bg_res=p.bg_res, init_sigma=p.init_sigma,
                      samples_per_voxel=p.samples_per_voxel, samples_front=p.samples_front,
                      occ_threshold=p.occ_threshold, cull_transmittance=p.cull_transmittance)
    opt = torch.optim.Adam(field.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(seed)
    origins = torch.nn.functional.normalize(torch.randn(p.batch_rays, 3, generator=g), dim=-1) * 2
    dirs = torch.nn.functional.normalize(torch.randn(p.batch_rays, 3, generator=g) * 0.2
                                         - origins, dim=-1)
    colours = torch.rand(p.batch_rays, 3, generator=g)

    def run() -> float:
        out = field.render_rays(origins, dirs)
        loss = torch.mean((out["color"] - colours) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return 1.0
    return run, "iterations/s", f"fit iteration, tiny ({p.batch_rays} rays, res {field.res})"


def rate(run, threads: int, seconds: float) -> float:
    """Work per wall-clock second of ``run`` with ``threads`` torch threads."""
    torch.set_num_threads(threads)
    run()  # warm-up
    done, start = 0.0, time.perf_counter()
    while True:
        done += run()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


def fmt(value: float) -> str:
    return f"{value / 1000:,.1f}k" if value >= 10000 else f"{value:,.2f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--pairs", type=int, default=4000, help="box pairs for iou_3d")
    parser.add_argument("--tokens", type=int, default=256, help="input tokens of the step")
    parser.add_argument("--batch", type=int, default=2, help="batch of the step")
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per cell")
    parser.add_argument("--busy", type=int, default=None,
                        help="busy processes in the busy column (default: one per usable CPU)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    counts = [int(t) for t in args.threads.split(",")]
    if not counts or min(counts) < 1 or args.pairs < 1 or args.seconds <= 0:
        parser.error("need thread counts >= 1, --pairs >= 1 and --seconds > 0")
    cpus = usable_cpus()
    spinning = cpus if args.busy is None else args.busy
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {platform.processor() or platform.machine()}, {cpus} usable CPU(s) of "
          f"{os.cpu_count()}, load average {load:.2f} before the run, torch {torch.__version__}, "
          f"torch default {torch.get_num_threads()} thread(s), nerflocbench default "
          f"{default_threads(cpus)}; busy = {spinning} spinning process(es)")

    workloads = [iou_workload(args.pairs, args.seed),
                 step_workload(args.tokens, args.batch, args.seed),
                 fit_workload(args.seed)]
    results: dict[tuple[int, int, str], float] = {}
    for condition in ("quiet", "busy"):
        procs = busy.start(spinning) if condition == "busy" else []
        try:
            if procs:
                time.sleep(0.5)  # let them get going
            for w, (run, _, _) in enumerate(workloads):
                for n in counts:
                    results[w, n, condition] = rate(run, n, args.seconds)
        finally:
            busy.stop(procs)

    head = f"{'workload':<44} {'threads':>7} {'quiet':>12} {'busy':>12} {'busy/quiet':>10}"
    print(head)
    print("-" * len(head))
    for w, (_, unit, label) in enumerate(workloads):
        for n in counts:
            q, b = results[w, n, "quiet"], results[w, n, "busy"]
            print(f"{label:<44} {n:>7} {fmt(q):>12} {fmt(b):>12} {b / q:>9.2f}x")
        base = counts[0]
        for n in counts[1:]:
            print(f"{'  ' + str(n) + ' threads / ' + str(base):<44} {'':>7} "
                  f"{results[w, n, 'quiet'] / results[w, base, 'quiet']:>11.2f}x "
                  f"{results[w, n, 'busy'] / results[w, base, 'busy']:>11.2f}x")
        print(f"{'  (' + unit + ')':<44}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
