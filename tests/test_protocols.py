"""Protocols and :func:`evaluate`: hand-worked cases on IoU matrices, one end-to-end run on
real boxes (needs :mod:`nerflocbench.geometry.iou`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerflocbench.evaluation import (
    PAPER_THRESHOLDS,
    PROTOCOLS,
    RANKED_THRESHOLDS,
    EvaluationError,
    evaluate,
    get_protocol,
    objectron_sequence_ap,
    threshold_key,
)
from nerflocbench.evaluation.protocols import PROTOCOL_NAMES

PAPER_KEYS = ["0.1", "0.2", "0.25", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9"]
RANKED_KEYS = ["0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9"]


def test_protocol_table_and_keys():
    assert list(PROTOCOLS) == ["ranked", "nerfloc-paper", "objectron"]
    assert PROTOCOL_NAMES == tuple(PROTOCOLS)
    assert all(PROTOCOLS[name].name == name for name in PROTOCOL_NAMES)
    assert [threshold_key(t) for t in RANKED_THRESHOLDS] == RANKED_KEYS
    assert [threshold_key(t) for t in PAPER_THRESHOLDS] == PAPER_KEYS
    assert get_protocol("ranked").strict is False
    assert get_protocol("nerfloc-paper").strict is True
    assert get_protocol("objectron").ranked is False
    with pytest.raises(EvaluationError):
        get_protocol("voc")


def _two_box_view():
    # gt0, gt1 (cup); p0 (0.9) IoU exactly 0.5 with gt0, p1 (0.8) IoU exactly 0.25 with gt1
    return {"gt_categories": ["cup", "cup"], "pred_categories": ["cup", "cup"],
            "pred_scores": [0.9, 0.8], "ious": [[0.5, 0.0], [0.0, 0.25]]}


def test_evaluate_ranked_thresholds_and_average():
    out = evaluate([_two_box_view()])
    # >=: t .1, .2: both TP -> AP 1; t .3, .4, .5: TP (0.5 >= 0.5), FP -> r [.5, .5],
    # p [1, .5] -> AP .5; t .6 .. .9: both FP -> 0. Average = (2 + 3 * .5) / 9 = 3.5 / 9
    assert out["protocol"] == "ranked"
    assert list(out["mAP"]) == RANKED_KEYS
    assert out["thresholds"] == list(RANKED_THRESHOLDS)
    assert [out["mAP"][k] for k in RANKED_KEYS] == pytest.approx(
        [1, 1, 0.5, 0.5, 0.5, 0, 0, 0, 0], abs=1e-12)
    assert out["average"] == pytest.approx(3.5 / 9, abs=1e-12)
    assert out["recall"]["0.5"] == pytest.approx(0.5, abs=1e-12)
    assert out["per_class"]["cup"]["0.2"] == pytest.approx(1.0, abs=1e-12)
    assert out["num_views"] == 1 and out["num_gt"] == 2 and out["num_predictions"] == 2


def test_evaluate_paper_protocol_is_strict():
    out = evaluate([_two_box_view()], protocol="nerfloc-paper")
    # >: t .1, .2: AP 1; t .25: p1's 0.25 is not > 0.25 -> .5; t .3, .4: .5;
    # t .5: p0's 0.5 is not > 0.5 -> 0; t .6 .. .9: 0. Average over the ten = 3.5 / 10
    assert out["protocol"] == "nerfloc-paper"
    assert list(out["mAP"]) == PAPER_KEYS
    assert [out["mAP"][k] for k in PAPER_KEYS] == pytest.approx(
        [1, 1, 0.5, 0.5, 0.5, 0, 0, 0, 0, 0], abs=1e-12)
    assert out["average"] == pytest.approx(0.35, abs=1e-12)


def test_evaluate_class_without_gt_is_left_out_of_the_mean():
    views = [
        # cup: one gt, one prediction (IoU .8) -> AP 1. shoe: a prediction but no shoe gt
        # anywhere; its IoU with the cup box (.9) must not count (different class).
        {"gt_categories": ["cup"], "pred_categories": ["cup", "shoe"],
         "pred_scores": [0.9, 0.7], "ious": [[0.8], [0.9]]},
        # book: gt but no prediction -> AP 0, and it is in the mean
        {"gt_categories": ["book"], "pred_categories": [], "pred_scores": [],
         "ious": np.zeros((0, 1))},
    ]
    out = evaluate(views, thresholds=[0.5])
    # mAP = (cup 1 + book 0) / 2 = .5 (with shoe as 0 it would be 1/3)
    assert out["per_class"]["cup"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    assert out["per_class"]["book"]["0.5"] == 0.0
    assert out["per_class"]["shoe"]["0.5"] is None
    assert out["mAP"]["0.5"] == pytest.approx(0.5, abs=1e-12)
    assert out["classes_in_mean"] == ["book", "cup"]
    assert out["per_class_num_gt"] == {"book": 1, "cup": 1, "shoe": 0}
    assert out["recall"]["0.5"] == pytest.approx(0.5, abs=1e-12)
    # restricted to one class
    only = evaluate(views, thresholds=[0.5], classes=["cup"])
    assert list(only["per_class"]) == ["cup"] and only["mAP"]["0.5"] == pytest.approx(1.0)
    json.dumps(out, allow_nan=False)  # the result is plain JSON (None, never NaN)


def test_evaluate_ignored_gt_drops_prediction():
    # gt0 counted, gt1 ignored. p0 (0.9) best box gt1 (IoU .3) -> dropped; p1 (0.8) TP on
    # gt0 -> AP 1, recall 1; num_gt 1, one ignored.
    views = [{"gt_categories": ["cup", "cup"], "gt_ignore": [False, True],
              "pred_categories": ["cup", "cup"], "pred_scores": [0.9, 0.8],
              "ious": [[0.1, 0.3], [0.6, 0.0]]}]
    out = evaluate(views, thresholds=[0.5])
    assert out["mAP"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    assert out["num_gt"] == 1 and out["num_gt_ignored"] == 1
    # control without the mask: p0 is a FP ranked first, num_gt 2 -> AP .25
    views[0]["gt_ignore"] = [False, False]
    assert evaluate(views, thresholds=[0.5])["mAP"]["0.5"] == pytest.approx(0.25, abs=1e-12)


def test_evaluate_all_classes_without_gt_gives_none():
    out = evaluate([{"gt_categories": [], "pred_categories": ["cup"], "pred_scores": [0.5],
                     "ious": np.zeros((1, 0))}], thresholds=[0.5, 0.7])
    assert out["mAP"] == {"0.5": None, "0.7": None} and out["average"] is None
    assert evaluate([])["num_views"] == 0


# --------------------------------------------------------------------------------------------
# objectron
# --------------------------------------------------------------------------------------------
def _kp(x, y, n=9):
    """(n, 2) projected keypoints all at pixel (x, y): enough to decide which box is nearest."""
    return np.tile([float(x), float(y)], (n, 1))


def test_objectron_matches_nearest_in_2d_not_best_iou():
    # gt0 projects at (100, 100), gt1 at (300, 300); the prediction projects at (290, 290),
    # nearest gt1, with 3D IoU .9 with gt0 but .2 with gt1.
    view = {"gt_categories": ["cup", "cup"], "pred_categories": ["cup"], "pred_scores": [0.5],
            "ious": [[0.9, 0.2]], "gt_2d": np.stack([_kp(100, 100), _kp(300, 300)]),
            "pred_2d": _kp(290, 290)[None]}
    out = evaluate([view], protocol="objectron", thresholds=[0.1, 0.5])
    # objectron: IoU .2, one image with 2 gt. t .1: hit -> (r .5, p 1) -> AP .5; t .5: miss -> 0
    assert out["mAP"]["0.1"] == pytest.approx(0.5, abs=1e-12)
    assert out["mAP"]["0.5"] == 0.0
    # ranked: best box gt0 (IoU .9) -> TP at .5, r .5 p 1 -> AP .5
    assert evaluate([view], thresholds=[0.5])["mAP"]["0.5"] == pytest.approx(0.5, abs=1e-12)


def test_objectron_counts_an_object_matched_twice_once():
    # two predictions both nearest gt0 (IoU .7 each); gt1 far away in 2D and 3D.
    view = {"gt_categories": ["cup", "cup"], "pred_categories": ["cup", "cup"],
            "pred_scores": [0.9, 0.8], "ious": [[0.7, 0.0], [0.7, 0.0]],
            "gt_2d": np.stack([_kp(100, 100), _kp(400, 400)]),
            "pred_2d": np.stack([_kp(101, 100), _kp(99, 100)])}
    # the public rules: 2 hits of 2 predictions, 2 gt -> (r 1, p 1) -> AP 1, although gt1
    # was never found. The toolkit: gt0 is hit once (equal IoUs: the first prediction), the
    # second match is a miss -> (r .5, p .5) -> AP .25, and one duplicate
    out = evaluate([view], "objectron", [0.5])
    assert out["mAP"]["0.5"] == pytest.approx(0.25, abs=1e-12)
    assert out["recall"]["0.5"] == pytest.approx(0.5, abs=1e-12)
    assert out["duplicates"] == 1
    assert objectron_sequence_ap([{"ious": [0.7, 0.7], "num_gt": 2}], [0.5]) == [1.0]
    # ranked: TP then FP (same best box) -> r [.5, .5], p [1, .5] -> AP .5; no duplicates
    ranked = evaluate([view], "ranked", [0.5])
    assert ranked["mAP"]["0.5"] == pytest.approx(0.5, abs=1e-12) and ranked["duplicates"] == 0


def test_objectron_dataset_order_and_view_with_ignored_centre():
    views = [
        # view 0: its only cup gt is marked ignored (centre outside the image or behind the
        # camera; no K / image size to tell otherwise), no prediction: the view does not take
        # part in the cup sequence (docs/EVALUATION.md, objectron rule 1)
        {"gt_categories": ["cup"], "gt_ignore": [True], "pred_categories": [],
         "pred_scores": [], "ious": np.zeros((0, 1))},
        # view 1: only a book (no cup at all): adds nothing to the cup sequence
        {"gt_categories": ["book"], "pred_categories": ["book"], "pred_scores": [0.3],
         "ious": [[0.95]], "gt_2d": _kp(5, 5)[None], "pred_2d": _kp(6, 6)[None]},
        # view 2: one cup gt and one prediction with IoU .7
        {"gt_categories": ["cup"], "pred_categories": ["cup"], "pred_scores": [0.9],
         "ious": [[0.7]], "gt_2d": _kp(10, 10)[None], "pred_2d": _kp(11, 10)[None]},
    ]
    out = evaluate(views, "objectron", [0.5, 0.8])
    # cup sequence: [{ious [.7], gt 1}] -> t .5: (1, 1) -> AP 1; t .8: 0. book: one hit of
    # one -> 1 at both (.95 >= .8)
    cup = objectron_sequence_ap([{"ious": [0.7], "num_gt": 1}], [0.5, 0.8])
    assert cup == pytest.approx([1.0, 0.0], abs=1e-12)
    assert [out["per_class"]["cup"][k] for k in ("0.5", "0.8")] == pytest.approx(cup)
    assert out["per_class"]["book"]["0.8"] == pytest.approx(1.0)
    assert out["per_class_num_gt"]["cup"] == 1 and out["num_gt_ignored"] == 1
    assert out["mAP"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    # ranked on the same views: the ignored gt is not counted -> cup AP 1 at .5
    assert evaluate(views, "ranked", [0.5])["per_class"]["cup"]["0.5"] == pytest.approx(1.0)

    # dataset order, not score order: a miss (IoU .2, score .9) then a hit (IoU .7, score
    # .1): (r 0, p 0), (r .5, p .5) -> AP .25; the other way round (.5, 1), (.5, .5) -> .5
    miss = {"gt_categories": ["cup"], "pred_categories": ["cup"], "pred_scores": [0.9],
            "ious": [[0.2]], "gt_2d": _kp(10, 10)[None], "pred_2d": _kp(11, 10)[None]}
    hit = dict(miss, pred_scores=[0.1], ious=[[0.7]])
    assert evaluate([miss, hit], "objectron", [0.5])["mAP"]["0.5"] == pytest.approx(0.25)
    assert evaluate([hit, miss], "objectron", [0.5])["mAP"]["0.5"] == pytest.approx(0.5)


def test_objectron_needs_projections():
    view = {"gt_categories": ["cup"], "pred_categories": ["cup"], "ious": [[0.7]]}
    with pytest.raises(EvaluationError, match="gt_2d"):
        evaluate([view], "objectron")


def _c8(x, y):
    """(8, 2) projected corners all at pixel (x, y)."""
    return np.tile([float(x), float(y)], (8, 1))


def test_objectron_nearest_box_is_frobenius_norm_of_the_8_corners():
    # Rule 2. Prediction: its 8 corners at (0, 0). Box A: the same but corner 4 at (8, 0):
    # Frobenius norm 8 px (mean corner distance 8 / 8 = 1). Box B: all 8 corners at
    # (1.414, 1.414), each 1.414 * sqrt(2) = 1.99970 px away: Frobenius sqrt(8) * 1.99970
    # = 5.6560 px < 8 (mean 1.99970 > 1). IoU .9 with A, .2 with B.
    pred = _c8(0, 0)
    box_a = _c8(0, 0)
    box_a[3] = (8.0, 0.0)
    box_b = _c8(1.414, 1.414)
    view = {"gt_categories": ["cup", "cup"], "pred_categories": ["cup"], "ious": [[0.9, 0.2]],
            "gt_2d": np.stack([box_a, box_b]), "pred_2d": pred[None]}
    out = evaluate([view], "objectron", [0.1, 0.5])
    # matched B (IoU .2), one view with 2 instances: t .1 hit -> (r .5, p 1) -> AP .5;
    # t .5 miss -> AP 0 (matching A would give .5 at .5)
    assert out["mAP"]["0.5"] == 0.0
    assert out["mAP"]["0.1"] == pytest.approx(0.5, abs=1e-12)

    # the centre keypoint is left out: with 9 keypoints, centres pred (0, 0), A (0, 0),
    # B (10, 0). Counting the centre, B would be sqrt(32 + 100) = 11.49 px away and A 8 px
    # (A matched, AP .5 at .5); on the 8 corners B is still nearest -> AP 0 at .5.
    view9 = dict(view, gt_2d=np.stack([np.vstack([[0.0, 0.0], box_a]),
                                       np.vstack([[10.0, 0.0], box_b])]),
                 pred_2d=np.vstack([[0.0, 0.0], pred])[None])
    assert evaluate([view9], "objectron", [0.5])["mAP"]["0.5"] == 0.0
    # ties go to the first box: two boxes at the same 2D place, IoU .2 with the first
    tie = dict(view, gt_2d=np.stack([box_b, box_b]), ious=[[0.2, 0.9]])
    assert evaluate([tie], "objectron", [0.5])["mAP"]["0.5"] == 0.0


@pytest.mark.parametrize("first", ["no gt", "book gt only", "cup gt visibility 0.1"])
def test_objectron_view_without_taking_part_gt_adds_nothing(first):
    # Rule 1. View 0 has two cup predictions (IoU .2 with whatever cup box there is, a miss
    # at .5) and no taking-part cup gt: none at all, only a book, or a cup box whose
    # visibility .1 is not > .1. View 1: one cup gt, one prediction with IoU .7.
    views = {
        "no gt": {"gt_categories": [], "pred_categories": ["cup", "cup"],
                  "ious": np.zeros((2, 0))},
        "book gt only": {"gt_categories": ["book"], "pred_categories": ["cup", "cup"],
                         "ious": np.zeros((2, 1)), "gt_2d": _kp(5, 5)[None],
                         "pred_2d": np.stack([_kp(6, 6), _kp(7, 7)])},
        "cup gt visibility 0.1": {"gt_categories": ["cup"], "gt_visibility": [0.1],
                                  "pred_categories": ["cup", "cup"], "ious": [[0.2], [0.2]],
                                  "gt_2d": _kp(5, 5)[None],
                                  "pred_2d": np.stack([_kp(6, 6), _kp(7, 7)])},
    }
    seq = [views[first],
           {"gt_categories": ["cup"], "pred_categories": ["cup"], "ious": [[0.7]],
            "gt_2d": _kp(10, 10)[None], "pred_2d": _kp(11, 10)[None]}]
    out = evaluate(seq, "objectron", [0.5], classes=["cup"])
    # only view 1 counts: (r 1, p 1) -> AP 1, recall 1, 1 instance. (Counting view 0's two
    # misses: (0, 0), (r 1, p 1/3) or (r .5, p 1/3) -> AP 1/3 or 1/6.)
    assert out["mAP"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    assert out["recall"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    assert out["num_gt"] == 1
    assert out["num_gt_ignored"] == (1 if first == "cup gt visibility 0.1" else 0)
    assert out["num_predictions"] == 3  # every prediction of the class, counted or not


_K512 = np.array([[512.0, 0.0, 320.0], [0.0, 512.0, 240.0], [0.0, 0.0, 1.0]])


def _centre_view(centre, **extra):
    """One cup gt: the unit cube (9 keypoints) at ``centre``, no prediction, K = _K512,
    640 x 480 image."""
    return dict({"gt_corners": _box(centre)[None], "gt_categories": ["cup"],
                 "pred_corners": np.zeros((0, 8, 3)), "pred_categories": [],
                 "K": _K512, "height": 480, "width": 640}, **extra)


@pytest.mark.parametrize("centre", [
    (1.4, 0.0, 2.0),  # u = 512 * .7 + 320 = 678.4 > 640 (its corners nearest the camera
    #                   project inside: u = 512 * .9 / 2.5 + 320 = 504.3)
    (-1.25, 0.0, 2.0),  # u = -320 + 320 = 0 exactly: on the border, not strictly inside
    (0.0, 0.0, -3.0),  # behind the camera (it would project to (320, 240))
    None,  # no geometry: the record's gt_ignore mask says the centre is outside
])
def test_objectron_view_whose_gt_centre_is_outside_adds_nothing(centre):
    # Rule 1. View 0: one cup gt whose centre is not strictly inside the image / in front of
    # the camera, no prediction. View 1: one cup gt at (0, 0, 3) (centre (320, 240)) and one
    # prediction with IoU .7 -> only view 1 counts: AP 1 at .5. (Counting view 0: two
    # instances, (r .5, p 1) -> .5.)
    if centre is None:
        first = {"gt_categories": ["cup"], "gt_ignore": [True], "pred_categories": [],
                 "ious": np.zeros((0, 1))}
    else:
        first = _centre_view(centre)
    second = _centre_view((0.0, 0.0, 3.0), pred_corners=_box((0.1, 0.0, 3.0))[None],
                          pred_categories=["cup"], ious=[[0.7]])
    out = evaluate([first, second], "objectron", [0.5])
    assert out["mAP"]["0.5"] == pytest.approx(1.0, abs=1e-12)
    assert out["num_gt"] == 1 and out["num_gt_ignored"] == 1
    # control: centre at u = 1 (x = -319 * 2 / 512 = -1.24609375) is inside -> AP .5
    inside = _centre_view((-1.24609375, 0.0, 2.0))
    assert evaluate([inside, second], "objectron", [0.5])["mAP"]["0.5"] == pytest.approx(0.5)


def test_objectron_matched_box_with_low_visibility_is_a_miss():
    # Rule 2. gt0 at (100, 100), visibility .9 (the view takes part); gt1 at (300, 300),
    # visibility .05. The prediction, at (301, 300), matches gt1, IoU .8 with it.
    view = {"gt_categories": ["cup", "cup"], "gt_visibility": [0.9, 0.05],
            "pred_categories": ["cup"], "ious": [[0.0, 0.8]],
            "gt_2d": np.stack([_kp(100, 100), _kp(300, 300)]), "pred_2d": _kp(301, 300)[None]}
    # visibility .05 < .1: a miss at every threshold -> AP 0, 2 instances
    out = evaluate([view], "objectron", [0.1, 0.5])
    assert out["mAP"]["0.1"] == 0.0 and out["mAP"]["0.5"] == 0.0 and out["num_gt"] == 2
    # visibility exactly .1 is not < .1: IoU .8 counts -> hit -> (r .5, p 1) -> AP .5
    view["gt_visibility"] = [0.9, 0.1]
    assert evaluate([view], "objectron", [0.5])["mAP"]["0.5"] == pytest.approx(0.5, abs=1e-12)


def test_objectron_instances_are_every_box_of_a_taking_part_view():
    # Rule 4. View 0 takes part (gt0 visible, centre inside); gt1 (visibility 0) and gt2
    # (gt_ignore: centre outside) do not qualify but are still instances: 3. One prediction
    # nearest gt0, IoU .9. View 1 does not take part (its only gt has visibility .05): its
    # prediction (IoU .95) adds nothing.
    views = [
        {"gt_categories": ["cup"] * 3, "gt_visibility": [0.9, 0.0, 1.0],
         "gt_ignore": [False, False, True], "pred_categories": ["cup"],
         "ious": [[0.9, 0.0, 0.0]],
         "gt_2d": np.stack([_kp(100, 100), _kp(300, 300), _kp(500, 500)]),
         "pred_2d": _kp(101, 100)[None]},
        {"gt_categories": ["cup"], "gt_visibility": [0.05], "pred_categories": ["cup"],
         "ious": [[0.95]], "gt_2d": _kp(10, 10)[None], "pred_2d": _kp(11, 10)[None]},
    ]
    out = evaluate(views, "objectron", [0.5])
    # one hit of 3 instances: (r 1/3, p 1) -> AP 1/3, recall 1/3 (counting only the
    # qualifying box would give 1; counting view 1 too: .25, .5 -> .5)
    assert out["mAP"]["0.5"] == pytest.approx(1 / 3, abs=1e-12)
    assert out["recall"]["0.5"] == pytest.approx(1 / 3, abs=1e-12)
    assert out["num_gt"] == 3 and out["num_gt_ignored"] == 1


# --------------------------------------------------------------------------------------------
# input errors
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad, match", [
    ({"gt_categories": ["cup"], "pred_categories": ["cup"], "ious": [[0.5]]}, "pred_scores"),
    ({"gt_categories": ["cup"], "pred_categories": ["cup"], "pred_scores": [np.nan],
      "ious": [[0.5]]}, "finite"),
    ({"gt_categories": ["cup"], "pred_categories": ["cup"], "pred_scores": [0.5, 0.4],
      "ious": [[0.5]]}, "scores"),
    ({"gt_categories": ["cup"], "gt_ignore": [True, False], "pred_categories": [],
      "pred_scores": [], "ious": np.zeros((0, 1))}, "gt_ignore"),
    ({"gt_corners": np.zeros((1, 7, 3)), "gt_categories": ["cup"]}, r"8\|9"),
    ({"gt_corners": np.zeros((1, 8, 3)), "gt_categories": ["cup"], "pred_categories": ["cup"],
      "pred_corners": np.zeros((1, 8, 3)), "pred_scores": [0.5], "ious": [[0.5, 0.1]]},
     "ious has shape"),
])
def test_evaluate_rejects_bad_views(bad, match):
    with pytest.raises(EvaluationError, match=match):
        evaluate([bad], thresholds=[0.5])


def test_evaluate_computed_thresholds_equal_the_literals():
    # np.arange gives 0.30000000000000004 for the third threshold; evaluate rounds it to the
    # double 0.3, so an IoU of exactly 0.3 passes at ">= 0.3" (AP 1) and fails at "> 0.3"
    view = {"gt_categories": ["cup"], "pred_categories": ["cup"], "pred_scores": [0.5],
            "ious": [[0.3]]}
    thr = np.arange(0.1, 0.95, 0.1)
    assert thr[2] != 0.3
    out = evaluate([view], thresholds=thr)
    assert list(out["mAP"]) == RANKED_KEYS
    assert out["mAP"]["0.3"] == 1.0 and out["mAP"]["0.4"] == 0.0
    assert evaluate([view], "nerfloc-paper", thr)["mAP"]["0.3"] == 0.0


def test_evaluate_rejects_bad_thresholds():
    with pytest.raises(EvaluationError):
        evaluate([], thresholds=[0.0])
    with pytest.raises(EvaluationError):
        evaluate([], thresholds=[0.5, 0.5])
    with pytest.raises(EvaluationError):
        evaluate([], protocol="voc")


# --------------------------------------------------------------------------------------------
# end to end on real boxes (exact IoU from the geometry module)
# --------------------------------------------------------------------------------------------
_SIGNS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2 - 1


def _box(centre, size=(1.0, 1.0, 1.0), yaw=0.0, centre_point=True):
    """Objectron keypoints (9, 3) (or the 8 corners) of a box turned by ``yaw`` about +y."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    corners = (0.5 * _SIGNS * np.asarray(size)) @ rot.T + np.asarray(centre, float)
    return np.vstack([np.asarray(centre, float)[None], corners]) if centre_point else corners


@pytest.fixture
def iou_module():
    from nerflocbench.geometry import iou
    return iou


def _real_views():
    # view 0: gt A = unit cube at (0, 0, 3). Predictions (8 corners only): A itself turned by
    # 90 degrees about y (the same solid: IoU 1), score .9; A moved .5 along x, score .8:
    # overlap .5 x 1 x 1, union 1.5 -> IoU 1/3 (a duplicate of A: FP at every threshold).
    # view 1: gt B = unit cube at (0, 0, 4); gt C = unit cube behind the camera (z -3),
    # ignored. Predictions: B moved .2 along x, score .95 -> IoU .8 / 1.2 = 2/3; C itself,
    # score .99 -> best box C, ignored -> dropped.
    return [
        {"gt_corners": np.stack([_box((0, 0, 3))]), "gt_categories": ["cup"],
         "pred_corners": np.stack([_box((0, 0, 3), yaw=np.pi / 2, centre_point=False),
                                   _box((0.5, 0, 3), centre_point=False)]),
         "pred_categories": ["cup", "cup"], "pred_scores": [0.9, 0.8]},
        {"gt_corners": np.stack([_box((0, 0, 4)), _box((0, 0, -3))]),
         "gt_categories": ["cup", "cup"], "gt_ignore": [False, True],
         "pred_corners": np.stack([_box((0.2, 0, 4), centre_point=False),
                                   _box((0, 0, -3), centre_point=False)]),
         "pred_categories": ["cup", "cup"], "pred_scores": [0.95, 0.99]},
    ]


def test_end_to_end_real_boxes(iou_module):
    m = iou_module.iou_3d_matrix(np.stack([_box((0, 0, 3))]),
                                 np.stack([_box((0.5, 0, 3)), _box((0.2, 0, 3))]))
    assert np.asarray(m) == pytest.approx(np.array([[1 / 3, 2 / 3]]), abs=1e-6)

    out = evaluate(_real_views())
    # walk (C's prediction dropped): .95 (B, 2/3), .9 (A, 1), .8 (A again, 1/3), num_gt 2
    # t .1 .. .6: TP TP FP -> r [.5, 1, 1], p [1, 1, 2/3] -> AP 1, recall 1
    # t .7 .. .9: FP TP FP -> r [0, .5, .5], p [0, .5, 1/3] -> envelope .5 up to r .5
    #   -> AP .5 * .5 = .25, recall .5
    # Average = (6 * 1 + 3 * .25) / 9 = .75
    assert [out["mAP"][k] for k in RANKED_KEYS] == pytest.approx([1] * 6 + [0.25] * 3, abs=1e-9)
    assert out["average"] == pytest.approx(0.75, abs=1e-9)
    assert [out["recall"][k] for k in RANKED_KEYS] == pytest.approx([1] * 6 + [0.5] * 3,
                                                                     abs=1e-12)
    assert out["num_gt"] == 2 and out["num_gt_ignored"] == 1 and out["num_predictions"] == 4

    paper = evaluate(_real_views(), protocol="nerfloc-paper")
    # 2/3 > .6 still; the same seven 1s (.1 .2 .25 .3 .4 .5 .6) and three .25s -> .775
    assert paper["average"] == pytest.approx((7 + 0.75) / 10, abs=1e-9)

    # objectron with intrinsics (predictions projected as 8 corners, gt as 9 keypoints: the
    # 8 corners are compared). Without the duplicate and without C (behind the camera):
    # sequence [{ious [1], gt 1}, {ious [2/3], gt 1}]: t <= .6 -> (.5, 1), (1, 1) -> AP 1;
    # t >= .7 -> (.5, 1), (.5, .5) -> AP .5. Average (6 + 3 * .5) / 9
    views = _real_views()
    views[0].update(pred_corners=views[0]["pred_corners"][:1], pred_categories=["cup"],
                    pred_scores=[0.9])
    views[1].update(gt_corners=views[1]["gt_corners"][:1], gt_categories=["cup"],
                    gt_ignore=[False], pred_corners=views[1]["pred_corners"][:1],
                    pred_categories=["cup"], pred_scores=[0.95])
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    for v in views:
        v["K"] = k
    obj = evaluate(views, protocol="objectron")
    assert [obj["mAP"][k] for k in RANKED_KEYS] == pytest.approx([1] * 6 + [0.5] * 3, abs=1e-9)
    assert obj["average"] == pytest.approx(7.5 / 9, abs=1e-9)


def _random_views(seed, n_views=6):
    """Small random scenes: unit-ish boxes near each other, two classes, some ignored."""
    rng = np.random.default_rng(seed)
    views = []
    for _ in range(n_views):
        g, p = int(rng.integers(0, 4)), int(rng.integers(0, 6))
        gt = [_box(rng.uniform(-0.6, 0.6, 3) + [0, 0, 3], rng.uniform(0.3, 0.8, 3),
                   rng.uniform(-np.pi, np.pi)) for _ in range(g)]
        pred = [_box(rng.uniform(-0.6, 0.6, 3) + [0, 0, 3], rng.uniform(0.3, 0.8, 3),
                     rng.uniform(-np.pi, np.pi)) for _ in range(p)]
        views.append({"gt_corners": np.array(gt).reshape(g, 9, 3),
                      "gt_categories": list(rng.choice(["cup", "shoe"], g)),
                      "gt_ignore": rng.uniform(size=g) < 0.2,
                      "pred_corners": np.array(pred).reshape(p, 9, 3),
                      "pred_categories": list(rng.choice(["cup", "shoe"], p)),
                      "pred_scores": np.round(rng.uniform(size=p), 2)})
    return views


@pytest.mark.parametrize("seed", [0, 1])
def test_computed_ious_agree_with_full_matrices(iou_module, seed):
    # evaluate computes only same-class pairs whose bounding spheres overlap, in one batch;
    # giving it the full iou_3d_matrix of every view instead must change nothing.
    views = _random_views(seed)
    given = [dict(v, ious=np.asarray(iou_module.iou_3d_matrix(v["pred_corners"],
                                                             v["gt_corners"])))
             if len(v["pred_corners"]) and len(v["gt_corners"]) else v for v in views]
    thr = [0.05, 0.1, 0.2, 0.3]
    ref = evaluate(given, thresholds=thr)
    assert ref["num_gt"] > 0
    got = evaluate(views, thresholds=thr)
    assert any(v for v in ref["mAP"].values())  # some overlap: the comparison means something
    for key in ("mAP", "recall"):
        assert got[key] == pytest.approx(ref[key], abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_ious_is_the_one_pairing(iou_module, seed):
    # evaluate's IoUs are pair_ious's (restricting the classes only leaves other pairs at 0),
    # and same-class pairs whose spheres meet are the exact IoU of iou_3d_matrix
    from nerflocbench.evaluation.ious import pair_ious
    from nerflocbench.evaluation.protocols import _fill_ious, _parse_view

    views = _random_views(seed)
    full = pair_ious(views)
    only_cup = pair_ious(views, classes=["cup"])
    checked = 0
    for v, m, c in zip(views, full, only_cup):
        assert m.shape == (len(v["pred_categories"]), len(v["gt_categories"]))
        if not m.size:
            continue
        same = np.asarray(v["pred_categories"])[:, None] == np.asarray(v["gt_categories"])[None]
        exact = np.asarray(iou_module.iou_3d_matrix(v["pred_corners"], v["gt_corners"]))
        np.testing.assert_allclose(m, np.where(same, exact, 0.0), atol=1e-9)
        cup = same & (np.asarray(v["gt_categories"]) == "cup")[None]
        assert not c[~cup].any()
        np.testing.assert_allclose(c, np.where(cup, m, 0.0), rtol=0, atol=1e-12)  # other batch
        checked += int((m > 0).sum())
    assert checked > 0                               # some overlap: the comparison means something
    parsed = [_parse_view(v, i, get_protocol("ranked")) for i, v in enumerate(views)]
    _fill_ious(parsed, ["cup", "shoe"])
    for p, m in zip(parsed, full):
        np.testing.assert_array_equal(p.ious, m)


@pytest.mark.parametrize("protocol", PROTOCOL_NAMES)
def test_evaluate_is_its_three_phases(iou_module, protocol):
    from nerflocbench.evaluation import accumulate, compute_ap, evaluate_matches, summarise

    views = _random_views(3, n_views=10)
    k = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    for v in views:
        v.update(K=k, height=240, width=320)
    ev = evaluate_matches(views, protocol)
    assert ev.protocol == protocol and ev.num_views == 10 and list(ev.matches) == ["cup", "shoe"]
    acc = accumulate(ev)
    out = summarise(acc)
    assert out == evaluate(views, protocol)
    assert any(v for v in out["mAP"].values())        # not all zero: the check means something
    for cls, curve in acc.curves.items():
        m = ev.matches[cls]
        n_thr = len(ev.thresholds)
        assert m.tp.shape == (m.step_predictions.size, n_thr)
        assert curve.recall.shape == curve.precision.shape == (n_thr, m.tp.shape[0])
        assert curve.num_gt == out["per_class_num_gt"][cls]
        for j, key in enumerate(threshold_key(t) for t in ev.thresholds):
            assert compute_ap(curve.recall[j], curve.precision[j]) == out["per_class"][cls][key]
    # the PR curves the reports draw are these arrays, for the classes in the mean
    curves = acc.pr_curves()
    assert set(curves) == set(out["classes_in_mean"])
    for cls, per_t in curves.items():
        assert list(per_t) == list(out["mAP"])
        j = list(ev.thresholds).index(0.5)
        np.testing.assert_array_equal(per_t["0.5"][0], acc.curves[cls].recall[j])
        np.testing.assert_array_equal(per_t["0.5"][1], acc.curves[cls].precision[j])


def test_the_command_line_offers_the_protocols_by_their_one_list():
    import click

    from nerflocbench.cli import main
    for command in ("score", "ablate"):
        params = {p.name: p for p in main.commands[command].params}
        choice = params["protocol"].type
        assert isinstance(choice, click.Choice)
        assert tuple(choice.choices) == PROTOCOL_NAMES, command
        assert choice.convert("objectron", params["protocol"], None) == "objectron"
        with pytest.raises(click.BadParameter, match="nerfloc-paper"):
            choice.convert("cocoeval", params["protocol"], None)
