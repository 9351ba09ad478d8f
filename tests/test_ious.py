"""pair_ious's symmetric pairs (issue 29, 9c): the symmetry axis is the capture's up (a
record's ``up``) or the gt box's labelled +y, never the prediction's own labels."""

from __future__ import annotations

import itertools
import math

import numpy as np

from nerflocbench.evaluation.ious import pair_ious
from nerflocbench.geometry import corners_from_box, iou_3d

_SIGNS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2 - 1


def rot(axis, angle):
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def relabellings():
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((-1, 1), repeat=3):
            q = np.zeros((3, 3))
            q[range(3), perm] = signs
            if np.linalg.det(q) > 0:
                out.append(q)
    return out


def relabel(keypoints9, q):
    """The same box (9, 3) with its axes named by ``q`` (centre kept first)."""
    index = (((_SIGNS @ q) > 0) * [4, 2, 1]).sum(1) + 1
    return keypoints9[np.r_[0, index]]


def _view(pred, gt, category="cup", up=None):
    r = {"pred_corners": np.stack(pred), "gt_corners": np.stack(gt),
         "pred_categories": [category] * len(pred), "gt_categories": [category] * len(gt),
         "pred_scores": [0.9] * len(pred)}
    if up is not None:
        r["up"] = up
    return r


def _boxes():
    r = rot([0.2, 1, -0.1], 0.3)
    up = r @ [0, 1, 0]
    gt = corners_from_box(r, np.array([0.0, 0.1, 1.5]), np.array([0.08, 0.12, 0.08]))
    pred = corners_from_box(rot(up, 2 * math.pi * 31 / 100) @ r,
                            np.array([0.003, 0.1, 1.5]), np.array([0.08, 0.12, 0.085]))
    return gt, pred, up


def test_relabelled_predictions_score_the_same_symmetric_iou():
    gt, pred, _ = _boxes()
    base = pair_ious([_view([pred], [gt])], ["cup"])[0]
    assert base[0, 0] > iou_3d(pred, gt) + 0.05
    views = [_view([relabel(pred, q)], [gt]) for q in relabellings()]
    got = np.array([m[0, 0] for m in pair_ious(views, ["cup"])])
    assert np.abs(got - base[0, 0]).max() < 1e-12       # far off with the prediction's +y
    assert (got == base[0, 0]).all()                    # bit for bit
    # plain IoUs (no symmetric class) do not turn anything
    plain = pair_ious([_view([pred], [gt])])[0]
    assert plain[0, 0] == iou_3d(pred, gt)


def test_a_records_up_is_the_symmetry_axis():
    gt, pred, up = _boxes()
    sideways = relabel(gt, relabellings()[5])          # the gt's labelled +y is not up
    with_up = pair_ious([_view([pred], [sideways], up=up)], ["cup"])[0][0, 0]
    without = pair_ious([_view([pred], [sideways])], ["cup"])[0][0, 0]
    assert with_up > 0.9 > without
    # records with and without up in one batch: each keeps its own rule
    both = pair_ious([_view([pred], [sideways], up=up), _view([pred], [sideways])], ["cup"])
    assert both[0][0, 0] == with_up and both[1][0, 0] == without
    # classes that are not symmetric ignore up
    assert (pair_ious([_view([pred], [sideways], "laptop", up=up)], ["cup"])[0][0, 0]
            == iou_3d(pred, sideways))
