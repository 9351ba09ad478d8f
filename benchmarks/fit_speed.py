"""Benchmark: the NeRF fit's exact speed-ups, the old path and the new side by side (CPU).

    python benchmarks/fit_speed.py [--points 150000] [--res 80] [--rounds 5] [--fits 2]
                                   [--busy 0]

Three parts, one thread:

- ``gather``: the grid field's trilinear gather of ``--points`` points on a ``--res``^3 grid of
  4 channels (what one iteration of a tiny-preset fit evaluates at its last grid size: about
  150k samples of 2048 rays), forward and backward: rows by advanced indexing and the gradient
  added one float channel at a time (the old path) against ``index_select`` and two channels
  at a time (:func:`nerflocbench.nerf.field.gather`);
- ``corners``: the 8 corners' weights as one broadcast product over (P, 2, 2, 2) (old) against
  products of whole columns (:func:`nerflocbench.nerf.field.trilinear_corners`);
- ``fit``: a whole tiny-preset fit of a synthetic demo clip (30 frames, 3 objects), each in a
  fresh process, with glibc's malloc defaults (``NERFLOCBENCH_MALLOC=system``, the old path)
  against the toolkit's (:mod:`nerflocbench.allocator`); ``--fits`` of each, alternating.

Each new path's numbers are checked equal to the old one's first, bit for bit (gathered
values and gradients, weights, and the fitted fields' sha256). The table gives the median
milliseconds (seconds for ``fit``) and old / new. ``--busy N`` keeps N
``python -c "while True: pass"`` processes running for the whole run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import torch

import busy
from nerflocbench.nerf.field import gather, trilinear_corners

FIT = r"""
import hashlib, json, sys, time
import torch
torch.set_num_threads(1)
from nerflocbench.io import read_clip
from nerflocbench.nerf.fit import fit_clip
clip = read_clip(sys.argv[1])
t0 = time.perf_counter()
r = fit_clip(clip, "tiny", seed=0, device="cpu", progress=False)
seconds = time.perf_counter() - t0
h = hashlib.sha256()
for k, v in sorted(r.field.state_dict().items()):
    h.update(k.encode()); h.update(v.detach().contiguous().numpy().tobytes())
print(json.dumps({"seconds": seconds, "sha256": h.hexdigest()}))
"""


def gather_old(grid, idx, w, upstream):
    rows = grid[idx]                                            # advanced indexing
    out = (rows * w.unsqueeze(-1)).sum(dim=1)
    c = grid.shape[1]
    grad = torch.zeros_like(grid)
    grad.index_add_(0, idx.reshape(-1), (w.unsqueeze(-1) * upstream.unsqueeze(1)).reshape(-1, c))
    return out, grad


def gather_new(grid, idx, w, upstream):
    g = grid.detach().requires_grad_(True)
    out = gather(g, idx, w)
    out.backward(upstream)
    return out.detach(), g.grad


def corners_old(g, res):
    g = g.clamp(0, res - 1 - 1e-4)
    i0 = g.floor()
    f = g - i0
    i0 = i0.long()
    base = (i0[:, 0] * res + i0[:, 1]) * res + i0[:, 2]
    offs = torch.tensor([(a * res + b) * res + c for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    fx, fy, fz = f[:, 0:1], f[:, 1:2], f[:, 2:3]
    wx, wy, wz = (torch.cat([1 - v, v], dim=1) for v in (fx, fy, fz))
    w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).reshape(-1, 8)
    return base[:, None] + offs, w


def timed(fn, n: int = 1) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1000.0


def fit_once(clip: str, system_malloc: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env.pop("NERFLOCBENCH_MALLOC", None)
    if system_malloc:
        env["NERFLOCBENCH_MALLOC"] = "system"
    env["OMP_NUM_THREADS"] = "1"
    out = subprocess.run([sys.executable, "-c", FIT, clip], env=env, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--res", type=int, default=80)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--fits", type=int, default=2, help="whole fits of each kind (0: none)")
    ap.add_argument("--busy", type=int, default=0, help="busy-loop processes during the run")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    with busy.running(args.busy):
        print(f"== NeRF fit speed-ups, old path / new path; one thread; busy processes: "
              f"{args.busy}; load average {os.getloadavg()[0]:.2f}")
        print(f"{'part':8s} {'old':>10s} {'new':>10s} {'old/new':>8s}")
        gen = torch.Generator().manual_seed(0)
        res = args.res
        pts = torch.rand(args.points, 3, generator=gen) * (res - 1)
        grid = torch.randn(res ** 3, 4, generator=gen)
        idx, w = trilinear_corners(pts, res)
        upstream = torch.randn(args.points, 4, generator=gen)

        rows = []
        a, b = gather_old(grid, idx, w, upstream), gather_new(grid, idx, w, upstream)
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
        t = {"old": [], "new": []}
        for _ in range(args.rounds):
            t["old"].append(timed(lambda: gather_old(grid, idx, w, upstream), 3))
            t["new"].append(timed(lambda: gather_new(grid, idx, w, upstream), 3))
        rows.append(("gather", t, "ms"))

        ia, wa = corners_old(pts, res)
        assert torch.equal(ia, idx) and torch.equal(wa, w)
        t = {"old": [], "new": []}
        for _ in range(args.rounds):
            t["old"].append(timed(lambda: corners_old(pts, res), 3))
            t["new"].append(timed(lambda: trilinear_corners(pts, res), 3))
        rows.append(("corners", t, "ms"))
        for part, t, unit in rows:
            o, n = statistics.median(t["old"]), statistics.median(t["new"])
            print(f"{part:8s} {o:8.2f}{unit} {n:8.2f}{unit} {o / n:8.2f}", flush=True)

        if args.fits:
            from nerflocbench.demo import DEMO_CATEGORIES
            from nerflocbench.io.synth import generate_clips
            with tempfile.TemporaryDirectory() as tmp:
                clip = str(generate_clips(tmp, num_clips=1, seed=0, num_frames=30, width=180,
                                          height=240, progress=False,
                                          category_pool=DEMO_CATEGORIES, num_objects=3)[0])
                t, hashes = {"old": [], "new": []}, set()
                for _ in range(args.fits):
                    for kind, system in (("old", True), ("new", False)):
                        r = fit_once(clip, system)
                        t[kind].append(r["seconds"])
                        hashes.add(r["sha256"])
                assert len(hashes) == 1, "the fits differ"
                o, n = statistics.median(t["old"]), statistics.median(t["new"])
                print(f"{'fit':8s} {o:9.2f}s {n:9.2f}s {o / n:8.2f}", flush=True)
        print("(every new path gave the old path's numbers bit for bit before it was timed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
