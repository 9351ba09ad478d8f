"""Which scene kinds fail: per method, objects by pose and support, and hits on distractors.

For a demo built from synthetic clips (``nerflocbench demo --suite hard``), every object's
kind comes from its clip's ``synth_info.json`` (:func:`nerflocbench.io.synth.info.
read_synth_info`): ``upright`` or ``lying``, and its support (``floor``, ``table``, ``box``,
...). For every counted ground-truth box of the split (not ignored, visibility > 0) the best
box of its class in its view is found as in ``benchmarks/box_errors.py``; printed per method
and kind: the objects, the share whose best box reaches IoU 0.1 / 0.5, and the median IoU.

Distractors (objects of classes that are not annotated, recorded with their world box): a
prediction whose box overlaps a distractor's box in its view (IoU >= 0.1, after the clip's
world frame is checked against the shards': every annotated object's centre must agree
within 1 cm) is a *distractor hit*: printed per method as the share of predictions (score >=
``--min-score``) that land on a distractor. Objects behind the camera are left out.

Usage::

    python benchmarks/scene_kinds.py --demo demo_out [--split test-scenes] \\
        [--methods nerfloc,nerfloc-paper,cdpn,3detr,detr3d,geometric]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _kinds(clips_dir: Path) -> dict[str, dict]:
    """``{clip id: {"objects": {object_id: kind dict}, "distractors": [world box]}}``."""
    from nerflocbench.io.synth.info import read_synth_info

    out = {}
    for folder in sorted(clips_dir.iterdir()):
        if not (folder / "synth_info.json").is_file():
            continue
        info = read_synth_info(folder)
        objs, dis = {}, []
        for o in info.get("objects") or []:
            if o.get("distractor"):
                if o.get("box"):
                    dis.append(o["box"])
                continue
            objs[int(o["object_id"])] = {"pose": o.get("pose", "upright"),
                                         "support": o.get("support", "floor")}
        out[folder.name] = {"objects": objs, "distractors": dis}
    return out


def _world_ok(bench: Path, clips_dir: Path, entry: dict) -> bool:
    """Whether the clip's world frame (its annotation) is the shards' (centres within 1 cm)."""
    from nerflocbench.dataset.reader import open_shard
    from nerflocbench.io import read_clip

    clip = read_clip(clips_dir / entry["clip_id"], video=False)
    by_id = {int(o.object_id): np.asarray(o.translation, np.float64) for o in clip.objects}
    with open_shard(bench / entry["file"]) as sh:
        c2w = np.asarray(sh["views/cam_to_world"][0], np.float64)
        gt = np.asarray(sh["views/gt_corners"][0], np.float64)
        ids = np.asarray(sh["objects/instance_id"][()])
    for kp, i in zip(gt, ids):
        world = c2w[:3, :3] @ kp[0] + c2w[:3, 3]
        if int(i) not in by_id or np.linalg.norm(world - by_id[int(i)]) > 0.01:
            return False
    return True


def main(argv=None) -> int:
    from nerflocbench.dataset.reader import open_shard
    from nerflocbench.evaluation.ground_truth import load_ground_truth
    from nerflocbench.evaluation.predictions import read_predictions
    from nerflocbench.geometry.boxes import corners_from_box, fit_box_corners
    from nerflocbench.geometry.iou import iou_3d

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", required=True, help="a demo folder (clips/, bench/, runs/)")
    ap.add_argument("--split", default="test-scenes")
    ap.add_argument("--methods", default="nerfloc,nerfloc-paper,cdpn,3detr,detr3d,geometric")
    ap.add_argument("--min-score", type=float, default=0.0)
    args = ap.parse_args(argv)
    demo = Path(args.demo)
    bench, clips_dir = demo / "bench", demo / "clips"
    kinds = _kinds(clips_dir)
    manifest = json.loads((bench / "manifest.json").read_text())
    entries = {e["clip_id"]: e for e in manifest["shards"]}
    gt, _ = load_ground_truth(bench, args.split)
    clip_ids = sorted({g.shard for g in gt})
    world_ok = {c: _world_ok(bench, clips_dir, entries[c]) for c in clip_ids}
    ids, c2w = {}, {}
    for c in clip_ids:
        with open_shard(bench / entries[c]["file"]) as sh:
            ids[c] = [int(i) for i in sh["objects/instance_id"][()]]
            c2w[c] = np.asarray(sh["views/cam_to_world"][()], np.float64)
    print(f"split {args.split}: {len(clip_ids)} clips; world frames checked: "
          f"{sum(world_ok.values())} of {len(clip_ids)} agree\n")
    print("| method | kind | objects | found@0.1 | found@0.5 | median IoU |")
    print("|---|---|---:|---:|---:|---:|")
    hits_rows = []
    for method in [m for m in args.methods.split(",") if m]:
        path = demo / "runs" / method / "predictions.json"
        if not path.is_file():
            continue
        views = {(v["shard"], int(v["view"])): v["boxes"] for v in read_predictions(path)}
        per: dict[str, list[float]] = {}
        n_pred = n_dis = 0
        for g in gt:
            boxes = [b for b in views.get((g.shard, g.view), []) if b["score"] >= args.min_score]
            fitted = [np.asarray(fit_box_corners(np.asarray(b["corners"], np.float64)))[1:]
                      for b in boxes]
            vis = g.gt_visibility if g.gt_visibility is not None else np.ones(len(g.gt_ignore))
            for o, (kp, cat, ign, v) in enumerate(zip(g.gt_corners, g.gt_categories,
                                                      g.gt_ignore, vis)):
                if ign or v <= 0:
                    continue
                kind = kinds.get(g.shard, {}).get("objects", {}).get(ids[g.shard][o])
                label = "unknown" if kind is None else f"{kind['pose']}, on {kind['support']}"
                mine = [f for f, b in zip(fitted, boxes) if b["category"] == cat]
                best = max((float(iou_3d(f, kp[1:])) for f in mine), default=0.0)
                for key in (label, "all"):
                    per.setdefault(key, []).append(best)
            if world_ok.get(g.shard) and kinds.get(g.shard, {}).get("distractors"):
                w2c = np.linalg.inv(c2w[g.shard][g.view])
                dis = []
                for box in kinds[g.shard]["distractors"]:
                    kp = np.asarray(corners_from_box(np.asarray(box["rotation"]),
                                                     np.asarray(box["translation"]),
                                                     np.asarray(box["scale"])))
                    cam = kp @ w2c[:3, :3].T + w2c[:3, 3]
                    if cam[0, 2] > 0:
                        dis.append(cam[1:])
                for f in fitted:
                    n_pred += 1
                    if any(float(iou_3d(f, d)) >= 0.1 for d in dis):
                        n_dis += 1
        for key in sorted(per, key=lambda k: (k != "all", k)):
            v = np.asarray(per[key])
            print(f"| {method} | {key} | {v.size} | {100 * (v >= 0.1).mean():.0f} % | "
                  f"{100 * (v >= 0.5).mean():.0f} % | {np.median(v):.2f} |")
        hits_rows.append((method, n_pred, n_dis))
    print("\n| method | predictions (views with distractors) | on a distractor (IoU >= 0.1) |")
    print("|---|---:|---:|")
    for method, n_pred, n_dis in hits_rows:
        share = f"{100 * n_dis / n_pred:.1f} %" if n_pred else "-"
        print(f"| {method} | {n_pred} | {n_dis} ({share}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
