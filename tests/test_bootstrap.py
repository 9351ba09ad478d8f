"""95 % intervals by a bootstrap over clips (nerflocbench.evaluation.bootstrap)."""

import numpy as np
import pytest

from nerflocbench.evaluation.bootstrap import bootstrap_intervals
from nerflocbench.evaluation.protocols import PROTOCOL_NAMES, evaluate
from nerflocbench.evaluation.scoring import score_records
from nerflocbench.geometry.boxes import corners_from_box


def _box(x, size=0.3):
    return np.asarray(corners_from_box(np.eye(3), np.array([x, 0.0, 2.0]), np.full(3, size)))


def _view(clip, hit: bool, score=0.9):
    """One view of ``clip`` with one cup; its prediction on the cup (hit) or beside it."""
    gt = _box(0.0)
    pred = _box(0.0 if hit else 0.6)[1:]
    return {"shard": clip, "view": 0, "gt_corners": gt[None], "gt_categories": ["cup"],
            "gt_ignore": np.zeros(1, bool), "pred_corners": pred[None],
            "pred_categories": ["cup"], "pred_scores": np.array([score])}


def _records(pattern):
    recs = []
    for clip, hits in pattern.items():
        for v, h in enumerate(hits):
            r = _view(clip, h, score=0.9 - 0.01 * v)
            r["view"] = v
            recs.append(r)
    score_records(recs, "ranked")               # sets r["ious"], as the harness does
    return recs


def test_the_unit_resampled_is_the_clip():
    # two clips of 10 views: A all hits, B all misses. Drawing clips, a replicate is AA, AB
    # or BB, so every interval end is the mAP of one of those three; drawing views or boxes,
    # it would take many other values.
    recs = _records({"A": [True] * 10, "B": [False] * 10})
    iv = bootstrap_intervals(recs, "ranked", replicates=200)
    a = [r for r in recs if r["shard"] == "A"]
    b = [r for r in recs if r["shard"] == "B"]
    values = {round(evaluate(v, "ranked")["mAP"]["0.5"], 12) for v in (a + a, a + b, b + b)}
    lo, hi = iv["mAP"]["0.5"]
    assert round(lo, 12) in values and round(hi, 12) in values and lo < hi
    assert iv["num_clips"] == 2 and iv["unit"] == "clip" and iv["replicates"] == 200
    assert iv["average"][0] <= iv["average"][1]


def test_intervals_are_deterministic_and_tight_when_every_clip_agrees():
    recs = _records({c: [True, True, False] for c in "ABCDE"})
    one = bootstrap_intervals(recs, "ranked", replicates=100)
    assert one == bootstrap_intervals(recs, "ranked", replicates=100)
    point = evaluate(recs, "ranked")["mAP"]["0.5"]
    lo, hi = one["mAP"]["0.5"]
    assert lo <= point <= hi and hi - lo < 0.25
    other = bootstrap_intervals(recs, "ranked", replicates=100, seed=1)
    assert other["seed"] == 1


def test_level_and_empty_records():
    with pytest.raises(ValueError):
        bootstrap_intervals([], "ranked", level=1.5)
    assert bootstrap_intervals([], "ranked")["mAP"] == {}


@pytest.mark.parametrize("protocol", PROTOCOL_NAMES)
def test_each_replicate_is_the_protocol_over_the_drawn_clips(protocol):
    # the fast path (each clip's part of the walk, concatenated) against the protocol run on
    # the drawn clips' views themselves, replicate by replicate
    from nerflocbench.evaluation import bootstrap as bt
    rng = np.random.default_rng(3)
    recs = []
    for c in range(4):
        for v in range(3):
            gt = np.stack([_box(0.0), _box(0.5, 0.2)])
            pred = np.stack([_box(rng.normal(0, 0.08))[1:], _box(0.5 + rng.normal(0, 0.05),
                                                                   0.2)[1:],
                             _box(rng.normal(0.0, 0.1))[1:]])
            recs.append({"shard": f"c{c}", "view": v, "gt_corners": gt,
                         "gt_categories": ["cup", "laptop"], "gt_ignore": np.array([v == 2, 0],
                                                                                    bool),
                         "pred_corners": pred, "pred_categories": ["cup", "laptop", "cup"],
                         "pred_scores": np.round(rng.uniform(size=3), 1),
                         "K": np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]),
                         "height": 100, "width": 100, "gt_visibility": np.ones(2)})
    score_records(recs, protocol)
    iv = bt.bootstrap_intervals(recs, protocol, replicates=30, seed=5)
    clips = list(dict.fromkeys(r["shard"] for r in recs))
    draws = np.random.default_rng(5).integers(0, len(clips), size=(30, len(clips)))
    slow = []
    for row in draws:
        views = [r for i in row for r in recs if r["shard"] == clips[i]]
        slow.append(evaluate(views, protocol)["mAP"]["0.5"])
    lo, hi = np.percentile(slow, [2.5, 97.5])
    assert iv["mAP"]["0.5"] == pytest.approx([lo, hi], abs=1e-12)


def test_per_class_intervals():
    recs = _records({"A": [True] * 4, "B": [False] * 4, "C": [True, False] * 2})
    iv = bootstrap_intervals(recs, "ranked", replicates=200)
    assert set(iv["per_class"]) == {"cup"}
    # one class: its AP is the mAP in every replicate
    assert iv["per_class"]["cup"]["0.5"] == iv["mAP"]["0.5"]


def _without_predictions(recs):
    out = []
    for r in recs:
        e = {**r, "pred_corners": np.zeros((0, 8, 3)), "pred_categories": [],
             "pred_scores": np.zeros(0)}
        out.append(e)
    score_records(out, "ranked")
    return out


def test_paired_intervals_use_each_sides_own_draws():
    # against a method that predicts nothing (AP 0 in every replicate) the paired difference
    # is A's own replicates: its interval is A's bootstrap interval, to the digit
    from nerflocbench.evaluation.bootstrap import paired_intervals
    recs = _records({"A": [True, True, False], "B": [True, False, False],
                     "C": [True, True, True], "D": [False, False, True]})
    own = bootstrap_intervals(recs, "ranked", replicates=300)
    paired = paired_intervals(recs, _without_predictions(recs), "ranked", replicates=300)
    assert paired["mAP"] == own["mAP"] and paired["average"] == own["average"]
    assert paired["num_clips"] == 4 and paired["unit"] == "clip"
    same = paired_intervals(recs, recs, "ranked", replicates=300)
    assert same["mAP"]["0.5"] == [0.0, 0.0] and same["share_above"]["mAP"]["0.5"] == 0.0


def test_a_paired_difference_sees_what_overlapping_intervals_hide():
    # clips differ a lot in difficulty, and in every clip A finds one cup more than B: the
    # two rows' own intervals overlap, the paired difference lies wholly above 0
    from nerflocbench.evaluation.bootstrap import paired_intervals
    found = {"A": 9, "B": 6, "C": 3, "D": 7, "E": 4, "F": 8}
    a = _records({c: [True] * (n + 1) + [False] * (9 - n) for c, n in found.items()})
    b = _records({c: [True] * n + [False] * (10 - n) for c, n in found.items()})
    ia, ib = (bootstrap_intervals(r, "ranked", replicates=400)["mAP"]["0.5"] for r in (a, b))
    assert ia[0] < ib[1]                                  # the rows' intervals overlap
    paired = paired_intervals(a, b, "ranked", replicates=400)
    assert paired["mAP"]["0.5"][0] > 0 and paired["share_above"]["mAP"]["0.5"] == 1.0
    point = evaluate(a, "ranked")["mAP"]["0.5"] - evaluate(b, "ranked")["mAP"]["0.5"]
    assert paired["mAP"]["0.5"][0] <= point <= paired["mAP"]["0.5"][1]


def test_paired_intervals_need_the_same_clips():
    from nerflocbench.evaluation.bootstrap import paired_intervals
    a = _records({"A": [True], "B": [False]})
    b = _records({"A": [True], "C": [False]})
    with pytest.raises(ValueError, match="other clips"):
        paired_intervals(a, b, "ranked", replicates=10)
