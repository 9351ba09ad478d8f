"""Benchmark: thread counts on a quiet and on a busy machine, side by side, and the exact IoU
against the per-pair scipy reference under the same load.

Part 1, each workload timed with every count of ``--threads`` (CPU, float32 / float64 as the
toolkit runs them):

- ``iou_3d``: exact 3D IoU of ``--pairs`` random overlapping box pairs through the public API
  with ``threads=N`` (its chunks on N Python threads, one torch thread each: the thread policy
  of issue 28, whatever torch is set to);
- ``step``: forward + backward of a transformer of NeRF-Loc's ``default`` preset size
  (``d_model``, heads, encoder / decoder layers, feed-forward width and queries from
  ``nerflocbench.training.config.PRESETS``) on ``--tokens`` input tokens, batch ``--batch``,
  with ``torch.set_num_threads(N)`` (the matmul-heavy case);
- ``fit``: one tiny-preset NeRF fit iteration, ``torch.set_num_threads(N)``.

Part 2, the issue's comparison, quiet and busy: ``nerflocbench.geometry.iou_3d`` called as a
user calls it (torch left at its own default thread count; the call applies the policy), the
same kernel as it ran before issue 28 (torch's own OpenMP threads: ``iou_3d.__wrapped__``), and
``reference_iou_3d`` (scipy, one pair at a time in a Python loop) on the first ``--ref-pairs``
pairs, in interleaved slices (``--rounds`` rounds of the three), so that all three see the same
load; it prints each one's pairs/s and the ratios to the reference.

Each cell runs for about ``--seconds`` after a warm-up and reports work done per wall-clock
second. The ``busy`` column repeats everything while ``--busy`` ``python -c "while True:
pass"`` processes (default: one per usable CPU) keep the machine loaded (started before and
killed right after that column). The ``quiet`` column is only as quiet as the machine is: the
load average is printed before and after.

    python benchmarks/threads.py [--threads 1,2] [--pairs 4000] [--seconds 3] [--busy 1]

``--busy 1`` on a 2-core machine is the issue's case: one of the two cores busy. Run it without
``OMP_NUM_THREADS`` in the environment to see torch's own default in part 2.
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
from nerflocbench.threads import default_threads, kernel_threads, usable_cpus
from nerflocbench.training.config import PRESETS


def iou_workload(pairs: int, seed: int):
    from iou3d import overlapping_pairs    # this folder's IoU benchmark (on sys.path)
    a, b = (torch.from_numpy(np.asarray(x)) for x in overlapping_pairs(pairs, seed))

    def run(threads: int) -> float:
        iou_3d(a, b, threads=threads)
        return float(pairs)
    run.python_threads = True
    return run, "pairs/s", f"iou_3d(threads=N), {pairs} pairs"


def step_workload(tokens: int, batch: int, seed: int):
    m = PRESETS["default"].model
    torch.manual_seed(seed)
    net = torch.nn.Transformer(d_model=m["d_model"], nhead=m["num_heads"],
                               num_encoder_layers=m["enc_layers"],
                               num_decoder_layers=m["dec_layers"],
                               dim_feedforward=m["ff_dim"], dropout=0.0, batch_first=True)
    src = torch.randn(batch, tokens, m["d_model"])
    tgt = torch.randn(batch, m["num_queries"], m["d_model"])

    def run(threads: int) -> float:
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

    def run(threads: int) -> float:
        out = field.render_rays(origins, dirs)
        loss = torch.mean((out["color"] - colours) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return 1.0
    return run, "iterations/s", f"fit iteration, tiny ({p.batch_rays} rays, res {field.res})"


def rate(run, threads: int, seconds: float) -> float:
    """Work per wall-clock second of ``run`` with ``threads`` threads (torch's, or the Python
    threads the IoU takes as an argument)."""
    if not getattr(run, "python_threads", False):
        torch.set_num_threads(threads)
    run(threads)  # warm-up
    done, start = 0.0, time.perf_counter()
    while True:
        done += run(threads)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


def compare_to_reference(pairs: int, ref_pairs: int, seed: int, seconds: float, rounds: int,
                         torch_threads: int) -> dict:
    """Pairs per wall-clock second of the reference, the API call and the kernel as before
    issue 28, measured in ``rounds`` interleaved slices of ``seconds / 3`` each (so the three
    share the machine's load), and the largest difference of the API's IoUs from the
    reference's."""
    from iou3d import overlapping_pairs
    from nerflocbench.geometry import iou as iou_module

    a, b = overlapping_pairs(pairs, seed)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    torch.set_num_threads(torch_threads)            # as a user's script has it
    state = {"k": 0}

    def reference() -> int:
        k = state["k"] % ref_pairs
        iou_module.reference_iou_3d(a[k], b[k])
        state["k"] += 1
        return 1

    def api() -> int:
        iou_3d(ta, tb)
        return pairs

    def before() -> int:
        iou_module.iou_3d.__wrapped__(ta, tb, threads=1)   # torch's own threads, no policy
        return pairs

    runs = {"reference": reference, "api": api, "before": before}
    for fn in runs.values():
        fn()                                                      # warm-up
    done = {name: 0 for name in runs}
    spent = {name: 0.0 for name in runs}
    for _ in range(rounds):
        for name, fn in runs.items():
            start = time.perf_counter()
            while True:
                done[name] += fn()
                elapsed = time.perf_counter() - start
                if elapsed >= seconds / 3:
                    break
            spent[name] += elapsed
    ref = np.array([iou_module.reference_iou_3d(a[k], b[k]) for k in range(ref_pairs)])
    out = {name: done[name] / spent[name] for name in runs}
    out["max_err"] = float(np.abs(np.asarray(iou_3d(ta[:ref_pairs], tb[:ref_pairs])) -
                                  ref).max())
    out["torch_threads_after"] = torch.get_num_threads()
    return out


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
    parser.add_argument("--ref-pairs", type=int, default=400,
                        help="pairs the per-pair scipy reference cycles through (part 2)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="interleaved rounds of part 2 (each --seconds long)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    counts = [int(t) for t in args.threads.split(",")]
    if (not counts or min(counts) < 1 or args.pairs < 1 or args.seconds <= 0
            or not 0 < args.ref_pairs <= args.pairs or args.rounds < 1):
        parser.error("need thread counts >= 1, --pairs >= 1, --seconds > 0, "
                     "0 < --ref-pairs <= --pairs and --rounds >= 1")
    torch_default = torch.get_num_threads()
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
    versus: dict[str, dict] = {}
    for condition in ("quiet", "busy"):
        procs = busy.start(spinning) if condition == "busy" else []
        try:
            if procs:
                time.sleep(0.5)  # let them get going
            for w, (run, _, _) in enumerate(workloads):
                for n in counts:
                    results[w, n, condition] = rate(run, n, args.seconds)
            versus[condition] = compare_to_reference(args.pairs, args.ref_pairs, args.seed,
                                                     args.seconds, args.rounds, torch_default)
        finally:
            busy.stop(procs)
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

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

    print()
    print(f"exact IoU against the per-pair scipy reference, the same load (interleaved slices, "
          f"{args.rounds} x {args.seconds:g} s), {args.pairs} pairs, reference over the first "
          f"{args.ref_pairs}; torch's own default here: {torch_default} thread(s); "
          f"the policy's count for iou_3d: {kernel_threads()} Python thread(s)")
    head = (f"{'condition':<10} {'reference':>10} {'iou_3d (API)':>13} {'ratio':>8} "
            f"{'before #28':>11} {'ratio':>8} {'max |err|':>10}")
    print(head)
    print("-" * len(head))
    for condition in ("quiet", "busy"):
        v = versus[condition]
        print(f"{condition:<10} {fmt(v['reference']):>10} {fmt(v['api']):>13} "
              f"{v['api'] / v['reference']:>7.0f}x {fmt(v['before']):>11} "
              f"{v['before'] / v['reference']:>7.0f}x {v['max_err']:>10.1e}")
    print(f"  (pairs/s; busy = {spinning} spinning process(es); 'before #28' = the same kernel "
          f"on torch's {torch_default} OpenMP thread(s); load average {load:.2f} before the "
          f"run, {load_after:.2f} after)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
