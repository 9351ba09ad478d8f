"""Where methods' boxes go wrong: per class, the best box of each object, measured.

For every counted ground-truth box of a split (not ignored, ``gt_visibility > 0``), the
prediction of its own class in its own view with the highest IoU is its *best box* (the box a
perfect ranking would keep). Printed per method and class, over the objects:

- ``found@0.1`` / ``found@0.5``: the share of objects whose best box reaches IoU 0.1 / 0.5
  (a ceiling of the recall at that threshold, whatever the scores);
- ``IoU``: the median IoU of the best boxes (0 for an object with no box of its class);
- ``centre``: the median distance (cm) between the best box's centre and the object's;
- ``volume``: the median ratio of the best box's volume to the object's;
- ``boxes``: predictions of the class per view (mean).

It explains a gap between two rows with numbers: a row whose boxes are found (found@0.1 high)
but whose sizes collapse to a mean (volume far from 1 on small or large classes) or whose
centres are off by more than an object's half size loses its mAP@0.5 for those reasons.

Usage::

    python benchmarks/box_errors.py --bench demo_out/bench --runs demo_out/runs \\
        --methods nerfloc,nerfloc-paper [--split test-scenes]

Each ``RUNS/<method>/predictions.json`` (written by ``score``) is read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def best_box_table(bench: str, split: str, predictions: Path) -> dict:
    """``{class: {"found@0.1", "found@0.5", "IoU", "centre", "volume", "boxes", "objects"}}``
    of one predictions file (see the module docstring)."""
    from nerflocbench.evaluation.ground_truth import load_ground_truth
    from nerflocbench.evaluation.predictions import read_predictions
    from nerflocbench.geometry.boxes import box_volume, fit_box_corners
    from nerflocbench.geometry.iou import iou_3d

    gt, _ = load_ground_truth(bench, split)
    views = {(v["shard"], int(v["view"])): v["boxes"] for v in read_predictions(predictions)}
    per: dict[str, dict[str, list]] = {}
    for g in gt:
        boxes = views.get((g.shard, g.view), [])
        vis = g.gt_visibility if g.gt_visibility is not None else np.ones(len(g.gt_categories))
        for kp, cat, ign, v in zip(g.gt_corners, g.gt_categories, g.gt_ignore, vis):
            if ign or v <= 0:
                continue
            rec = per.setdefault(cat, {k: [] for k in ("iou", "centre", "volume", "boxes")})
            mine = [np.asarray(fit_box_corners(np.asarray(b["corners"], np.float64)))[1:]
                    for b in boxes if b["category"] == cat]
            rec["boxes"].append(len(mine))
            truth = np.asarray(kp[1:], np.float64)
            if not mine:
                rec["iou"].append(0.0)
                continue
            ious = [float(iou_3d(m, truth)) for m in mine]
            best = mine[int(np.argmax(ious))]
            rec["iou"].append(max(ious))
            rec["centre"].append(100 * float(np.linalg.norm(best.mean(0) - truth.mean(0))))
            rec["volume"].append(float(box_volume(best)) / float(box_volume(truth)))
    out = {}
    for cat, rec in sorted(per.items()):
        iou = np.asarray(rec["iou"])
        med = (lambda xs: float(np.median(xs)) if len(xs) else float("nan"))
        out[cat] = {"objects": int(iou.size), "found@0.1": float((iou >= 0.1).mean()),
                    "found@0.5": float((iou >= 0.5).mean()), "IoU": med(iou),
                    "centre": med(rec["centre"]), "volume": med(rec["volume"]),
                    "boxes": float(np.mean(rec["boxes"]))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", required=True)
    ap.add_argument("--runs", required=True, help="folder of RUNS/<method>/predictions.json")
    ap.add_argument("--methods", default="nerfloc,nerfloc-paper")
    ap.add_argument("--split", default="test-scenes")
    args = ap.parse_args(argv)
    print(f"best box of each counted object, split {args.split} (medians over the objects)\n")
    print("| method | class | objects | found@0.1 | found@0.5 | IoU | centre (cm) | volume ratio "
          "| boxes a view |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for method in [m for m in args.methods.split(",") if m]:
        path = Path(args.runs) / method / "predictions.json"
        if not path.is_file():
            print(f"| {method} | (no {path}) | | | | | | | |")
            continue
        for cat, r in best_box_table(args.bench, args.split, path).items():
            print(f"| {method} | {cat} | {r['objects']} | {100 * r['found@0.1']:.0f} % | "
                  f"{100 * r['found@0.5']:.0f} % | {r['IoU']:.2f} | {r['centre']:.1f} | "
                  f"{r['volume']:.2f} | {r['boxes']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
