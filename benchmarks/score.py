"""Seconds to score a split: 10k predictions over 1k views, IoU computation included.

    python benchmarks/score.py [--views 1000] [--preds 10000] [--protocol ranked] [--seed 0]
                               [--repeat 2] [--threads 0] [--harness]

Random, seeded scene: each view holds 1 to 5 ground-truth boxes (9 keypoints, camera frame,
metres, 2 to 6 m in front of the camera) of 6 classes, about 1 in 10 of them ignored; the
predictions are noisy copies of ground-truth boxes (about 60%: centre moved by 8% of the
size per axis, sizes by up to 20%, yaw by about 6 degrees; 1 in 10 with a random class)
and random boxes anywhere in the view (the rest), with random scores. Predictions are already
true boxes (fitting is the caller's and is not timed). Prints the wall time of
:func:`nerflocbench.evaluation.evaluate` (goal: <= 5 s on 2 cores) for the first (cold: torch
warms up) and the best later call, and the headline numbers.

``--harness`` also times the scoring harness of ``nerflocbench score`` from a predictions list
(the ``views`` of a ``predictions.json``, raw corners only, so the box fitting is included):
schema validation, checks against the benchmark index, fitting, the harness's own batched IoU
and :func:`evaluate` (:mod:`nerflocbench.evaluation.scoring`; ground-truth loading from the
shards is not part of it).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

CLASSES = ["bike", "book", "bottle", "chair", "cup", "shoe"]
# unit-cube corner signs in Objectron order: index-1 is a 3-bit number, x high, z low
_SIGNS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1


def _rotations(rng, n):
    """(n, 3, 3) rotations: a yaw about the camera's y axis and a small random tilt."""
    ry = _yaw(rng.uniform(-np.pi, np.pi, n))
    tilt = rng.normal(0, 0.15, n)
    ct, st = np.cos(tilt), np.sin(tilt)
    rx = np.zeros((n, 3, 3))
    rx[:, 0, 0], rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = 1, ct, -st, st, ct
    return rx @ ry


def _yaw(angle):
    """(n, 3, 3) rotations about the y axis by ``angle`` (n,) radians."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((angle.size, 3, 3))
    r[:, 0, 0], r[:, 0, 2], r[:, 1, 1], r[:, 2, 0], r[:, 2, 2] = c, s, 1, -s, c
    return r


def keypoints(rotation, centre, size):
    """(n, 9, 3) keypoints (centre then 8 corners, Objectron order) of boxes with rotation
    (n, 3, 3), centre (n, 3) and full edge lengths size (n, 3), metres."""
    local = 0.5 * _SIGNS[None] * size[:, None, :]  # (n, 8, 3)
    corners = local @ rotation.transpose(0, 2, 1) + centre[:, None, :]
    return np.concatenate([centre[:, None, :], corners], axis=1)


def make_views(n_views: int, n_preds: int, seed: int) -> list[dict]:
    """Per-view records in the form :func:`nerflocbench.evaluation.evaluate` takes."""
    rng = np.random.default_rng(seed)
    per_view = np.full(n_views, n_preds // n_views)
    per_view[: n_preds % n_views] += 1
    views = []
    for v in range(n_views):
        g = int(rng.integers(1, 6))
        rot = _rotations(rng, g)
        centre = np.stack([rng.uniform(-1, 1, g), rng.uniform(-0.8, 0.8, g),
                           rng.uniform(2, 6, g)], axis=1)
        size = rng.uniform(0.1, 0.6, (g, 3))
        gt = keypoints(rot, centre, size)
        gt_cat = rng.choice(CLASSES, g)
        p = int(per_view[v])
        copy = rng.uniform(size=p) < 0.6
        src = rng.integers(0, g, p)
        p_rot = np.where(copy[:, None, None], _yaw(rng.normal(0, 0.1, p)) @ rot[src],
                         _rotations(rng, p))
        p_centre = np.where(copy[:, None], centre[src] + rng.normal(0, 0.08, (p, 3)) * size[src],
                            np.stack([rng.uniform(-1, 1, p), rng.uniform(-0.8, 0.8, p),
                                      rng.uniform(2, 6, p)], axis=1))
        p_size = np.where(copy[:, None], size[src] * rng.uniform(0.8, 1.2, (p, 3)),
                          rng.uniform(0.1, 0.6, (p, 3)))
        pred = keypoints(p_rot, p_centre, p_size)
        p_cat = np.where(copy & (rng.uniform(size=p) < 0.9), gt_cat[src], rng.choice(CLASSES, p))
        views.append({
            "gt_corners": gt, "gt_categories": gt_cat, "gt_ignore": rng.uniform(size=g) < 0.1,
            "pred_corners": pred, "pred_categories": p_cat,
            "pred_scores": np.where(copy, rng.uniform(0.3, 1.0, p), rng.uniform(0.0, 0.7, p)),
            "K": np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        })
    return views


def harness_inputs(views: list[dict]):
    """(ground truth, bench index, predictions document) of ``make_views`` records, as the
    harness of :mod:`nerflocbench.evaluation.scoring` takes them (shard ``bench/<v>``)."""
    from nerflocbench.evaluation.ground_truth import BenchIndex, GroundTruthView

    gt, doc = [], []
    for i, v in enumerate(views):
        gt.append(GroundTruthView(f"bench/{i}", 0, "", v["gt_corners"], list(v["gt_categories"]),
                                  np.asarray(v["gt_ignore"]), v["K"], 480, 640))
        doc.append({"shard": f"bench/{i}", "view": 0,
                    "boxes": [{"corners": c[1:].tolist(), "category": str(cat), "score": float(s)}
                              for c, cat, s in zip(v["pred_corners"], v["pred_categories"],
                                                   v["pred_scores"])]})
    index = BenchIndex({g.shard: 1 for g in gt}, {(g.shard, 0) for g in gt},
                       set(CLASSES))
    return gt, index, {"views": doc}


def time_harness(views: list[dict], protocol: str, repeat: int) -> None:
    from nerflocbench.evaluation.predictions import check_predictions
    from nerflocbench.evaluation.scoring import build_records, score_records

    gt, index, doc = harness_inputs(views)
    times, out = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        preds, _ = check_predictions(doc, index)
        t1 = time.perf_counter()
        out = score_records(build_records(gt, preds), protocol)
        times.append((t1 - t0, time.perf_counter() - t0))
    best = min(times, key=lambda t: t[1])
    print(f"harness from a predictions list (validate + fit + IoU + evaluate): "
          f"{times[0][1]:.2f} s first call, {best[1]:.2f} s best "
          f"(of which validation + fitting {best[0]:.2f} s) (goal <= 5 s on 2 cores)")
    print("harness mAP " + "  ".join(f"@{k} {100 * out['mAP'][k]:.2f}"
                                     for k in ("0.1", "0.5", "0.9") if k in out["mAP"])
          + f"  Average {100 * out['average']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=1000)
    ap.add_argument("--preds", type=int, default=10000)
    ap.add_argument("--protocol", default="ranked")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2, help="calls to time (the first is cold)")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch intra-op threads for the exact IoU (0: torch's default)")
    ap.add_argument("--harness", action="store_true",
                    help="also time the `nerflocbench score` harness from a predictions list")
    args = ap.parse_args()

    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    from nerflocbench.evaluation import evaluate

    views = make_views(args.views, args.preds, args.seed)
    n_gt = sum(len(v["gt_categories"]) for v in views)
    times, cpu = [], []
    for _ in range(max(1, args.repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        out = evaluate(views, protocol=args.protocol)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    keys = list(out["mAP"])
    print(f"protocol {out['protocol']}: {args.preds} predictions, {n_gt} gt boxes, "
          f"{args.views} views, torch threads {torch.get_num_threads()}")
    print(f"scoring time (IoU included): {times[0]:.2f} s first call"
          + (f", {min(times[1:]):.2f} s best of {len(times) - 1} more" if len(times) > 1 else "")
          + " (goal <= 5 s on 2 cores)")
    print(f"process CPU time (all threads): {cpu[0]:.2f} s first call"
          + (f", {min(cpu[1:]):.2f} s best later" if len(cpu) > 1 else "")
          + " (wall exceeds CPU / threads when the machine is shared)")
    head = [k for k in ("0.1", "0.5", "0.9") if k in out["mAP"]] or keys[:3]
    print("mAP " + "  ".join(f"@{k} {100 * out['mAP'][k]:.2f}" for k in head)
          + f"  Average {100 * out['average']:.2f}")
    if args.harness:
        time_harness(views, args.protocol, args.repeat)


if __name__ == "__main__":
    main()
