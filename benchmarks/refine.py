"""Benchmark of the test-time box refinement (``nerflocbench.evaluation.refine``).

For each synthetic clip (``make_synthetic_clip``; its NeRF fitted with ``fit_clip``), every
ground-truth box is perturbed ``--perturb`` times (centre: 5-15 % of the size per axis, random
sign; size: x exp(+-5-15 %) per axis; yaw: +-5-10 degrees about world up), put in the camera
frame of a random frame, and refined against the fitted field. Printed: mean IoU and the
fractions with IoU >= 0.9 / 0.7, before and after, per criterion; the same for the unperturbed
ground truth (refinement must not destroy correct boxes); seconds per box. An analytic field
(density 1e5 /m inside known boxes on a floor slab) is measured the same way first, as the
method's ceiling.

Usage::

    python benchmarks/refine.py --clips 2 --preset default --threads 1

Timings depend on the machine and its load: report the thread count with them.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def yaw_matrix(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def perturb(corners_world: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A perturbed copy (8, 3) of a world box (8, 3) (see the module docstring)."""
    from nerflocbench.geometry import box_from_corners, corners_from_box
    rot, c, s = (x[0] for x in box_from_corners(corners_world[None]))
    sign = lambda: rng.choice([-1.0, 1.0], 3)  # noqa: E731
    c2 = c + rot @ (sign() * rng.uniform(0.05, 0.15, 3) * s)
    s2 = s * np.exp(sign() * rng.uniform(0.05, 0.15, 3))
    r2 = yaw_matrix(np.deg2rad(rng.choice([-1.0, 1.0]) * rng.uniform(5, 10))) @ rot
    return np.asarray(corners_from_box(r2, c2, s2))[1:]


def measure(field, gt_world: np.ndarray, poses: np.ndarray, rng, n_perturb: int, opts: dict):
    """Refine perturbed and exact boxes; returns IoU arrays and seconds per box."""
    from nerflocbench.evaluation.refine import refine_boxes
    from nerflocbench.geometry import iou_3d
    before, after, exact, seconds, count = [], [], [], 0.0, 0
    for g in gt_world:
        starts = np.stack([perturb(g, rng) for _ in range(n_perturb)] + [g])
        pose = poses[rng.integers(len(poses))]
        cam = (starts - pose[:3, 3]) @ pose[:3, :3]
        t0 = time.perf_counter()
        ref = refine_boxes(field, cam, pose, **opts)
        seconds += time.perf_counter() - t0
        count += len(starts)
        ref_w = ref @ pose[:3, :3].T + pose[:3, 3]
        gts = np.repeat(g[None], len(starts), 0)
        iou_b = np.asarray(iou_3d(starts, gts))
        iou_a = np.asarray(iou_3d(ref_w, gts))
        before += list(iou_b[:-1])
        after += list(iou_a[:-1])
        exact.append(float(iou_a[-1]))
    return np.array(before), np.array(after), np.array(exact), seconds / max(1, count)


def summary(name: str, before, after, exact, sec) -> dict:
    row = {"name": name, "boxes": int(len(before)),
           "iou_before": float(before.mean()), "iou_after": float(after.mean()),
           "ge0.9_before": float((before >= 0.9).mean()), "ge0.9_after": float((after >= 0.9).mean()),
           "ge0.7_before": float((before >= 0.7).mean()), "ge0.7_after": float((after >= 0.7).mean()),
           "exact_gt_iou_after": float(exact.mean()), "seconds_per_box": sec}
    print(f"{name:34s} n={row['boxes']:3d}  IoU {row['iou_before']:.3f} -> {row['iou_after']:.3f}"
          f"  >=0.9 {row['ge0.9_before']:.2f} -> {row['ge0.9_after']:.2f}"
          f"  >=0.7 {row['ge0.7_before']:.2f} -> {row['ge0.7_after']:.2f}"
          f"  gt kept {row['exact_gt_iou_after']:.3f}  {sec:.3f} s/box", flush=True)
    return row


class _AnalyticField(torch.nn.Module):
    """Density 1e5 /m inside known boxes and in a 5 cm floor slab below y = 0."""

    def __init__(self, boxes, floor=0.0, density=1e5):
        super().__init__()
        self.boxes, self.floor, self.d = boxes, floor, density

    def density(self, xyz):
        sig = torch.zeros(xyz.shape[:-1], dtype=xyz.dtype)
        for rot, c, size in self.boxes:
            q = (xyz - torch.as_tensor(c, dtype=xyz.dtype)) @ torch.as_tensor(rot, dtype=xyz.dtype)
            inside = (q.abs() <= torch.as_tensor(size / 2, dtype=xyz.dtype)).all(-1)
            sig = torch.where(inside, torch.full_like(sig, self.d), sig)
        slab = (xyz[..., 1] <= self.floor) & (xyz[..., 1] > self.floor - 0.05)
        return torch.where(slab, torch.full_like(sig, self.d), sig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="default", help="NeRF fit preset (tiny, default)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="180x240", help="synthetic frame WIDTHxHEIGHT")
    ap.add_argument("--perturb", type=int, default=8, help="perturbed copies per gt box")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--time-budget", type=float, default=None, help="NeRF fit seconds")
    ap.add_argument("--criteria", default="transmittance,density")
    ap.add_argument("--out", default=None, help="write a JSON summary here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from nerflocbench.geometry import corners_from_box
    from nerflocbench.io.synth import make_synthetic_clip
    from nerflocbench.nerf import fit_clip

    rng = np.random.default_rng(args.seed)
    rows = []
    crits = [c.strip() for c in args.criteria.split(",") if c.strip()]
    # ---- analytic ceiling: boxes on a floor, one floating
    boxes = [(yaw_matrix(0.4), np.array([0.0, 0.15, 0.0]), np.array([0.3, 0.3, 0.2])),
             (yaw_matrix(-1.0), np.array([0.6, 0.25, 0.1]), np.array([0.2, 0.5, 0.4])),
             (yaw_matrix(2.0), np.array([-0.5, 0.3, 0.3]), np.array([0.12, 0.1, 0.25]))]
    gt = np.stack([np.asarray(corners_from_box(*b))[1:] for b in boxes])
    pose = np.eye(4)
    pose[:3, 3] = [0.2, 0.8, 1.6]
    for crit in crits:
        rows.append(summary(f"analytic  [{crit}]", *measure(
            _AnalyticField(boxes), gt, pose[None], np.random.default_rng(args.seed),
            args.perturb, {"criterion": crit})))
    # ---- synthetic clips with fitted NeRFs
    w, h = (int(x) for x in args.size.lower().split("x"))
    all_rows = {c: [] for c in crits}
    for i in range(args.clips):
        clip = make_synthetic_clip(args.seed + i, num_frames=args.frames, width=w, height=h)
        t0 = time.perf_counter()
        fit = fit_clip(clip, args.preset, seed=0, device="cpu", threads=args.threads,
                       progress=False, time_budget=args.time_budget)
        print(f"clip {clip.clip_id}: {[o.category for o in clip.objects]}, fit {args.preset} "
              f"{time.perf_counter() - t0:.0f} s, held-out PSNR "
              f"{fit.metrics['psnr_heldout']:.2f} dB", flush=True)
        gtw = np.stack([o.keypoints_world()[1:] for o in clip.objects])
        for crit in crits:
            res = measure(fit.field, gtw, clip.cam_to_world, np.random.default_rng(args.seed + i),
                          args.perturb, {"criterion": crit})
            all_rows[crit].append(res)
            rows.append(summary(f"{clip.clip_id} [{crit}]", *res))
    for crit in crits:
        if all_rows[crit]:
            b = np.concatenate([r[0] for r in all_rows[crit]])
            a = np.concatenate([r[1] for r in all_rows[crit]])
            e = np.concatenate([r[2] for r in all_rows[crit]])
            s = float(np.mean([r[3] for r in all_rows[crit]]))
            rows.append(summary(f"ALL fitted clips [{crit}]", b, a, e, s))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
