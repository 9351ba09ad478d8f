"""Differentiable aligned 3D GIoU, Hungarian matcher, set criterion, box head geometry."""

import itertools
import math

import numpy as np
import pytest
import torch

from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
from nerflocbench.geometry.iou import iou_3d
from nerflocbench.model.heads import BoxHead, rotation_6d
from nerflocbench.geometry.giou import aligned_iou_giou, pairwise_giou
from nerflocbench.detection.losses import SetCriterion
from nerflocbench.detection.matcher import cost_matrix, hungarian_match

torch.set_num_threads(1)


def rot(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    r = torch.eye(3, dtype=torch.float64)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def box(r, centre, size):
    return torch.as_tensor(corners_from_box(r, torch.tensor(centre, dtype=torch.float64),
                                            torch.tensor(size, dtype=torch.float64)))[1:]


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.1])
def test_equals_exact_iou_for_same_orientation(angle):
    r = rot(1, angle) @ rot(2, 0.2)
    g = box(r, [0.0, 0.0, 2.0], [0.6, 0.4, 0.5])
    for centre, size in [([0.1, 0.05, 2.1], [0.5, 0.5, 0.4]), ([0.0, 0.0, 2.0], [0.6, 0.4, 0.5]),
                         ([0.3, -0.1, 1.8], [0.2, 0.3, 0.9])]:
        p = box(r, centre, size)
        iou, giou = aligned_iou_giou(p, g)
        exact = float(iou_3d(p.numpy(), g.numpy()))
        assert float(iou) == pytest.approx(exact, abs=1e-7)
        assert float(giou) <= float(iou) + 1e-12
    # a permutation of the predicted box's corners (same box) changes nothing
    p = box(r, [0.1, 0.05, 2.1], [0.5, 0.5, 0.4])
    perm = torch.tensor([7, 6, 5, 4, 3, 2, 1, 0])
    assert torch.allclose(aligned_iou_giou(p[perm], g)[0], aligned_iou_giou(p, g)[0])


def test_rotated_prediction_is_penalised():
    g = box(torch.eye(3, dtype=torch.float64), [0.0, 0.0, 2.0], [0.6, 0.4, 0.5])
    same = aligned_iou_giou(g, g)
    assert float(same[0]) == pytest.approx(1.0) and float(same[1]) == pytest.approx(1.0)
    turned = box(rot(1, 0.5), [0.0, 0.0, 2.0], [0.6, 0.4, 0.5])
    iou, _ = aligned_iou_giou(turned, g)
    exact = float(iou_3d(turned.numpy(), g.numpy()))
    assert 0.0 < float(iou) < 1.0 and 0.0 < exact < 1.0
    far = box(torch.eye(3, dtype=torch.float64), [3.0, 0.0, 2.0], [0.6, 0.4, 0.5])
    iou, giou = aligned_iou_giou(far, g)
    assert float(iou) == 0.0 and float(giou) < -0.5


def test_gradcheck_float64():
    gen = torch.Generator().manual_seed(0)
    g = box(rot(1, 0.3) @ rot(0, 0.2), [0.05, 0.0, 0.1], [0.6, 0.4, 0.5])
    for trial in range(3):
        pred = (g + 0.08 * torch.randn(8, 3, generator=gen, dtype=torch.float64))
        pred.requires_grad_(True)
        gt = g.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda p, q: aligned_iou_giou(p, q)[1], (pred, gt),
                                        eps=1e-6, atol=1e-5)
        assert torch.autograd.gradcheck(lambda p, q: aligned_iou_giou(p, q)[0], (pred, gt),
                                        eps=1e-6, atol=1e-5)
    # disjoint boxes: the IoU is flat but GIoU still pulls them together
    pred = (g + torch.tensor([1.5, 0.0, 0.0], dtype=torch.float64)).requires_grad_(True)
    aligned_iou_giou(pred, g)[1].backward()
    assert pred.grad[:, 0].sum() < 0  # moving -x (towards gt) raises GIoU


def test_pairwise_shape():
    g = torch.stack([box(torch.eye(3, dtype=torch.float64), [i, 0, 2], [0.5] * 3)
                     for i in range(3)])
    p = torch.stack([box(torch.eye(3, dtype=torch.float64), [i, 0, 2], [0.5] * 3)
                     for i in range(5)])
    m = pairwise_giou(p, g)
    assert m.shape == (5, 3)
    assert torch.allclose(torch.diagonal(m[:3]), torch.ones(3, dtype=torch.float64))


def test_hungarian_finds_the_optimum():
    rng = torch.Generator().manual_seed(1)
    j, n_gt = 5, 3
    logits = torch.randn(1, j, 10, generator=rng)
    corners = torch.randn(1, j, 8, 3, generator=rng)
    labels = torch.tensor([2, 0, 7])
    gt = torch.randn(n_gt, 8, 3, generator=rng)
    (pi, gi), = hungarian_match(logits, corners, [{"labels": labels, "corners": gt}])
    cost = cost_matrix(logits[0], corners[0], labels, gt)
    best = min(sum(float(cost[perm[g], g]) for g in range(n_gt))
               for perm in itertools.permutations(range(j), n_gt))
    assert float(cost[pi, gi].sum()) == pytest.approx(best, rel=1e-6)
    assert sorted(gi.tolist()) == [0, 1, 2] and len(set(pi.tolist())) == 3


def test_matcher_recovers_permuted_copies():
    gt = torch.stack([box(torch.eye(3, dtype=torch.float64), [i * 0.7, 0, 0], [0.4] * 3)
                      for i in range(3)]).float()
    corners = torch.zeros(1, 6, 8, 3)
    corners[0, [4, 1, 3]] = gt  # query 4 -> gt 0, query 1 -> gt 1, query 3 -> gt 2
    corners[0, [0, 2, 5]] = gt[0] + 5.0
    logits = torch.zeros(1, 6, 10)
    (pi, gi), = hungarian_match(logits, corners, [{"labels": torch.tensor([1, 2, 3]),
                                                   "corners": gt}])
    assert dict(zip(pi.tolist(), gi.tolist())) == {1: 1, 3: 2, 4: 0}


def test_criterion_terms():
    gt = box(torch.eye(3, dtype=torch.float64), [0.0, 0.0, 0.0], [0.4, 0.3, 0.5]).float()
    corners = torch.zeros(1, 4, 8, 3)
    corners[0, 2] = gt
    corners[0, [0, 1, 3]] = gt + 3.0
    logits = torch.zeros(1, 4, 10)
    logits[0, 2, 5] = 20.0           # query 2: class 5, confident
    logits[0, [0, 1, 3], 9] = 20.0   # the others: no object
    crit = SetCriterion(no_object_weight=0.1)
    out = crit({"logits": logits, "corners": corners},
               [{"labels": torch.tensor([5]), "corners": gt[None]}])
    assert out["num_boxes"] == 1
    assert float(out["loss_l1"]) == pytest.approx(0.0, abs=1e-6)
    assert float(out["loss_iou"]) == pytest.approx(0.0, abs=1e-5)
    assert float(out["loss_ce"]) < 1e-6
    # a wrong class on the matched query costs; the no-object weight scales the empty ones
    logits2 = logits.clone()
    logits2[0, [0, 1, 3], 9] = 0.0
    logits2[0, [0, 1, 3], 4] = 3.0
    l_a = SetCriterion(no_object_weight=0.1)({"logits": logits2, "corners": corners},
                                            [{"labels": torch.tensor([5]), "corners": gt[None]}])
    l_b = SetCriterion(no_object_weight=1.0)({"logits": logits2, "corners": corners},
                                            [{"labels": torch.tensor([5]), "corners": gt[None]}])
    ce_empty = float(torch.nn.functional.cross_entropy(logits2[0, 0:1], torch.tensor([9])))
    want_a = 3 * 0.1 * ce_empty / (1 + 3 * 0.1)
    assert float(l_a["loss_ce"]) == pytest.approx(want_a, rel=1e-4)
    assert float(l_b["loss_ce"]) == pytest.approx(3 * ce_empty / 4, rel=1e-4)


def test_iou_class_target_asks_the_class_probability_for_the_boxs_iou():
    """IoU-aware class targets: a perfect box costs what the one-hot term costs (IoU 1), and a
    box of IoU q is cheapest when p(class) = q and p(no object) = 1 - q (the gradient on its
    logits vanishes there), where the one-hot term still pushes p(class) to 1."""
    gt = box(torch.eye(3, dtype=torch.float64), [0.0, 0.0, 0.0], [0.4, 0.3, 0.5]).float()
    corners = torch.zeros(1, 4, 8, 3)
    corners[0, 2] = gt
    corners[0, [0, 1, 3]] = gt + 3.0
    logits = torch.randn(1, 4, 10, generator=torch.Generator().manual_seed(0))
    target = [{"labels": torch.tensor([5]), "corners": gt[None]}]
    one_hot = SetCriterion(no_object_weight=0.1)({"logits": logits, "corners": corners}, target)
    aware = SetCriterion(no_object_weight=0.1, iou_class_target=True)(
        {"logits": logits, "corners": corners}, target)
    assert float(aware["loss_ce"]) == pytest.approx(float(one_hot["loss_ce"]), rel=1e-5)
    shifted = corners.clone()
    shifted[0, 2] = gt + torch.tensor([0.1, 0.0, 0.0])            # IoU 0.6
    q = float(aligned_iou_giou(shifted[0, 2], gt)[0])
    assert q == pytest.approx(0.3 / 0.5, rel=1e-4)
    lg = torch.full((1, 4, 10), -30.0)
    lg[0, [0, 1, 3], 9] = 0.0
    lg[0, 2, 5], lg[0, 2, 9] = math.log(q), math.log(1 - q)        # p = (q, 1 - q)
    for iou_target, flat in ((True, True), (False, False)):
        x = lg.clone().requires_grad_(True)
        SetCriterion(iou_class_target=iou_target)(
            {"logits": x, "corners": shifted}, target)["loss"].backward()
        assert (float(x.grad[0, 2].abs().max()) < 1e-6) == flat


def test_criterion_no_targets_keeps_graph():
    corners = torch.randn(2, 3, 8, 3, requires_grad=True)
    logits = torch.randn(2, 3, 10, requires_grad=True)
    empty = {"labels": torch.zeros(0, dtype=torch.long), "corners": torch.zeros(0, 8, 3)}
    out = SetCriterion()({"logits": logits, "corners": corners}, [empty, empty])
    out["loss"].backward()
    assert corners.grad is not None and logits.grad is not None


def test_rotation_6d_and_box_head_give_true_boxes():
    x = torch.randn(50, 6, dtype=torch.float64)
    r = rotation_6d(x)
    assert torch.allclose(r.transpose(-1, -2) @ r, torch.eye(3, dtype=torch.float64).expand(50, 3, 3),
                          atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(50, dtype=torch.float64))
    head = BoxHead(16).double()
    corners = head(torch.randn(2, 7, 16, dtype=torch.float64))
    assert corners.shape == (2, 7, 8, 3)
    refit = np.asarray(corners_from_box(*box_from_corners(corners.detach().numpy())))[..., 1:, :]
    np.testing.assert_allclose(refit, corners.detach().numpy(), atol=1e-8)


# ---------------------------------------------------------------- symmetries (issue: twins)
def _box(rot, centre, size):
    from nerflocbench.geometry.boxes import corners_from_box
    return torch.as_tensor(np.asarray(corners_from_box(rot, centre, size))[1:], dtype=torch.float32)


def _yaw(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_cube_rotation_group():
    from nerflocbench.detection.symmetry import CUBE_PERMS
    assert CUBE_PERMS.shape == (24, 8) and (CUBE_PERMS[0] == np.arange(8)).all()
    assert len({tuple(p) for p in CUBE_PERMS}) == 24
    assert all(sorted(p) == list(range(8)) for p in CUBE_PERMS)


def test_a_box_and_its_180_degree_twin_cost_the_same():
    from nerflocbench.detection.matcher import cost_matrix
    from nerflocbench.detection.symmetry import symmetric_l1, valid_symmetries
    rot, c, s = _yaw(20), np.array([0.1, 0.0, 0.3]), np.array([0.3, 0.2, 0.1])
    box = _box(rot, c, s)
    twin = _box(rot @ _yaw(180), c, s)           # the same points, another corner order
    assert not torch.allclose(box, twin)
    pred = box[None] + 0.01 * torch.randn(1, 8, 3, generator=torch.Generator().manual_seed(0))
    a = symmetric_l1(pred, box[None])[0]
    b = symmetric_l1(pred, twin[None])[0]
    torch.testing.assert_close(a, b)
    logits = torch.zeros(1, 10)
    labels = torch.tensor([0])
    torch.testing.assert_close(cost_matrix(logits, pred, labels, box[None]),
                               cost_matrix(logits, pred, labels, twin[None]))
    crit = SetCriterion(num_classes=9)
    out = {"logits": logits[None].requires_grad_(), "corners": pred[None].requires_grad_()}
    la = crit(out, [{"labels": labels, "corners": box[None]}])
    lb = crit(out, [{"labels": labels, "corners": twin[None]}])
    torch.testing.assert_close(la["loss"], lb["loss"])
    torch.testing.assert_close(la["loss_l1"], lb["loss_l1"])
    # the plain L1 in one order would charge the twin heavily
    assert (pred - twin).abs().mean() > 10 * (pred - box).abs().mean()
    # a generic box has the 4 half-turns only; a square footprint adds quarter turns about y
    assert int(valid_symmetries(box[None]).sum()) == 4
    square = _box(rot, c, np.array([0.2, 0.3, 0.2]))
    assert int(valid_symmetries(square[None]).sum()) == 8
    quarter = _box(rot @ _yaw(90), c, np.array([0.2, 0.3, 0.2]))
    torch.testing.assert_close(symmetric_l1(pred, square[None])[0],
                               symmetric_l1(pred, quarter[None])[0])


def test_the_symmetric_loss_never_rewards_a_shrunk_blend():
    """Half the targets in one order, half in the twin's: the plain L1 is minimised by the
    blend (a shrunk box; L1 ties it with the box), the symmetric one by the box only."""
    from nerflocbench.detection.symmetry import nearest_orders
    rot, c, s = _yaw(0), np.zeros(3), np.array([0.4, 0.2, 0.2])
    box, twin = _box(rot, c, s), _box(rot @ _yaw(180), c, s)
    gts = torch.stack([box, twin])
    blend = 0.5 * (box + twin)
    def sym(p):
        return (p[None].expand(2, -1, -1) - nearest_orders(p[None].expand(2, -1, -1), gts)).abs().mean()
    def plain(p):
        return (p[None] - gts).abs().mean()
    assert plain(blend) <= plain(box) + 1e-7
    assert sym(box) < 1e-7 < sym(blend)


def test_half_turns_are_the_rotations_that_exchange_no_axes():
    from nerflocbench.detection.symmetry import CUBE_AXES, CUBE_PERMS, HALF_TURNS, SIGNS
    keep = [i for i, a in enumerate(CUBE_AXES) if list(a) == [0, 1, 2]]
    assert len(keep) == 4 == len(HALF_TURNS)
    # the corner permutation of each half turn D: corner k sits where D^T s_k was
    from_mats = sorted(tuple(int(np.flatnonzero((SIGNS == s).all(1))[0]) for s in SIGNS @ d)
                       for d in HALF_TURNS)
    assert from_mats == sorted(tuple(CUBE_PERMS[i]) for i in keep)


def test_quarter_turns_let_a_box_be_described_with_its_sides_exchanged():
    """A box turned by 90 degrees about its up axis with its x and z sizes exchanged is the
    same point set (IoU 1): with ``box_orders="quarter_turns"`` the loss charges nothing for
    it, and the Hungarian cost agrees; with the default it is charged as a wrong box."""
    from nerflocbench.geometry.iou import iou_3d
    from nerflocbench.detection.matcher import cost_matrix
    from nerflocbench.detection.symmetry import admissible_orders, symmetric_l1
    rot, c = _yaw(25), np.array([0.1, 0.0, 0.3])
    box = _box(rot, c, np.array([0.3, 0.2, 0.1]))
    turned = _box(rot @ _yaw(90), c, np.array([0.1, 0.2, 0.3]))   # the same eight points
    centre = lambda b: torch.cat([b.mean(0, keepdim=True), b]).double().numpy()
    assert float(iou_3d(centre(box), centre(turned))) == pytest.approx(1.0, abs=1e-6)
    assert not torch.allclose(symmetric_l1(turned[None], box[None])[0], torch.zeros(1, 1))
    assert symmetric_l1(turned[None], box[None], orders="quarter_turns")[0].item() < 1e-6
    assert int(admissible_orders(box[None], "quarter_turns").sum()) == 4 + 2
    logits, labels = torch.zeros(1, 10), torch.tensor([0])
    assert cost_matrix(logits, turned[None], labels, box[None], orders="quarter_turns").item() \
        < cost_matrix(logits, turned[None], labels, box[None]).item() - 0.1
    tgt = [{"labels": labels, "corners": box[None]}]
    out = {"logits": logits[None], "corners": turned[None, None]}
    assert SetCriterion(box_orders="quarter_turns")(out, tgt)["loss_l1"].item() < 1e-6
    assert SetCriterion()(out, tgt)["loss_l1"].item() > 0.05
    # a turn that tilts the box (its y leaves up) is never admissible
    tilted = torch.as_tensor(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), dtype=torch.float32)
    tipped = (box - box.mean(0)) @ tilted.T + box.mean(0)
    assert symmetric_l1(tipped[None], box[None], orders="quarter_turns")[0].item() > 0.01
    with pytest.raises(ValueError):
        admissible_orders(box[None], "any")


def test_rotations_let_an_upright_box_describe_a_lying_one():
    """A box lying on a side (a quarter turn about a horizontal axis) is, as a point set, an
    upright box with its sizes exchanged: ``box_orders="rotations"`` charges nothing for that
    upright description (every one of the 24 labellings is admissible), the other orders do."""
    from nerflocbench.geometry.iou import iou_3d
    from nerflocbench.detection.symmetry import admissible_orders, symmetric_l1
    rot, c = _yaw(25), np.array([0.1, 0.0, 0.3])
    tilt = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])          # a quarter turn about x
    lying = _box(rot @ tilt, c, np.array([0.3, 0.2, 0.1]))         # its y axis horizontal
    upright = _box(rot, c, np.array([0.3, 0.1, 0.2]))              # the same eight points
    centre = lambda b: torch.cat([b.mean(0, keepdim=True), b]).double().numpy()
    assert float(iou_3d(centre(lying), centre(upright))) == pytest.approx(1.0, abs=1e-6)
    assert int(admissible_orders(lying[None], "rotations").sum()) == 24
    assert symmetric_l1(upright[None], lying[None], orders="rotations")[0].item() < 1e-6
    for orders in ("symmetries", "quarter_turns"):
        assert symmetric_l1(upright[None], lying[None], orders=orders)[0].item() > 0.01
    tgt = [{"labels": torch.tensor([0]), "corners": lying[None]}]
    out = {"logits": torch.zeros(1, 1, 10), "corners": upright[None, None]}
    terms = SetCriterion(box_orders="rotations", weight_rot=1.0, weight_size=1.0)(out, tgt)
    assert terms["loss_l1"].item() < 1e-6 and terms["loss_rot"].item() < 1e-5
    assert terms["loss_size"].item() < 1e-5
    assert SetCriterion(weight_rot=1.0)(out, tgt)["loss_rot"].item() > 0.1
