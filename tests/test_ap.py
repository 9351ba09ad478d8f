"""Average precision: interpolation, the Objectron sequence, and the ranked (VOC) walk.

Every case here works on IoU values directly; nothing depends on the geometry module.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerflocbench.evaluation import (
    EvaluationError,
    compute_ap,
    objectron_sequence_ap,
    ranked_ap_from_matches,
    ranked_class_ap,
    select_best_gt,
)

from conftest import SHARED_DATA, data_file

VECTORS = SHARED_DATA / "objectron_ap_vectors.json"


@pytest.fixture(scope="module")
def vectors():
    data_file(VECTORS.name)
    return json.loads(VECTORS.read_text())


# --------------------------------------------------------------------------------------------
# compute_ap
# --------------------------------------------------------------------------------------------
# Exact equality (not a tolerance) is what the arithmetic allows here: the inputs are the
# same float64 values the reference saw (JSON round-trips doubles exactly), every operation
# (max, subtraction, product) is correctly rounded IEEE arithmetic, and the sum has at most 8
# non-zero terms per case, for which np.sum adds left to right like the reference. So a
# correct implementation reproduces the reference bit for bit, and any difference (a missing
# sentinel, a precision envelope taken from the left, delta-recall times the wrong precision)
# shows up far above 1e-12.
def test_compute_ap_matches_every_reference_case(vectors):
    cases = vectors["compute_ap_cases"]
    assert len(cases) >= 10
    for i, case in enumerate(cases):
        got = compute_ap(case["recall"], case["precision"])
        assert isinstance(got, float)
        assert got == case["ap"], (i, got, case["ap"])


def test_compute_ap_hand_worked():
    # recall [0.5, 0.5, 1.0], precision [1.0, 0.5, 2/3]
    # with sentinels: r = [0, .5, .5, 1, 1], p = [0, 1, .5, 2/3, 0]
    # envelope from the right: p = [1, 1, 2/3, 2/3, 0]
    # recall changes at i=0 (0 -> .5, times p[1] = 1) and i=2 (.5 -> 1, times p[3] = 2/3)
    # AP = .5 * 1 + .5 * 2/3 = 5/6
    assert compute_ap([0.5, 0.5, 1.0], [1.0, 0.5, 2 / 3]) == pytest.approx(5 / 6, abs=1e-12)
    # a case where the envelope changes the answer: recall [.25, .5], precision [.5, 1]
    # sentinels r [0, .25, .5, 1], p [0, .5, 1, 0] -> envelope [1, 1, 1, 0]
    # AP = .25 * 1 + .25 * 1 + .5 * 0 = .5 (without the envelope it would be .375)
    assert compute_ap([0.25, 0.5], [0.5, 1.0]) == pytest.approx(0.5, abs=1e-12)


def test_compute_ap_empty_and_shape_errors():
    # only the sentinels (0, 0) and (1, 0): one recall change times precision 0
    assert compute_ap([], []) == 0.0
    with pytest.raises(EvaluationError):
        compute_ap([0.5, 1.0], [1.0])


# --------------------------------------------------------------------------------------------
# objectron_sequence_ap
# --------------------------------------------------------------------------------------------
def test_objectron_sequence_matches_every_reference_case(vectors):
    # Same argument as for compute_ap: the PR points are ratios of integer counts (one
    # correctly rounded division each), so exact equality is attainable and asserted. The
    # cases pin the accumulation: precision = cumulative hits / cumulative predictions (0
    # while there are none), recall = cumulative hits / ground truth of the whole sequence,
    # one point per image (images without predictions included; they change nothing).
    cases = vectors["sequence_cases"]
    assert len(cases) >= 10
    for i, case in enumerate(cases):
        got = objectron_sequence_ap(case["images"], case["thresholds"])
        assert len(got) == len(case["thresholds"])
        assert list(got) == case["ap"], (i, got, case["ap"])


def test_objectron_sequence_hand_worked():
    images = [
        {"ious": [0.8, 0.3], "num_gt": 2},
        {"ious": [], "num_gt": 1},
        {"ious": [0.6], "num_gt": 1},
    ]
    # t = 0.5, G = 4. image 0: 1 hit of 2 -> (r .25, p .5); image 1 (no predictions): same
    # point; image 2: 2 hits of 3 -> (r .5, p 2/3).
    # sentinels: r [0, .25, .25, .5, 1], p [0, .5, .5, 2/3, 0] -> envelope [2/3]*4 + [0]
    # AP = .25 * 2/3 + .25 * 2/3 = 1/3
    # t = 0.7: hits 1, 1, 1 of 2, 2, 3 -> r .25 throughout, p [.5, .5, 1/3]
    # envelope at r .25 is .5 -> AP = .25 * .5 = .125
    # t = 0.9: no hits -> AP 0
    got = objectron_sequence_ap(images, [0.5, 0.7, 0.9])
    assert got == pytest.approx([1 / 3, 0.125, 0.0], abs=1e-12)


def test_objectron_sequence_hit_is_inclusive_and_empty_cases():
    # IoU exactly equal to t is a hit: one image, one prediction, one gt -> AP 1
    assert objectron_sequence_ap([{"ious": [0.5], "num_gt": 1}], [0.5]) == [1.0]
    assert objectron_sequence_ap([{"ious": [0.5], "num_gt": 1}], [0.6]) == [0.0]
    # no ground truth at all: recall stays 0 -> AP 0 (not a division error)
    assert objectron_sequence_ap([{"ious": [0.9], "num_gt": 0}], [0.5]) == [0.0]
    assert objectron_sequence_ap([], [0.5]) == [0.0]


# --------------------------------------------------------------------------------------------
# select_best_gt
# --------------------------------------------------------------------------------------------
def test_select_best_gt_rules():
    iou = np.array([
        [0.2, 0.7, 0.1],  # best: box 1 (highest IoU)
        [0.6, 0.6, 0.0],  # tie between 0 (ignored) and 1 -> the non-ignored box 1
        [0.4, 0.0, 0.4],  # tie between 0 (ignored) and 2 -> the non-ignored box 2
        [0.0, 0.0, 0.0],  # no overlap -> no best box (-1), a plain FP
        [0.9, 0.3, 0.0],  # best is ignored box 0 -> dropped
    ])
    ignored = np.array([True, False, False])
    best, best_iou, best_ign = select_best_gt(iou, ignored)
    assert best.tolist() == [1, 1, 2, -1, 0]
    assert best_iou.tolist() == [0.7, 0.6, 0.4, 0.0, 0.9]
    assert best_ign.tolist() == [False, False, False, False, True]
    # without an ignore mask the lowest index wins ties
    best, _, best_ign = select_best_gt(iou)
    assert best.tolist() == [1, 0, 0, -1, 0]
    assert not best_ign.any()
    # no gt in the view
    best, best_iou, best_ign = select_best_gt(np.zeros((2, 0)))
    assert best.tolist() == [-1, -1] and best_iou.tolist() == [0.0, 0.0]


# --------------------------------------------------------------------------------------------
# ranked walk, hand-worked (IoU matrices only)
# --------------------------------------------------------------------------------------------
def test_ranked_duplicates_one_tp_one_fp():
    # one view, gt0 and gt1; both predictions overlap gt0 (0.7 and 0.6), nothing finds gt1.
    # t = 0.5: p0 (0.9) TP, gt0 matched; p1 (0.8) best box gt0 already matched -> FP.
    # recall [.5, .5], precision [1, .5] -> AP = .5 * 1 = .5; final recall .5
    # t = 0.65: p0 TP, p1 (0.6 < 0.65) FP -> same; t = 0.75: both FP -> AP 0, recall 0
    res = ranked_class_ap([[0.9, 0.8]], [[[0.7, 0.0], [0.6, 0.0]]],
                          thresholds=[0.5, 0.65, 0.75])
    assert res.ap == pytest.approx([0.5, 0.5, 0.0], abs=1e-12)
    assert res.recall == pytest.approx([0.5, 0.5, 0.0], abs=1e-12)


def test_ranked_higher_score_wrong_prediction_first():
    # view: gt0, gt1. p_wrong IoU .2 with gt0; p_a IoU .8 with gt0; p_b IoU .6 with gt1. t=.5
    ious = [[[0.2, 0.0], [0.8, 0.0], [0.0, 0.6]]]
    # scores (0.9, 0.8, 0.7): walk FP, TP, TP: recall [0, .5, 1], precision [0, .5, 2/3]
    # sentinels r [0, 0, .5, 1, 1], p [0, 0, .5, 2/3, 0] -> envelope [2/3]*4 + [0]
    # AP = .5 * 2/3 + .5 * 2/3 = 2/3
    first = ranked_class_ap([[0.9, 0.8, 0.7]], ious, thresholds=[0.5])
    assert first.ap[0] == pytest.approx(2 / 3, abs=1e-12)
    assert first.recall[0] == 1.0
    # same boxes, the wrong one scored last: TP, TP, FP -> recall [.5, 1, 1],
    # precision [1, 1, 2/3] -> AP 1
    last = ranked_class_ap([[0.1, 0.8, 0.7]], ious, thresholds=[0.5])
    assert last.ap[0] == pytest.approx(1.0, abs=1e-12)


def test_ranked_ignored_gt_and_dropped_prediction():
    # view: gt0 counted, gt1 ignored. p0 (0.9): IoU .1 with gt0, .3 with gt1 -> best box gt1,
    # ignored -> dropped at every threshold. p1 (0.8): IoU .6 with gt0 -> TP at .5.
    # num_gt = 1 -> walk [TP]: AP 1, recall 1.
    ious = [[[0.1, 0.3], [0.6, 0.0]]]
    res = ranked_class_ap([[0.9, 0.8]], ious, [[False, True]], thresholds=[0.5])
    assert res.ap[0] == pytest.approx(1.0, abs=1e-12) and res.recall[0] == 1.0
    # control: with nothing ignored, num_gt = 2 and p0 is a FP (IoU .3 < .5) ranked first:
    # recall [0, .5], precision [0, .5] -> AP = .5 * .5 = .25
    res = ranked_class_ap([[0.9, 0.8]], ious, None, thresholds=[0.5])
    assert res.ap[0] == pytest.approx(0.25, abs=1e-12) and res.recall[0] == 0.5


def test_ranked_prediction_without_any_overlap_in_ignored_only_view_is_fp():
    # view 0: one counted gt, p (0.5) IoU .8 -> TP. view 1: only an ignored gt and a
    # prediction (0.9) that does not overlap it at all: it has no best box -> FP (not dropped).
    # walk: FP, TP -> recall [0, 1], precision [0, .5] -> AP = 1 * .5 = .5
    res = ranked_class_ap([[0.5], [0.9]], [[[0.8]], [[0.0]]], [[False], [True]],
                          thresholds=[0.5])
    assert res.ap[0] == pytest.approx(0.5, abs=1e-12)


def test_ranked_view_without_gt_gives_fp():
    # view 0 has the class's only gt (p 0.5, IoU .8); view 1 has no gt of the class (0.9).
    # walk FP, TP -> AP .5 (as above), recall 1
    res = ranked_class_ap([[0.5], [0.9]], [[[0.8]], np.zeros((1, 0))], thresholds=[0.5])
    assert res.ap[0] == pytest.approx(0.5, abs=1e-12) and res.recall[0] == 1.0


def test_ranked_threshold_dependence_and_equality():
    # gt0, gt1; p0 (0.9) IoU exactly 0.5 with gt0, p1 (0.8) IoU exactly 0.25 with gt1.
    ious = [[[0.5, 0.0], [0.0, 0.25]]]
    thr = [0.1, 0.2, 0.25, 0.3, 0.5, 0.6]
    # >= (ranked): t .1, .2, .25: TP TP -> AP 1; t .3, .5: TP FP -> r [.5, .5], p [1, .5]
    # -> AP .5; t .6: FP FP -> 0
    geq = ranked_class_ap([[0.9, 0.8]], ious, thresholds=thr)
    assert geq.ap == pytest.approx([1, 1, 1, 0.5, 0.5, 0], abs=1e-12)
    # > (nerfloc-paper): t .25: p1 not > .25 -> .5; t .5: p0 not > .5 -> 0
    gt = ranked_class_ap([[0.9, 0.8]], ious, thresholds=thr, strict=True)
    assert gt.ap == pytest.approx([1, 1, 0.5, 0.5, 0, 0], abs=1e-12)
    assert gt.recall == pytest.approx([1, 1, 0.5, 0.5, 0, 0], abs=1e-12)


def test_ranked_matching_is_independent_per_threshold():
    # one gt; p0 (0.9) IoU .4, p1 (0.8) IoU .8.
    # t .3: p0 TP, p1 FP -> r [1, 1], p [1, .5] -> AP 1
    # t .5: p0 FP, p1 TP (gt0 was matched only at .3, not at .5) -> r [0, 1], p [0, .5]
    #   -> AP = 1 * .5 = .5
    res = ranked_class_ap([[0.9, 0.8]], [[[0.4], [0.8]]], thresholds=[0.3, 0.5])
    assert res.ap == pytest.approx([1.0, 0.5], abs=1e-12)
    assert res.recall.tolist() == [1.0, 1.0]


def test_ranked_score_ties_keep_input_order():
    # one gt; two predictions with the same score: pa IoU .6, pb IoU .9.
    # order (pa, pb), t .7: pa FP, pb TP -> r [0, 1], p [0, .5] -> AP .5
    # order (pb, pa), t .7: pb TP, pa FP -> r [1, 1], p [1, .5] -> AP 1
    # t .5 either way: first TP, second FP -> AP 1
    a = ranked_class_ap([[0.8, 0.8]], [[[0.6], [0.9]]], thresholds=[0.5, 0.7])
    b = ranked_class_ap([[0.8, 0.8]], [[[0.9], [0.6]]], thresholds=[0.5, 0.7])
    assert a.ap == pytest.approx([1.0, 0.5], abs=1e-12)
    assert b.ap == pytest.approx([1.0, 1.0], abs=1e-12)
    # across views: ties are walked in view order (view 1's prediction second)
    c = ranked_class_ap([[0.8], [0.8]], [[[0.6]], [[0.9]]], thresholds=[0.7])
    # view 0: gt0, pa .6; view 1: gt1, pb .9; num_gt 2; walk FP, TP -> r [0, .5],
    # p [0, .5] -> AP .25
    assert c.ap[0] == pytest.approx(0.25, abs=1e-12)


def test_ranked_no_gt_gives_nan_and_no_predictions_gives_zero():
    res = ranked_class_ap([[0.9]], [np.zeros((1, 0))], thresholds=[0.5, 0.7])
    assert np.isnan(res.ap).all() and np.isnan(res.recall).all()
    res = ranked_class_ap([[]], [np.zeros((0, 2))], thresholds=[0.5])
    assert res.ap.tolist() == [0.0] and res.recall.tolist() == [0.0]


def test_ranked_rejects_bad_input():
    with pytest.raises(EvaluationError):
        ranked_ap_from_matches([np.nan], [0.5], [0], 1, [0.5])
    with pytest.raises(EvaluationError):
        ranked_ap_from_matches([0.5, 0.4], [0.5], [0], 1, [0.5])
    with pytest.raises(EvaluationError):
        ranked_class_ap([[0.5]], [np.zeros((2, 1))], thresholds=[0.5])


# --------------------------------------------------------------------------------------------
# ranked walk against a plain sequential reference on random inputs
# --------------------------------------------------------------------------------------------
def _reference_walk(scores, ious, ignored, t, strict):
    """Straight transcription of docs/EVALUATION.md's loop (one threshold), for comparison."""
    preds = []
    for v, (s, m) in enumerate(zip(scores, ious)):
        for i in range(len(s)):
            preds.append((s[i], v, i))
    preds.sort(key=lambda x: -x[0])  # Python's sort is stable: ties keep (view, index) order
    num_gt = sum(int((~np.asarray(g)).sum()) for g in ignored)
    matched = set()
    tp = fp = 0
    rec, prec = [], []
    for _, v, i in preds:
        row = np.asarray(ious[v][i])
        if row.size == 0 or row.max() <= 0:
            fp += 1
        else:
            cands = np.flatnonzero(row == row.max())
            kept = [c for c in cands if not ignored[v][c]]
            j = kept[0] if kept else cands[0]
            if ignored[v][j]:
                continue
            ok = row[j] > t if strict else row[j] >= t
            if ok and (v, j) not in matched:
                matched.add((v, j))
                tp += 1
            else:
                fp += 1
        rec.append(tp / num_gt)
        prec.append(tp / (tp + fp))
    return compute_ap(rec, prec), (rec[-1] if rec else 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_ranked_matches_sequential_reference(seed):
    rng = np.random.default_rng(seed)
    n_views = 12
    scores, ious, ignored = [], [], []
    for _ in range(n_views):
        p, g = rng.integers(0, 5), rng.integers(0, 4)
        # IoUs on a coarse grid so that ties (in IoU and in score) actually happen
        m = np.round(rng.uniform(-0.3, 1.0, size=(p, g)).clip(0, 1), 1)
        scores.append(np.round(rng.uniform(0, 1, size=p), 1))
        ious.append(m)
        ignored.append(rng.uniform(size=g) < 0.25)
    if sum(int((~g).sum()) for g in ignored) == 0:
        ignored[0] = np.zeros_like(ignored[0])
        if ignored[0].size == 0:
            pytest.skip("no gt drawn")
    thr = [0.1, 0.3, 0.5, 0.7, 0.9]
    for strict in (False, True):
        res = ranked_class_ap(scores, ious, ignored, thresholds=thr, strict=strict)
        for j, t in enumerate(thr):
            ap, rec = _reference_walk(scores, ious, ignored, t, strict)
            assert res.ap[j] == pytest.approx(ap, abs=1e-12), (strict, t)
            assert res.recall[j] == pytest.approx(rec, abs=1e-12), (strict, t)
