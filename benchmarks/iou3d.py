"""Benchmark: vectorised exact 3D IoU against a plain per-pair scipy reference.

Generates random overlapping pairs of oriented boxes (seeded), times
``nerflocbench.geometry.iou_3d`` on all of them (float64, CPU, best of ``--repeats``) with each
count of ``--threads`` as its ``threads=`` argument (its chunks on that many Python threads,
one torch thread each: the thread policy of issue 28) and, with ``--before``, the same kernel
as it ran before that issue (``iou_3d.__wrapped__``: on torch's own OpenMP threads, that count
set with ``torch.set_num_threads``), and ``reference_iou_3d`` (scipy half-space intersection +
convex hull, one pair at a time in a Python loop) on the first ``--ref-pairs``, checks that
they agree to ``--atol`` and prints pairs/s for both and the ratio. Exit status 1 if they
disagree. ``benchmarks/threads.py`` prints the same ratio quiet and busy in one run.

    python benchmarks/iou3d.py --pairs 100000 --ref-pairs 2000
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import torch

from nerflocbench.geometry import corners_from_box, iou_3d, reference_iou_3d
from nerflocbench.geometry.iou import CHUNK_PAIRS


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) uniformly random rotations (normalised Gaussian quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def overlapping_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two (n, 9, 3) keypoint arrays: box sizes 0.2-1.0 m, B's centre within ~0.15 m of A's,
    independent random orientations (nearly all pairs overlap)."""
    rng = np.random.default_rng(seed)
    ta = rng.uniform(-2.0, 2.0, size=(n, 3))
    tb = ta + rng.normal(scale=0.15, size=(n, 3))
    a = corners_from_box(random_rotations(rng, n), ta, rng.uniform(0.2, 1.0, size=(n, 3)))
    b = corners_from_box(random_rotations(rng, n), tb, rng.uniform(0.2, 1.0, size=(n, 3)))
    return a, b


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=100000, help="pairs for iou_3d")
    parser.add_argument("--ref-pairs", type=int, default=2000, help="pairs for the reference")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", default="1,2",
                        help="comma-separated thread counts to time (best is used)")
    parser.add_argument("--before", action="store_true",
                        help="also time the kernel on torch's own OpenMP threads (as before "
                             "issue 28)")
    parser.add_argument("--chunk", type=int, default=CHUNK_PAIRS, help="pairs per chunk")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of iou_3d (best)")
    parser.add_argument("--atol", type=float, default=1e-6, help="agreement tolerance")
    parser.add_argument("--busy", type=int, default=0,
                        help="busy-looping processes kept running through the whole run (the "
                             "reference and iou_3d under the same load; 1 on 2 cores: one core "
                             "busy)")
    args = parser.parse_args(argv)
    import busy
    with busy.running(args.busy):
        return _run(args, parser)


def _run(args, parser) -> int:
    if args.pairs < 1 or not 0 < args.ref_pairs <= args.pairs:
        parser.error("need --pairs >= 1 and 0 < --ref-pairs <= --pairs")

    a, b = overlapping_pairs(args.pairs, args.seed)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {load:.2f}, torch {torch.__version__}, float64, chunk {args.chunk}, "
          f"{args.busy} busy process(es)")

    # The reference first, so that no torch worker threads are still spinning beside it.
    reference_iou_3d(a[0], b[0])                                         # warm-up (imports)
    start, start_cpu = time.perf_counter(), time.process_time()
    ref = np.array([reference_iou_3d(a[i], b[i]) for i in range(args.ref_pairs)])
    ref_time, ref_cpu = time.perf_counter() - start, time.process_time() - start_cpu
    ref_rate, ref_cpu_rate = args.ref_pairs / ref_time, args.ref_pairs / ref_cpu
    print(f"reference  scipy HalfspaceIntersection + ConvexHull, one pair at a time: "
          f"{ref_rate:12,.0f} pairs/s wall, {ref_cpu_rate:12,.0f} pairs per CPU-second "
          f"({ref_time:.3f} s wall, {ref_cpu:.3f} s CPU for {args.ref_pairs} pairs)")

    best = None
    ious = None
    variants = [(t, False) for t in (int(x) for x in args.threads.split(","))]
    if args.before:
        variants += [(t, True) for t, _ in variants]
    for threads, before in variants:
        if before:
            torch.set_num_threads(threads)
            run = lambda x, y: iou_3d.__wrapped__(x, y, chunk=args.chunk, threads=1)  # noqa: E731
            label = f"before #28, torch's {threads} OpenMP thread(s)"
        else:
            run = lambda x, y: iou_3d(x, y, chunk=args.chunk, threads=threads)  # noqa: E731
            label = f"threads={threads}"
        run(ta[:1000], tb[:1000])                                       # warm-up
        times, cpu = [], []
        for _ in range(args.repeats):
            start, start_cpu = time.perf_counter(), time.process_time()
            ious = run(ta, tb)
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        rate = args.pairs / min(times)
        print(f"iou_3d     {label}: {rate:12,.0f} pairs/s wall, "
              f"{args.pairs / min(cpu):12,.0f} pairs per CPU-second "
              f"(best of {args.repeats}: {min(times):.3f} s wall, {min(cpu):.3f} s CPU); "
              f"ratio to the reference {rate / ref_rate:,.0f}x wall clock, "
              f"{args.pairs / min(cpu) / ref_cpu_rate:,.0f}x CPU time")
        if not before and (best is None or rate > best[1]):
            best = (threads, rate)
    ious = ious.numpy()
    err = np.abs(ious[:args.ref_pairs] - ref)
    print(f"overlapping pairs: {np.mean(ious > 0):.1%}; mean IoU {ious.mean():.4f}; "
          f"max |iou_3d - reference| over {args.ref_pairs} pairs: {err.max():.2e}")
    print(f"ratio (iou_3d at its fastest, threads={best[0]}, / reference): "
          f"{best[1] / ref_rate:,.0f}x wall clock (on a shared machine the CPU-time ratios "
          f"above are the steadier figures)")
    if not err.max() <= args.atol:
        print(f"DISAGREEMENT above {args.atol}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
