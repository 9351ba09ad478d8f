"""Benchmark of the default NeRF fitter on synthetic Objectron-like clips.

Prints, per clip (90 frames, 360 x 480, from ``make_synthetic_clip``), the held-out PSNR of the
default preset at 30, 90 and 180 s of training (one run with a 180 s budget, evaluated on all
held-out frames at those times), the ``render_view`` time of one observation view (coarse and
fine, 240 x 180 x 64 samples each), and a vanilla NeRF (8 x 256 MLP, positional encoding,
coarse + fine) trained for ``--vanilla-seconds`` (default 600 s): its final PSNR and the time
our fitter needs to reach it.

Usage::

    python benchmarks/nerf_fit.py --clips 2 --threads 1 [--vanilla-seconds 600]

Timings depend on the machine and on its load: report the thread count and the load with them.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch


def time_to_reach(trace, target):
    """Seconds (linear interpolation in the trace [(s, it, psnr)]) to first reach ``target``."""
    prev = (0.0, 0, -np.inf)
    for s, _, p in trace:
        if p >= target:
            if not np.isfinite(prev[2]):
                return s
            frac = (target - prev[2]) / max(p - prev[2], 1e-9)
            return prev[0] + frac * (s - prev[0])
        prev = (s, 0, p)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=180.0, help="training seconds of ours")
    ap.add_argument("--vanilla-seconds", type=float, default=600.0)
    ap.add_argument("--vanilla-batch", type=int, default=256)
    ap.add_argument("--vanilla-clips", type=int, default=1,
                    help="run the vanilla NeRF on this many of the clips (it is slow)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--out", default=None, help="write a JSON summary here")
    args = ap.parse_args()

    from nerflocbench.io.synth import make_synthetic_clip
    from nerflocbench.nerf import fit_clip, near_far_for_view, render_view
    from nerflocbench.nerf.fit import scale_intrinsics
    from nerflocbench.nerf.vanilla import fit_vanilla

    torch.set_num_threads(args.threads)
    print(f"threads {args.threads}, cores {os.cpu_count()}, load average "
          f"{os.getloadavg()[0]:.1f} at start", flush=True)
    trace_times = [2, 5, 10, 15, 30, 45, 60, 90, 120, 150, 180]
    trace_times = [t for t in trace_times if t <= args.budget]
    rows = []
    for c in range(args.clips):
        seed = args.seed + c
        clip = make_synthetic_clip(seed, num_frames=args.frames)
        res = fit_clip(clip, "default", seed=0, threads=args.threads, time_budget=args.budget,
                       trace_times=trace_times, trace_stride=1, progress=False)
        tr = res.metrics["trace"]

        def at(sec):
            best = [p for s, _, p in tr if s <= sec + 1.0]
            return best[-1] if best else float("nan")

        row = {"clip": clip.clip_id, "psnr_30": at(30), "psnr_90": at(90),
               "psnr_180": at(180), "psnr_final": res.metrics["psnr_heldout"],
               "iterations": res.metrics["iterations"], "trace": tr,
               "load_avg": os.getloadavg()[0]}
        print(f"[{clip.clip_id}] ours: PSNR {row['psnr_30']:.2f} dB @30s, {row['psnr_90']:.2f} dB "
              f"@90s, {row['psnr_180']:.2f} dB @180s ({row['iterations']} iterations, "
              f"load {row['load_avg']:.1f})", flush=True)
        print(f"[{clip.clip_id}] trace (s, iteration, dB): {tr}", flush=True)

        # render_view: one observation view, coarse + fine, 240 x 180 x 64 samples each
        i = res.heldout_indices[1]
        k = scale_intrinsics(clip.intrinsics[i], 180 / clip.width, 240 / clip.height)
        near, far = near_far_for_view(res.bounds, clip.cam_to_world[i], k, 240, 180)
        t0 = time.perf_counter()
        tc = np.linspace(near, far, 64, endpoint=False)
        render_view(res.field, k, clip.cam_to_world[i], 240, 180, tc, far)
        tf = np.sort(np.random.default_rng(0).uniform(near, far, 64))
        render_view(res.field, k, clip.cam_to_world[i], 240, 180, tf, far, render_color=False)
        row["render_view_s"] = time.perf_counter() - t0
        print(f"[{clip.clip_id}] render_view coarse+fine (5.5 M points, one colour render): "
              f"{row['render_view_s']:.1f} s", flush=True)

        if args.vanilla_seconds > 0 and c < args.vanilla_clips:
            van = fit_vanilla(clip, duration=args.vanilla_seconds, threads=args.threads,
                              batch_rays=args.vanilla_batch, progress=False)
            row["vanilla_psnr"] = van["psnr_heldout"]
            row["vanilla_seconds"] = van["train_seconds"]
            row["vanilla_iterations"] = van["iterations"]
            reach = time_to_reach(tr, van["psnr_heldout"])
            row["ours_time_to_vanilla"] = reach
            ratio = (van["train_seconds"] / reach) if reach else float("nan")
            print(f"[{clip.clip_id}] vanilla NeRF: {van['psnr_heldout']:.2f} dB after "
                  f"{van['train_seconds']:.0f} s ({van['iterations']} iterations, "
                  f"{args.vanilla_batch} rays; PSNR on every 4th pixel row/column); ours reach it "
                  f"after {reach if reach is None else round(reach, 1)} s -> {ratio:.0f}x sooner",
                  flush=True)
        rows.append(row)

    print("\nsummary (mean over clips)")
    for key in ("psnr_30", "psnr_90", "psnr_180", "render_view_s", "vanilla_psnr",
                "ours_time_to_vanilla"):
        vals = [r[key] for r in rows if r.get(key) is not None]
        if vals:
            print(f"  {key:22s} {np.mean(vals):.2f}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
