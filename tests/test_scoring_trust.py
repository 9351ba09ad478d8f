"""Scoring trust (issue 29): what a hostile predictions file could do to its own score.

- protocol ``objectron`` matches each prediction to its nearest box, not one to one: copies
  of a box were hits too (every box copied 10x: mAP 61 % -> 611 %). Now an object is hit at
  most once (its match of highest IoU), the rest are misses, counted in ``duplicates`` and
  said in one warning line; a file with one prediction per object scores as before;
- no protocol reports AP or recall outside [0, 1];
- a predictions file keeps 10 boxes per view, as a checkpoint does;
- a submitted ``raw_score`` (or any refinement field) is never read, and extra fields never
  change a score.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.evaluation import evaluate, objectron_sequence_ap
from nerflocbench.evaluation.ap import keep_best_match, objectron_matches
from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.evaluation.predictions import (MAX_BOXES_PER_VIEW, REFINEMENT_FIELDS,
                                                 cap_boxes, check_predictions)
from nerflocbench.evaluation.protocols import PROTOCOL_NAMES
from nerflocbench.evaluation.scoring import save_result
from nerflocbench.evaluation.scoring import score_predictions as _score_predictions

torch.set_num_threads(1)


def score_predictions(*args, **kw):
    """score_predictions without the bootstrap intervals where it has them (seconds per
    call, and nothing these tests look at)."""
    import inspect
    if "intervals" in inspect.signature(_score_predictions).parameters:
        kw.setdefault("intervals", False)
    return _score_predictions(*args, **kw)

PROTOCOLS = PROTOCOL_NAMES


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=4, views=4, splits=["train", "test-scenes", "test-scenes", "test-scenes"],
             seed=7)


def _honest(bench, shift=0.04):
    """One prediction per gt box of the split: the box moved by ``shift`` m (IoU < 1), scores
    that differ per box (so the ranking is not all ties)."""
    gts, _ = load_ground_truth(bench, "test-scenes")
    views, k = [], 0
    for g in gts:
        boxes = []
        for c, cat in zip(g.gt_corners, g.gt_categories):
            k += 1
            boxes.append({"corners": (c[1:] + shift * (k % 3)).tolist(), "category": cat,
                          "score": round(0.3 + 0.6 * ((7 * k) % 11) / 11, 6)})
        views.append({"shard": g.shard, "view": g.view, "boxes": boxes})
    return {"views": views}


def _copied(doc, times=10):
    return {"views": [{**v, "boxes": [dict(b) for b in v["boxes"] for _ in range(times)]}
                      for v in doc["views"]]}


def _fractions(block):
    """Every AP, recall and Average of a metrics block (None left out)."""
    out = [block["average"]] if block["average"] is not None else []
    for key in ("mAP", "recall"):
        out += [v for v in block[key].values() if v is not None]
    for key in ("per_class", "per_class_recall"):
        out += [v for per in block[key].values() for v in per.values() if v is not None]
    return out


def _public_images(records, cls, thresholds):
    """The public evaluator's images of class ``cls``: the toolkit's own walk without the
    ``matched`` index, which is exactly the public rules."""
    from nerflocbench.evaluation.protocols import _objectron_images, _parse_view, get_protocol
    proto = get_protocol("objectron")
    parsed = [_parse_view(r, i, proto) for i, r in enumerate(records)]
    images, _, _ = _objectron_images(parsed, cls)
    return [{"ious": im["ious"], "num_gt": im["num_gt"]} for im in images]


# --------------------------------------------------------------------------------------------
# 1. objectron: one hit per object
# --------------------------------------------------------------------------------------------
def test_copied_boxes_cannot_lift_objectron_ap(bench):
    """Every box copied 10x: the public rules give ten times the AP (above 1); the toolkit
    finds the same objects (the same recall), counts 9 duplicates per hit object, stays in
    [0, 1] and says so in one warning line."""
    honest = score_predictions(_honest(bench), bench, "test-scenes", "objectron").metrics
    # (the per-view cap lifted: with two objects in a view it would keep the ten copies of
    # the better-scored one only, tested below)
    res = score_predictions(_copied(_honest(bench)), bench, "test-scenes", "objectron",
                            top_k=100)
    m = res.metrics
    assert honest["duplicates"] == 0
    assert not any("duplicates" in w for w in honest["warnings"])
    assert all(0.0 <= x <= 1.0 for x in _fractions(m)), m["mAP"]
    assert m["recall"] == honest["recall"]              # the same objects found, no more
    assert m["num_predictions"] == 10 * honest["num_predictions"]
    # duplicates: 9 per hit at the lowest threshold (the copies have the hit's own IoU)
    hits = sum(int(round(r * n)) for r, n in zip(
        [honest["per_class_recall"][c]["0.1"] for c in honest["classes_in_mean"]],
        [honest["per_class_num_gt"][c] for c in honest["classes_in_mean"]]))
    assert hits > 0 and m["duplicates"] == 9 * hits
    lines = [w for w in m["warnings"] if "protocol objectron" in w]
    assert len(lines) == 1 and f"{m['duplicates']} predictions" in lines[0]
    assert "\n" not in lines[0] and "docs/EVALUATION.md" in lines[0]
    # what the public evaluator makes of the same file: above 1 (the bug this closes)
    cls = honest["classes_in_mean"][0]
    public = objectron_sequence_ap(_public_images(res.records, cls, m["thresholds"]),
                                   m["thresholds"])
    assert max(public) > 1.0
    assert public[0] == pytest.approx(10 * honest["per_class"][cls]["0.1"], rel=1e-9)


def test_one_prediction_per_object_scores_as_the_public_rules(bench):
    """A file with at most one prediction per object: exactly the public evaluator's AP
    (the toolkit's deviation changes nothing for it)."""
    res = score_predictions(_honest(bench), bench, "test-scenes", "objectron")
    m = res.metrics
    assert m["duplicates"] == 0 and m["classes_in_mean"]
    for cls in m["classes_in_mean"]:
        public = objectron_sequence_ap(_public_images(res.records, cls, m["thresholds"]),
                                       m["thresholds"])
        assert [m["per_class"][cls][format(t, "g")] for t in m["thresholds"]] == public


def test_the_hit_is_the_match_of_highest_iou():
    # one cup box, two predictions nearest it: IoU .3 first, .8 second
    view = {"gt_categories": ["cup"], "pred_categories": ["cup", "cup"],
            "pred_scores": [0.9, 0.8], "ious": [[0.3], [0.8]],
            "gt_2d": np.zeros((1, 9, 2)), "pred_2d": np.ones((2, 9, 2))}
    out = evaluate([view], "objectron", [0.2, 0.5])
    # t .5: the .8 match is the hit (the first one kept would give 0): r 1, p .5 -> AP .5;
    # t .2: the public rules count 2 hits of 1 box (recall 2, AP 2); here 1 hit -> AP .5
    assert out["mAP"]["0.5"] == 0.5 and out["mAP"]["0.2"] == 0.5
    assert out["recall"]["0.2"] == 1.0 and out["duplicates"] == 1
    assert objectron_sequence_ap([{"ious": [0.3, 0.8], "num_gt": 1}], [0.2]) == [2.0]
    # the duplicate's IoU below the lowest threshold: no hit lost, none counted
    assert evaluate([view], "objectron", [0.5])["duplicates"] == 0


def test_keep_best_match():
    keep = keep_best_match([0.3, 0.8, 0.8, 0.1, 0.0], [0, 0, 0, 2, 1])
    assert keep.tolist() == [False, True, False, True, True]   # ties: the first in the view
    assert keep_best_match([], []).tolist() == []
    m = objectron_matches([{"ious": [0.7, 0.7, 0.2], "matched": [1, 1, 0], "num_gt": 2}],
                          [0.1, 0.5])
    assert m.tp.tolist() == [[2, 1]] and m.num_duplicates == 1
    raw = objectron_matches([{"ious": [0.7, 0.7, 0.2], "num_gt": 2}], [0.1, 0.5])
    assert raw.tp.tolist() == [[3, 2]] and raw.num_duplicates == 0   # the public arithmetic


def _random_views(rng, n_views=8, classes=("cup", "shoe")):
    """Views with heavy duplication: many predictions per box, random IoUs, scores with
    ties, ignored boxes, low visibility, 2D keypoints near random boxes."""
    views = []
    for _ in range(n_views):
        g = int(rng.integers(0, 4))
        p = int(rng.integers(0, 12))
        gt_cat = [str(rng.choice(classes)) for _ in range(g)]
        pred_cat = [str(rng.choice(classes)) for _ in range(p)]
        ious = rng.choice([0.0, 0.15, 0.5, 0.9, 1.0], size=(p, g)) * rng.uniform(0.9, 1, (p, g))
        gt_2d = rng.uniform(0, 100, (g, 9, 2))
        near = rng.integers(0, max(g, 1), p)
        pred_2d = (gt_2d[near] if g else rng.uniform(0, 100, (p, 9, 2))) + rng.normal(0, 1,
                                                                                     (p, 9, 2))
        views.append({"gt_categories": gt_cat, "pred_categories": pred_cat,
                      "pred_scores": rng.choice([0.2, 0.5, 0.5, 0.9], size=p),
                      "ious": np.minimum(ious, 1.0), "gt_ignore": rng.uniform(size=g) < 0.2,
                      "gt_visibility": rng.choice([0.05, 0.5, 1.0], size=g),
                      "gt_2d": gt_2d, "pred_2d": pred_2d})
    return views


@pytest.mark.parametrize("protocol", PROTOCOLS)
@pytest.mark.parametrize("seed", range(6))
def test_no_protocol_leaves_zero_to_one(protocol, seed):
    """AP, recall and Average within [0, 1] under every protocol, whatever the duplication."""
    views = _random_views(np.random.default_rng(seed))
    out = evaluate(views, protocol)
    vals = _fractions(out)
    assert vals and all(0.0 <= x <= 1.0 for x in vals), (protocol, seed, out["mAP"])
    if protocol != "objectron":
        assert out["duplicates"] == 0


# --------------------------------------------------------------------------------------------
# 2a. the per-view box cap
# --------------------------------------------------------------------------------------------
def test_the_cap_is_a_checkpoints():
    from nerflocbench.training.trainer import TrainConfig
    import inspect
    from nerflocbench.training.detections import decode
    assert MAX_BOXES_PER_VIEW == TrainConfig.top_k == 10
    assert inspect.signature(decode).parameters["top_k"].default == MAX_BOXES_PER_VIEW


def test_cap_boxes_highest_first_stable_ties():
    boxes = [{"score": s, "i": i} for i, s in enumerate([0.5, 0.9, 0.5, 0.1, 0.5, 0.9])]
    assert [b["i"] for b in cap_boxes(boxes, 3)] == [0, 1, 5]     # 0.9, 0.9, first 0.5
    assert [b["i"] for b in cap_boxes(boxes, 4)] == [0, 1, 2, 5]
    assert cap_boxes(boxes, 6) == boxes


def test_a_predictions_file_is_cut_to_ten_boxes_per_view(bench):
    """Junk boxes scored above the honest ones push them past the cap: only the 10 best of
    each view are scored (the old scorer scored all and found every object)."""
    doc = _honest(bench)
    for v in doc["views"]:
        junk = [{"corners": (np.asarray(b["corners"]) + 5.0).tolist(), "category": b["category"],
                 "score": 0.95} for b in v["boxes"] for _ in range(10)]
        v["boxes"] = v["boxes"] + junk
    m = score_predictions(doc, bench, "test-scenes").metrics
    assert m["top_k"] == 10 and m["mAP"]["0.1"] == 0.0 and m["recall"]["0.1"] == 0.0
    n_boxes = sum(len(v["boxes"]) for v in doc["views"])
    assert m["num_predictions"] == 10 * len(doc["views"])
    assert m["num_boxes_cut"] == n_boxes - m["num_predictions"]
    cut = [w for w in m["warnings"] if "per-view cap" in w]
    assert len(cut) == 1 and cut[0].startswith(f"{m['num_boxes_cut']} boxes beyond the 10")
    # with the cap lifted explicitly (score --top-k) the honest boxes are found again
    assert score_predictions(doc, bench, "test-scenes", top_k=100).metrics["recall"]["0.1"] > 0
    # ties: among equal scores the earlier boxes of the file are kept
    tied = _honest(bench)
    for v in tied["views"]:
        junk = [{"corners": (np.asarray(b["corners"]) + 5.0).tolist(), "category": b["category"],
                 "score": 0.5} for b in v["boxes"] for _ in range(10)]
        v["boxes"] = ([dict(b, score=0.5) for b in v["boxes"]] + junk)
    first = score_predictions(tied, bench, "test-scenes").metrics
    assert first["recall"]["0.1"] == 1.0
    for v in tied["views"]:
        v["boxes"] = v["boxes"][::-1]
    assert score_predictions(tied, bench, "test-scenes").metrics["recall"]["0.1"] == 0.0


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_file_under_the_cap_scores_as_before(bench, protocol):
    """At most 10 boxes per view: the cap changes nothing (the same numbers as with no cap
    at all), and nothing is said."""
    doc = _honest(bench)
    m = score_predictions(doc, bench, "test-scenes", protocol).metrics
    lifted = score_predictions(doc, bench, "test-scenes", protocol, top_k=10 ** 6).metrics
    for key in ("mAP", "average", "per_class", "recall", "num_predictions", "duplicates"):
        assert m[key] == lifted[key], key
    assert m["num_boxes_cut"] == 0 and m["warnings"] == []


# --------------------------------------------------------------------------------------------
# 2b, 2c. raw_score and other fields a file may carry
# --------------------------------------------------------------------------------------------
def test_check_predictions_drops_the_refinement_fields(bench):
    _, info = load_ground_truth(bench, "test-scenes")
    doc = _honest(bench)
    box = doc["views"][0]["boxes"][0]
    box.update(raw_score=1.0, hidden_faces=0, refined=True, raw_corners=box["corners"],
               note="mine")
    preds, _ = check_predictions(doc, info["index"])
    key = (doc["views"][0]["shard"], doc["views"][0]["view"])
    assert preds[key].extra[0] == {"note": "mine"}
    assert set(REFINEMENT_FIELDS) == {"raw_score", "raw_corners", "hidden_faces", "refined"}
    kept, _ = check_predictions(doc, info["index"], refinement_output=True)
    assert set(kept[key].extra[0]) == {"raw_score", "hidden_faces", "refined", "raw_corners",
                                       "note"}


@pytest.fixture
def cheap_refinement(bench, monkeypatch):
    """The real refine_predictions with its costly parts replaced: the field is not read and
    each box 'refines' onto itself with one hidden side face, so the refined row is the
    unrefined boxes, each score times unseen_score once."""
    import nerflocbench.nerf as nerf
    import nerflocbench.evaluation.refine.predictions as rp
    from nerflocbench.dataset.layout import BenchLayout
    from nerflocbench.dataset.manifest import read_manifest
    made = []
    for e in read_manifest(bench)["shards"]:
        path = BenchLayout(bench).entry_field_path(e["clip_id"], e["file"])
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(b"")
            made.append(path)
    monkeypatch.setattr(nerf, "load_field", lambda path: None)
    monkeypatch.setattr(rp, "refine_boxes", lambda field, start, pose, cfg, cameras=None,
                        return_info=False: (np.asarray(start),
                                            {"hidden_faces": [1] * len(start)}))
    yield
    for path in made:
        path.unlink()


def _with_junk(doc, bad_keys):
    """``doc`` with fields nobody reads everywhere, and a forged ``raw_score`` per box that
    ranks the worst boxes first."""
    out = {"views": [], "meta": {"junk": [1, 2], "method": "mine"}, "junk": {"a": 1}}
    for v in doc["views"]:
        boxes = []
        for i, b in enumerate(v["boxes"]):
            j = dict(b, junk="x" * 5, note={"n": i}, hidden_faces=0, refined=True,
                     raw_corners=(np.asarray(b["corners"]) + 9).tolist(),
                     raw_score=1.0 if (v["shard"], v["view"], i) in bad_keys else 0.01)
            boxes.append(j)
        out["views"].append({**v, "boxes": boxes, "junk": None, "iou": 1.0})
    return out


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_extra_fields_and_a_forged_raw_score_change_nothing(bench, protocol, cheap_refinement):
    """The same metrics, unrefined and refined (score --refine), whatever extra fields a file
    carries; a forged raw_score is not the refined row's score: the refinement takes the
    submitted score (times unseen_score per hidden face)."""
    doc = _honest(bench, shift=0.0)
    # half the boxes moved far off: the forged raw_score would rank exactly those first
    bad = set()
    for v in doc["views"]:
        for i, b in enumerate(v["boxes"]):
            if i % 2 == 0:
                b["corners"] = (np.asarray(b["corners"]) + 0.3).tolist()
                bad.add((v["shard"], v["view"], i))
    doc["meta"] = {"method": "mine"}
    plain = score_predictions(doc, bench, "test-scenes", protocol, refine=True)
    junk = score_predictions(_with_junk(doc, bad), bench, "test-scenes", protocol, refine=True)
    for key in set(plain.metrics) - {"date"}:
        assert junk.metrics[key] == plain.metrics[key], key
    from nerflocbench.evaluation.refine import RefineConfig
    factor = RefineConfig().unseen_score
    for v_in, v_out in zip(doc["views"], junk.refined.predictions):
        for b_in, b_out in zip(v_in["boxes"], v_out["boxes"]):
            assert b_out["raw_score"] == b_in["score"]
            assert b_out["score"] == pytest.approx(b_in["score"] * factor, rel=1e-12)
            assert b_out["raw_corners"] == b_in["corners"]
    # the forged raw_score is not written back as the unrefined row's either
    assert all("raw_score" not in b for v in junk.predictions for b in v["boxes"])
    assert all(b["junk"] == "x" * 5 for v in junk.predictions for b in v["boxes"])


def test_refine_predictions_reads_raw_score_only_from_its_own_output(bench, cheap_refinement):
    from nerflocbench.evaluation.refine import RefineConfig, refine_predictions
    factor = RefineConfig().unseen_score
    v = _honest(bench)["views"][0]
    view = {**v, "boxes": [dict(v["boxes"][0], fitted_corners=v["boxes"][0]["corners"],
                                score=0.5, raw_score=0.99)]}
    once = refine_predictions([view], bench)
    assert once[0]["boxes"][0]["raw_score"] == 0.5          # not the 0.99 it was handed
    assert once[0]["boxes"][0]["score"] == pytest.approx(0.5 * factor, rel=1e-12)
    twice = refine_predictions(once, bench)                  # its own output: not lowered again
    assert twice[0]["boxes"][0]["score"] == once[0]["boxes"][0]["score"]


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------
def test_cli_score_copied_file_objectron(bench, tmp_path):
    src = tmp_path / "copied.json"
    src.write_text(json.dumps(_copied(_honest(bench))))
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["score", "--predictions", str(src), "--bench", str(bench),
                                    "--protocol", "objectron", "--out", str(out),
                                    "--no-figures", "--threads", "1"])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["duplicates"] > 0 and all(0.0 <= x <= 1.0 for x in _fractions(m))
    warned = [line for line in res.stderr.splitlines() if "protocol objectron" in line]
    assert len(warned) == 1 and warned[0].startswith("warning: ")
    assert f"{m['duplicates']} predictions" in warned[0] and "Traceback" not in res.output


def test_saved_metrics_of_a_copied_file_pass_the_schema(bench, tmp_path):
    res = score_predictions(_copied(_honest(bench)), bench, "test-scenes", "objectron",
                            symmetric=True)
    paths = save_result(res, tmp_path / "o", figures=False)
    m = json.loads(paths["metrics"].read_text())
    assert m["duplicates"] == res.metrics["duplicates"] > 0
    assert m["symmetric"]["duplicates"] >= m["duplicates"]   # symmetric IoU >= plain IoU
