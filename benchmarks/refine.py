"""Benchmark of the test-time box refinement (``nerflocbench.evaluation.refine``).

For each synthetic clip (``make_synthetic_clip``; its NeRF fitted with ``fit_clip``), every
ground-truth box is perturbed ``--perturb`` times by a simulated detector (``--difficulty
easy``: centre 5-15 % of the size per axis, random sign; size x exp(+-5-15 %) per axis; yaw
+-5-10 degrees about world up; ``hard``: 10-25 %, x exp(+-10-30 % - 15 %), +-5-15 degrees,
like the tiny demo models' boxes), put in the camera frame of a random frame, and refined
against the fitted field. Printed per variant (``--variants``; ``profile`` is the default
refinement): mean IoU and the fractions with IoU >= 0.9 / 0.7, before and after; the
unperturbed ground truth refined ("gt kept": refinement must not destroy correct boxes);
seconds per box; over all clips, the mean IoU per class and the ranked mAP@0.5/0.7/0.9 of the
simulated detector's boxes before and after (``nerflocbench.evaluation.evaluate``, as
``score`` computes it). An analytic field (``BoxDensityField``: density 1e5 /m inside known
boxes on a floor slab) is measured the same way first, as the method's ceiling.

Usage::

    python benchmarks/refine.py --clips 8 --seed 3 --time-budget 90 --field-cache /tmp/fields
    python benchmarks/refine.py --clips 8 --seed 3 --time-budget 90 --field-cache /tmp/fields \
        --difficulty hard

``--field-cache`` keeps the fitted fields, so a second run (another difficulty or variant)
refits nothing. Timings depend on the machine and its load: report the thread count.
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


#: Simulated detectors: (centre offset range, fraction of the size per axis; log-size range;
#: yaw range, degrees). ``hard`` is like the tiny demo models' boxes (median IoU ~0.35,
#: too small more often than too large).
DIFFICULTY = {"easy": ((0.05, 0.15), (0.05, 0.15), (5, 10), 0.0),
              "hard": ((0.10, 0.25), (0.10, 0.30), (5, 15), -0.15)}


def perturb(corners_world: np.ndarray, rng: np.random.Generator, difficulty: str = "easy"
            ) -> np.ndarray:
    """A perturbed copy (8, 3) of a world box (8, 3) (see the module docstring)."""
    from nerflocbench.geometry import box_from_corners, corners_from_box
    (c0, c1), (s0, s1), (y0, y1), bias = DIFFICULTY[difficulty]
    rot, c, s = (x[0] for x in box_from_corners(corners_world[None]))
    sign = lambda: rng.choice([-1.0, 1.0], 3)  # noqa: E731
    c2 = c + rot @ (sign() * rng.uniform(c0, c1, 3) * s)
    s2 = s * np.exp(sign() * rng.uniform(s0, s1, 3) + bias)
    r2 = yaw_matrix(np.deg2rad(rng.choice([-1.0, 1.0]) * rng.uniform(y0, y1))) @ rot
    return np.asarray(corners_from_box(r2, c2, s2))[1:]


def measure(field, gt_world: np.ndarray, poses: np.ndarray, rng, n_perturb: int, opts: dict,
            views: dict | None = None, categories=None, difficulty: str = "easy"):
    """Refine perturbed and exact boxes; returns IoU arrays and seconds per box.

    With ``views`` (``{"before": [], "after": []}``), one scoring record per perturbation
    round is appended to each list: the clip's gt boxes with their perturbed (before) or
    refined (after) copies as a simulated detector's predictions, world frame, for
    :func:`nerflocbench.evaluation.evaluate`."""
    from nerflocbench.evaluation.refine import RefineConfig, refine_boxes
    from nerflocbench.geometry import iou_3d
    before, after, exact, seconds, count = [], [], [], 0.0, 0
    rounds = [[None] * len(gt_world) for _ in range(n_perturb)]   # (start, refined) per box
    for gi, g in enumerate(gt_world):
        starts = np.stack([perturb(g, rng, difficulty) for _ in range(n_perturb)] + [g])
        pose = poses[rng.integers(len(poses))]
        cam = (starts - pose[:3, 3]) @ pose[:3, :3]
        t0 = time.perf_counter()
        ref = refine_boxes(field, cam, pose, RefineConfig(**opts))
        seconds += time.perf_counter() - t0
        count += len(starts)
        ref_w = ref @ pose[:3, :3].T + pose[:3, 3]
        gts = np.repeat(g[None], len(starts), 0)
        iou_b = np.asarray(iou_3d(starts, gts))
        iou_a = np.asarray(iou_3d(ref_w, gts))
        before += list(iou_b[:-1])
        after += list(iou_a[:-1])
        exact.append(float(iou_a[-1]))
        for r in range(n_perturb):
            rounds[r][gi] = (starts[r], ref_w[r])
    if views is not None:
        for r in range(n_perturb):
            score = rng.uniform(0.5, 1.0, len(gt_world))
            for k, which in enumerate(("before", "after")):
                pred = np.stack([pair[k] for pair in rounds[r]])
                views[which].append({"gt_corners": gt_world, "gt_categories": list(categories),
                                     "pred_corners": pred, "pred_categories": list(categories),
                                     "pred_scores": score})
    return np.array(before), np.array(after), np.array(exact), seconds / max(1, count)


def print_map(name: str, views: dict) -> dict:
    """mAP (ranked protocol, as ``nerflocbench score``) of the simulated detector's boxes
    before and after refinement, at IoU 0.5 / 0.7 / 0.9, in percent."""
    from nerflocbench.evaluation import evaluate
    out = {}
    for which in ("before", "after"):
        res = evaluate(views[which], "ranked")
        out[which] = {k: 100 * res["mAP"][k] for k in ("0.5", "0.7", "0.9")}
        out[which]["per_class@0.9"] = {c: 100 * v["0.9"] for c, v in res["per_class"].items()}
    b, a = out["before"], out["after"]
    print(f"{name:34s} mAP@0.5 {b['0.5']:.1f} -> {a['0.5']:.1f}  mAP@0.7 {b['0.7']:.1f} -> "
          f"{a['0.7']:.1f}  mAP@0.9 {b['0.9']:.1f} -> {a['0.9']:.1f} (%; the paper's NeRF-Loc "
          f"mAP@0.9: 1.70)", flush=True)
    print("    AP@0.9 after, per class (%): " + ", ".join(
        f"{c} {v:.0f}" for c, v in sorted(a["per_class@0.9"].items())), flush=True)
    return out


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


VARIANTS = {
    # the default: density search, then faces and floor on their density profiles
    "profile": {},
    # the defaults before cf1a317 (no keep_inside, a 15-degree coarse yaw search); unseen_min
    # and unseen_score act only with cameras, and this benchmark passes none
    "before": {"yaw_range": (15.0, 2.0), "keep_inside": None},
    # the default without regrowing the coarse search, and with the earlier IoU safeguard
    "nogrow": {"grow": 0, "min_iou": 0.3},
    # faces bisected on "some point of the face is above the threshold" (the old default)
    "occupied": {"faces": "occupied"},
    "transmittance": {"criterion": "transmittance", "faces": "occupied"},
}


def fitted_field(clip, args):
    """The clip's fitted field, from ``--field-cache`` when there (same preset and budget)."""
    from nerflocbench.nerf import fit_clip, load_field, save_field
    from pathlib import Path
    tag = f"{clip.clip_id}_{args.frames}f_{args.size}_{args.preset}_{args.time_budget}"
    cached = Path(args.field_cache) / tag if args.field_cache else None
    if cached is not None and (cached / "field.pt").is_file():
        meta = json.loads((cached / "fit.json").read_text())
        return load_field(cached), meta
    t0 = time.perf_counter()
    fit = fit_clip(clip, args.preset, seed=0, device="cpu", threads=args.threads,
                   progress=False, time_budget=args.time_budget)
    meta = {"seconds": time.perf_counter() - t0, "psnr_heldout": fit.metrics["psnr_heldout"]}
    if cached is not None:
        save_field(fit.field, cached)
        (cached / "fit.json").write_text(json.dumps(meta))
    return fit.field, meta


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="default", help="NeRF fit preset (tiny, default)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="180x240", help="synthetic frame WIDTHxHEIGHT")
    ap.add_argument("--perturb", type=int, default=8, help="perturbed copies per gt box")
    ap.add_argument("--difficulty", choices=sorted(DIFFICULTY), default="easy",
                    help="simulated detector: easy (IoU ~0.56) or hard (~0.35)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--time-budget", type=float, default=None, help="NeRF fit seconds")
    ap.add_argument("--variants", default="profile,occupied",
                    help=f"refinement variants, of {', '.join(VARIANTS)}")
    ap.add_argument("--field-cache", default=None,
                    help="keep fitted fields here and reuse them on the next run")
    ap.add_argument("--out", default=None, help="write a JSON summary here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from nerflocbench.geometry import corners_from_box
    from nerflocbench.io.synth import make_synthetic_clip
    from nerflocbench.nerf import BoxDensityField

    rows = []
    variants = [c.strip() for c in args.variants.split(",") if c.strip()]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r}; choose from {', '.join(VARIANTS)}")
    # ---- analytic ceiling: boxes on a floor, one floating
    boxes = [(yaw_matrix(0.4), np.array([0.0, 0.15, 0.0]), np.array([0.3, 0.3, 0.2])),
             (yaw_matrix(-1.0), np.array([0.6, 0.25, 0.1]), np.array([0.2, 0.5, 0.4])),
             (yaw_matrix(2.0), np.array([-0.5, 0.3, 0.3]), np.array([0.12, 0.1, 0.25]))]
    gt = np.stack([np.asarray(corners_from_box(*b))[1:] for b in boxes])
    pose = np.eye(4)
    pose[:3, 3] = [0.2, 0.8, 1.6]
    for v in variants:
        rows.append(summary(f"analytic  [{v}]", *measure(
            BoxDensityField(boxes, floor=0.0), gt, pose[None], np.random.default_rng(args.seed),
            args.perturb, VARIANTS[v], difficulty=args.difficulty)))
    # ---- synthetic clips with fitted NeRFs
    w, h = (int(x) for x in args.size.lower().split("x"))
    all_rows = {v: [] for v in variants}
    all_views = {v: {"before": [], "after": []} for v in variants}
    all_cats: list[str] = []
    for i in range(args.clips):
        clip = make_synthetic_clip(args.seed + i, num_frames=args.frames, width=w, height=h)
        field, meta = fitted_field(clip, args)
        cats = [o.category for o in clip.objects]
        all_cats += cats
        print(f"clip {clip.clip_id}: {cats}, fit {args.preset} {meta['seconds']:.0f} s, "
              f"held-out PSNR {meta['psnr_heldout']:.2f} dB", flush=True)
        gtw = np.stack([o.keypoints_world()[1:] for o in clip.objects])
        for v in variants:
            res = measure(field, gtw, clip.cam_to_world, np.random.default_rng(args.seed + i),
                          args.perturb, VARIANTS[v], views=all_views[v], categories=cats,
                          difficulty=args.difficulty)
            all_rows[v].append(res)
            rows.append(summary(f"{clip.clip_id} [{v}]", *res))
    for v in variants:
        if all_rows[v]:
            b = np.concatenate([r[0] for r in all_rows[v]])
            a = np.concatenate([r[1] for r in all_rows[v]])
            e = np.concatenate([r[2] for r in all_rows[v]])
            sec = float(np.mean([r[3] for r in all_rows[v]]))
            row = summary(f"ALL fitted clips [{v}]", b, a, e, sec)
            cats = np.concatenate([np.repeat(c, args.perturb) for c in all_cats])
            row["per_class_iou"] = {}
            for c in sorted(set(cats)):
                m = cats == c
                row["per_class_iou"][c] = [float(b[m].mean()), float(a[m].mean())]
            print("    mean IoU per class: " + ", ".join(
                f"{c} {x:.2f}->{y:.2f}" for c, (x, y) in row["per_class_iou"].items()))
            row["mAP"] = print_map(f"ALL fitted clips [{v}]", all_views[v])
            rows.append(row)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
