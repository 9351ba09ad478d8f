"""Exact 3D IoU of oriented boxes (nerflocbench.geometry.iou)."""

import math

import numpy as np
import pytest
import torch

from nerflocbench.geometry import (box_volume, corners_from_box, intersection_volume_3d, iou_3d,
                                   iou_3d_matrix, reference_iou_3d, symmetric_iou_3d)

def vertices(cases):
    a = np.array([c["box1"]["vertices"] for c in cases])
    b = np.array([c["box2"]["vertices"] for c in cases])
    return a, b, np.array([c["expected_iou"] for c in cases])


def rot(axis, angle):
    """Rotation (3, 3) by ``angle`` radians about unit ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def random_rotations(rng, n):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return q * np.sign(np.linalg.det(q))[:, None, None]


def box(r=None, t=(0, 0, 0), s=(1, 1, 1)):
    r = np.eye(3) if r is None else r
    return corners_from_box(r, np.asarray(t, float), np.asarray(s, float))


def aabb_iou(ta, sa, tb, sb):
    """Analytic IoU of axis-aligned boxes (centres t, full sizes s), (..., 3) arrays."""
    lo = np.maximum(ta - sa / 2, tb - sb / 2)
    hi = np.minimum(ta + sa / 2, tb + sb / 2)
    inter = np.clip(hi - lo, 0, None).prod(-1)
    return inter / (sa.prod(-1) + sb.prod(-1) - inter), inter


# ----------------------------------------------------------------------------- test vectors
def test_all_reference_vectors(iou_cases):
    cases = iou_cases
    a, b, expected = vertices(cases)
    got = iou_3d(a, b)
    assert got.shape == (len(cases),) and got.dtype == np.float64
    bad = [(c["id"], c["category"], g, e) for c, g, e in zip(cases, got, expected)
           if not abs(g - e) <= 1e-6]
    assert not bad
    np.testing.assert_allclose(iou_3d(b, a), expected, atol=1e-6)           # symmetric
    np.testing.assert_allclose(iou_3d(a[:, 1:], b[:, 1:]), expected, atol=1e-6)  # 8 corners
    got_t = iou_3d(torch.from_numpy(a), torch.from_numpy(b))
    assert isinstance(got_t, torch.Tensor) and got_t.dtype == torch.float64
    np.testing.assert_allclose(got_t.numpy(), expected, atol=1e-6)


def test_reference_vectors_touching_give_zero_and_identical_give_one(iou_cases):
    cases = iou_cases
    a, b, _ = vertices(cases)
    got = iou_3d(a, b)
    for case, g in zip(cases, got):
        if case["category"] in ("touching", "disjoint"):
            assert g <= 1e-12, case["id"]
        if case["category"] in ("identical", "identical_reparam"):
            assert abs(g - 1.0) <= 1e-12, case["id"]
        assert 0.0 <= g <= 1.0


# ------------------------------------------------------------------------- exact geometry
def test_random_pairs_agree_with_scipy_reference():
    rng = np.random.default_rng(10)
    n = 60
    ra, rb = random_rotations(rng, n), random_rotations(rng, n)
    ta = rng.normal(size=(n, 3))
    tb = ta + rng.normal(scale=0.3, size=(n, 3))
    a = corners_from_box(ra, ta, rng.uniform(0.1, 1.5, (n, 3)))
    b = corners_from_box(rb, tb, rng.uniform(0.1, 1.5, (n, 3)))
    got = iou_3d(a, b)
    ref = np.array([reference_iou_3d(x, y) for x, y in zip(a, b)])
    assert (ref > 0).sum() > 40                                             # mostly overlapping
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_axis_aligned_random_pairs_match_analytic_volume():
    rng = np.random.default_rng(11)
    n = 2000
    ta, tb = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    sa, sb = rng.uniform(0.1, 2, (n, 3)), rng.uniform(0.1, 2, (n, 3))
    expected, inter = aabb_iou(ta, sa, tb, sb)
    a = corners_from_box(np.broadcast_to(np.eye(3), (n, 3, 3)), ta, sa)
    b = corners_from_box(np.broadcast_to(np.eye(3), (n, 3, 3)), tb, sb)
    np.testing.assert_allclose(iou_3d(a, b), expected, atol=1e-12)
    np.testing.assert_allclose(intersection_volume_3d(a, b), inter, atol=1e-12)
    # the same pairs under one common rigid motion
    r = rot([1, 2, 3], 0.7)
    move = lambda k: k @ r.T + np.array([10.0, -3.0, 2.0])             # noqa: E731
    np.testing.assert_allclose(iou_3d(move(a), move(b)), expected, atol=1e-10)


def test_grid_aligned_pairs_with_many_shared_face_planes():
    # Centres and sizes on a 0.25 m grid: faces of A and B often lie in one plane (same or
    # opposite normals), partially overlapping, and boxes often touch. A shared face counted
    # twice shows here (the clamp to the smaller volume cannot hide a partial overlap).
    rng = np.random.default_rng(16)
    n = 3000
    ta, tb = rng.integers(-4, 5, (n, 3)) * 0.125, rng.integers(-4, 5, (n, 3)) * 0.125
    sa, sb = rng.integers(1, 9, (n, 3)) * 0.25, rng.integers(1, 9, (n, 3)) * 0.25
    expected, _ = aabb_iou(ta, sa, tb, sb)
    assert ((expected > 0) & (expected < 1)).mean() > 0.3
    r = rot([0.4, -1.0, 0.7], 2.1)
    t = np.array([0.3, 1.7, -2.2])
    a = corners_from_box(np.broadcast_to(r, (n, 3, 3)), ta @ r.T + t, sa)
    b = corners_from_box(np.broadcast_to(r, (n, 3, 3)), tb @ r.T + t, sb)
    np.testing.assert_allclose(iou_3d(a, b), expected, atol=1e-12)
    np.testing.assert_allclose(iou_3d(b, a), expected, atol=1e-12)


def test_identical_and_reparameterised_boxes_give_one():
    rng = np.random.default_rng(12)
    for r in random_rotations(rng, 5):
        a = box(r, (0.3, -1, 2), (0.5, 1.2, 0.01))
        assert abs(iou_3d(a, a) - 1.0) < 1e-12
        # the same box described with a 180-degree flip about its local y axis
        flipped = box(r @ rot([0, 1, 0], math.pi), (0.3, -1, 2), (0.5, 1.2, 0.01))
        assert abs(iou_3d(a, flipped) - 1.0) < 1e-9
        # and with a 90-degree turn about local z, x and y sizes swapped
        turned = box(r @ rot([0, 0, 1], math.pi / 2), (0.3, -1, 2), (1.2, 0.5, 0.01))
        assert abs(iou_3d(a, turned) - 1.0) < 1e-9


def test_nested_boxes():
    r = rot([1, 1, 0], 0.4)
    outer = box(r, (1, 2, 3), (2, 3, 4))
    inner = corners_from_box(r @ rot([0, 0, 1], 0.3), np.array([1, 2, 3]) + r @ [0.1, -0.2, 0.3],
                             np.array([0.5, 0.4, 0.3]))
    expected = 0.5 * 0.4 * 0.3 / 24
    assert abs(iou_3d(outer, inner) - expected) < 1e-12
    assert abs(intersection_volume_3d(inner, outer) - 0.06) < 1e-12


def test_flush_faces_are_not_double_counted():
    # B is the +x half of A: shares 5 faces with A (same outward normals), in a rotated frame.
    r = rot([0.3, -1, 2], 1.1)
    t = np.array([0.5, -0.2, 4.0])
    a = box(r, t, (2, 1, 3))
    b = box(r, t + r @ [0.5, 0, 0], (1, 1, 3))
    assert abs(iou_3d(a, b) - 0.5) < 1e-12
    assert abs(intersection_volume_3d(a, b) - 3.0) < 1e-12
    # B a corner octant of A: three shared faces
    c = box(r, t + r @ [0.5, 0.25, 0.75], (1, 0.5, 1.5))
    assert abs(iou_3d(a, c) - 0.125) < 1e-12


@pytest.mark.parametrize("contact", ["face", "edge", "vertex", "face_offset", "rotated_edge"])
def test_touching_boxes_give_zero(contact):
    r = rot([2, -1, 0.5], 0.9)
    t = np.array([3.0, 1.0, -2.0])
    a = box(r, t, (1, 1, 1))
    shift = {"face": [1, 0, 0], "edge": [1, 1, 0], "vertex": [1, 1, 1],
             "face_offset": [1, 0.3, -0.6], "rotated_edge": [0.5 + math.sqrt(0.5), 0, 0]}[contact]
    rb = r @ rot([0, 0, 1], math.pi / 4) if contact == "rotated_edge" else r
    sb = (1, 1, 0.5) if contact == "rotated_edge" else (1, 1, 1)
    b = box(rb, t + r @ np.array(shift), sb)
    assert iou_3d(a, b) <= 1e-12
    assert iou_3d(b, a) <= 1e-12


def test_tiny_gap_gives_exactly_zero_and_tiny_overlap_is_exact():
    r = rot([1, 0, 1], 0.3)
    a = box(r, (0, 0, 0), (1, 1, 1))
    for gap in (1e-7, 1e-8, 5e-9):
        b = box(r, r @ [1 + gap, 0.2, 0.1], (1, 1, 1))
        assert iou_3d(a, b) == 0.0, gap
        assert intersection_volume_3d(a, b) == 0.0, gap
    for depth in (1e-7, 1e-5):
        b = box(r, r @ [1 - depth, 0, 0], (1, 1, 1))
        assert abs(iou_3d(a, b) - depth / (2 - depth)) < 1e-12 * 1e2, depth


def test_thin_boxes():
    # axis-aligned thin slab through a cube: exact analytic answer
    for thickness in (1e-3, 1e-5):
        slab = box(None, (0.1, 0, 0), (thickness, 3, 3))
        cube = box(None, (0, 0, 0), (1, 1, 1))
        expected, _ = aabb_iou(np.array([0.1, 0, 0]), np.array([thickness, 3, 3]), np.zeros(3),
                               np.ones(3))
        assert abs(iou_3d(slab, cube) - expected) < 1e-12
    # rotated thin boxes against the scipy reference
    rng = np.random.default_rng(13)
    for r1, r2 in zip(random_rotations(rng, 5), random_rotations(rng, 5)):
        a = box(r1, (0, 0, 0), (1, 0.8, 1e-3))
        b = box(r2, (0.05, 0, 0), (0.9, 1e-2, 1.1))
        ref = reference_iou_3d(a, b)
        assert ref > 0
        assert abs(iou_3d(a, b) - ref) < 1e-6


def test_far_from_origin():
    r = rot([0, 1, 0], 0.2)
    t = np.array([1e4, -2e4, 3e3])
    a, b = box(r, t, (1, 1, 1)), box(r, t + r @ [0.5, 0, 0], (1, 1, 1))
    assert abs(iou_3d(a, b) - 1 / 3) < 1e-9
    assert iou_3d(a, box(r, t + r @ [1.0, 0, 0], (1, 1, 1))) < 1e-9   # touching


# ------------------------------------------------------------------ API, types, edge cases
def test_degenerate_boxes_give_zero_never_nan():
    a = box(None, (0, 0, 0), (1, 1, 1))
    flat = box(None, (0, 0, 0), (1, 0, 1))
    point = np.zeros((9, 3))
    for d in (flat, point):
        assert iou_3d(a, d) == 0.0 and iou_3d(d, a) == 0.0 and iou_3d(d, d) == 0.0
        assert intersection_volume_3d(a, d) == 0.0


def test_non_finite_input_gives_nan_without_raising():
    a = box()
    got = iou_3d(np.stack([a, a]), np.stack([a * np.nan, a]))
    assert np.isnan(got[0]) and got[1] == 1.0


def test_empty_batches():
    empty = np.zeros((0, 9, 3))
    assert iou_3d(empty, empty).shape == (0,)
    assert intersection_volume_3d(empty, empty).shape == (0,)
    assert iou_3d_matrix(empty, np.stack([box()] * 3)).shape == (0, 3)
    assert iou_3d_matrix(torch.zeros(2, 8, 3), torch.zeros(0, 8, 3)).shape == (2, 0)
    assert symmetric_iou_3d(empty, empty).shape == (0,)


def test_broadcasting_and_matrix_match_elementwise():
    rng = np.random.default_rng(14)
    a = corners_from_box(random_rotations(rng, 4), rng.normal(scale=0.3, size=(4, 3)),
                         rng.uniform(0.3, 1, (4, 3)))
    b = corners_from_box(random_rotations(rng, 5), rng.normal(scale=0.3, size=(5, 3)),
                         rng.uniform(0.3, 1, (5, 3)))
    m = iou_3d_matrix(a, b)
    assert m.shape == (4, 5)
    loop = np.array([[iou_3d(x, y) for y in b] for x in a])
    # (equal up to rounding: vectorised sums may associate differently per batch size)
    np.testing.assert_allclose(m, loop, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(iou_3d(a[:, None], b[None]), m, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(iou_3d(a[:, None], b[:, 1:]), m, rtol=1e-10, atol=1e-15)
    assert (m > 0).any() and (m < 1).all()
    # chunking does not change anything
    np.testing.assert_allclose(iou_3d(a[:, None], b[None], chunk=3), m, rtol=1e-10, atol=1e-15)
    with pytest.raises(ValueError):
        iou_3d_matrix(a[0], b)


def test_matrix_on_a_sparse_scene_and_with_bad_rows():
    rng = np.random.default_rng(17)
    a = corners_from_box(random_rotations(rng, 40), rng.uniform(-3, 3, (40, 3)),
                         rng.uniform(0.3, 1.5, (40, 3)))
    b = corners_from_box(random_rotations(rng, 30), rng.uniform(-3, 3, (30, 3)),
                         rng.uniform(0.3, 1.5, (30, 3)))
    m = iou_3d_matrix(a, b)
    assert 0 < (m > 0).sum() < m.size / 2
    np.testing.assert_allclose(m, iou_3d(a[:, None], b[None]), rtol=1e-10, atol=1e-15)
    a[3, 4, 1] = np.nan                                                  # a corner
    m = iou_3d_matrix(a, b)
    assert np.isnan(m[3]).all() and not np.isnan(np.delete(m, 3, axis=0)).any()


def test_array_types_and_dtypes():
    a = box(rot([1, 2, 3], 0.5), (0, 0, 0), (1, 2, 0.5))
    b = box(rot([3, 2, 1], 0.2), (0.2, 0.1, 0), (1, 1, 1))
    v64 = iou_3d(a, b)
    assert isinstance(v64, np.float64 | np.ndarray) and 0.2 < v64 < 0.9
    t32 = iou_3d(torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
    assert isinstance(t32, torch.Tensor) and t32.dtype == torch.float32 and t32.shape == ()
    assert abs(t32.item() - v64) < 1e-6
    t64 = iou_3d(torch.tensor(a), torch.tensor(b))
    assert t64.dtype == torch.float64 and abs(t64.item() - v64) < 1e-15
    n32 = iou_3d(a.astype(np.float32), b.astype(np.float32))
    assert isinstance(n32, np.ndarray) and n32.dtype == np.float32
    mixed = iou_3d(a, torch.tensor(b))                                # torch wins
    assert isinstance(mixed, torch.Tensor)
    # identical float32 boxes are still exactly one
    a32 = torch.tensor(a, dtype=torch.float32)
    assert iou_3d(a32, a32).item() == pytest.approx(1.0, abs=1e-6)
    assert box_volume(a) == pytest.approx(1.0)


def test_wrong_shapes_raise_clearly():
    with pytest.raises(ValueError, match="8, 3"):
        iou_3d(np.zeros((10, 3)), np.zeros((10, 3)))


# --------------------------------------------------------------------------- symmetric IoU
def test_symmetric_iou_finds_rotation_about_prediction_y():
    r = rot([0.2, 1, -0.3], 0.8)
    t = np.array([0.1, 0.2, 1.5])
    gt = box(r, t, (0.3, 0.6, 0.5))
    # prediction = gt turned about its own y by a grid angle (7/100 of a turn)
    pred = box(r @ rot([0, 1, 0], 2 * math.pi * 7 / 100), t, (0.3, 0.6, 0.5))
    plain = iou_3d(pred, gt)
    assert plain < 0.9
    assert abs(symmetric_iou_3d(pred, gt) - 1.0) < 1e-9
    # off the grid: better than plain, not perfect; equals a brute-force search on the grid
    pred2 = box(r @ rot([0, 1, 0], 1.234), t + r @ [0.02, 0, 0], (0.3, 0.6, 0.5))
    sym = symmetric_iou_3d(pred2, gt)
    brute = max(iou_3d(box(r @ rot([0, 1, 0], 1.234) @ rot([0, 1, 0], 2 * math.pi * k / 100),
                           t + r @ [0.02, 0, 0], (0.3, 0.6, 0.5)), gt) for k in range(100))
    assert iou_3d(pred2, gt) < sym < 1.0
    assert abs(sym - brute) < 1e-9
    # a rotation about another axis is not undone
    pred3 = box(r @ rot([1, 0, 0], 0.5), t, (0.3, 0.6, 0.5))
    assert symmetric_iou_3d(pred3, gt) < 0.99


def test_symmetric_iou_batched_and_types():
    rng = np.random.default_rng(15)
    gt = corners_from_box(random_rotations(rng, 3), rng.normal(scale=0.1, size=(3, 3)),
                          rng.uniform(0.3, 1, (3, 3)))
    pred = gt + rng.normal(scale=0.01, size=gt.shape)
    sym = symmetric_iou_3d(pred, gt, num_angles=12)
    assert sym.shape == (3,)
    assert (sym >= iou_3d(pred, gt) - 1e-12).all()
    st = symmetric_iou_3d(torch.tensor(pred, dtype=torch.float32), torch.tensor(gt))
    assert isinstance(st, torch.Tensor) and st.dtype == torch.float64 and st.shape == (3,)
    with pytest.raises(ValueError):
        symmetric_iou_3d(pred, gt, num_angles=0)


# ------------------------------------------------------- threads (issue 28): same bits any count
def _random_pairs(n, seed):
    rng = np.random.default_rng(seed)
    ta = rng.uniform(-1, 1, (n, 3))
    a = corners_from_box(random_rotations(rng, n), ta, rng.uniform(0.2, 1.0, (n, 3)))
    b = corners_from_box(random_rotations(rng, n), ta + rng.normal(scale=0.15, size=(n, 3)),
                         rng.uniform(0.2, 1.0, (n, 3)))
    return a, b


def test_results_are_bit_identical_whatever_the_thread_count():
    a, b = _random_pairs(700, 21)
    for fn, args in ((iou_3d, (a, b)), (intersection_volume_3d, (a, b)),
                     (iou_3d_matrix, (a[:40], b[:30]))):
        ref = fn(*args, chunk=64, threads=1)            # 11 chunks, the last one short
        assert (ref > 0).mean() > 0.1                   # many pairs really clipped
        for n in (2, 3):
            assert np.array_equal(fn(*args, chunk=64, threads=n), ref), (fn.__name__, n)
    sym = symmetric_iou_3d(a[:30], b[:30], num_angles=8, chunk=16, threads=1)
    assert np.array_equal(symmetric_iou_3d(a[:30], b[:30], num_angles=8, chunk=16, threads=2),
                          sym)


def test_iou_runs_on_one_torch_thread_and_restores_the_callers_count(monkeypatch):
    from nerflocbench.geometry import iou as iou_module
    seen = []
    real = iou_module._pair_volumes
    monkeypatch.setattr(iou_module, "_pair_volumes",
                        lambda x, y: (seen.append(torch.get_num_threads()), real(x, y))[1])
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        a, b = _random_pairs(100, 4)
        iou_3d(a, b, chunk=32, threads=2)
        assert seen and set(seen) == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(old)


# ------------------------------------------ symmetric IoU does not depend on corner labels
_SIGNS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2 - 1


def proper_relabellings():
    """The 24 signed axis permutations Q (det +1): new labelled axis i = sum_j Q_ij old axis j
    (the same physical box, a right-handed frame, Objectron order)."""
    import itertools
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((-1, 1), repeat=3):
            q = np.zeros((3, 3))
            q[range(3), perm] = signs
            if np.linalg.det(q) > 0:
                out.append(q)
    assert len(out) == 24
    return out


def relabel(corners8, q):
    """The same 8 corners (..., 8, 3) labelled with the axes of ``q``: new corner k (signs
    sigma_k) is the old corner with signs Q^T sigma_k."""
    index = (((_SIGNS @ q) > 0) * [4, 2, 1]).sum(1)
    return corners8[..., index, :]


def test_relabelled_box_is_the_same_box():
    a, _ = _random_pairs(5, 8)
    for q in proper_relabellings():
        r = relabel(a[:, 1:], q)
        assert sorted(map(tuple, r[0])) == sorted(map(tuple, a[0, 1:]))
        np.testing.assert_allclose(iou_3d(r, a), 1.0, atol=1e-9)


def test_symmetric_iou_does_not_depend_on_how_the_prediction_is_labelled():
    r = rot([0.3, 1, 0.2], 0.4)
    gt = box(r, (0.1, 0.0, 1.2), (0.3, 0.6, 0.4))[1:]
    yaw = rot(r @ [0, 1, 0], 0.7)                       # the gt turned about its upright axis
    pred = box(yaw @ r, (0.12, 0.01, 1.2), (0.32, 0.58, 0.41))[1:]
    want = symmetric_iou_3d(pred, gt)
    assert want > iou_3d(pred, gt) + 0.1
    # e.g. with +y sideways: far off when the prediction turns about its own labelled +y
    got = np.array([symmetric_iou_3d(relabel(pred, q), gt) for q in proper_relabellings()])
    assert np.abs(got - want).max() < 1e-12
    assert (got == want).all()                          # bit for bit
    # batched, with random boxes and random relabellings, numpy and torch
    a, b = _random_pairs(60, 9)
    rng = np.random.default_rng(3)
    qs = proper_relabellings()
    relab = np.stack([relabel(a[i, 1:], qs[rng.integers(24)]) for i in range(60)])
    base = symmetric_iou_3d(a, b, num_angles=12)
    assert np.array_equal(symmetric_iou_3d(relab, b, num_angles=12), base)
    st = symmetric_iou_3d(torch.from_numpy(relab), torch.from_numpy(b), num_angles=12)
    assert np.array_equal(st.numpy(), base)


def test_symmetric_iou_axis_comes_from_up_when_given():
    r = rot([0.3, 1, 0.2], 0.4)
    up = r @ [0, 1, 0]
    gt = box(r, (0, 0, 1), (0.3, 0.6, 0.4))[1:]
    pred = box(rot(up, 2 * math.pi * 14 / 100) @ r, (0, 0, 1), (0.3, 0.6, 0.4))[1:]
    sideways = relabel(gt, proper_relabellings()[5])    # the gt's own +y no longer up
    assert abs(np.dot(np.diff(sideways[[0, 2]], axis=0)[0], up)) < 0.9 * 0.6
    # with the view's up, neither box's labels matter
    want = symmetric_iou_3d(pred, gt, up=up)
    assert abs(want - 1.0) < 1e-9
    qs = proper_relabellings()
    for i, q in enumerate(qs):
        assert symmetric_iou_3d(relabel(pred, q), relabel(gt, qs[(i + 7) % 24]), up=up) == want
    # without it the gt's labelled +y is the reference (here sideways: the turn is about
    # another axis and does not undo the yaw); a non-finite up falls back to the same
    no_up = symmetric_iou_3d(pred, sideways)
    assert no_up < want - 0.05
    assert symmetric_iou_3d(pred, sideways, up=np.full(3, np.nan)) == no_up
    batch = symmetric_iou_3d(np.stack([pred, pred]), np.stack([sideways, sideways]),
                             up=np.stack([np.full(3, np.nan), up]))
    assert batch[0] == no_up and abs(batch[1] - want) < 1e-12
    with pytest.raises(ValueError, match="up"):
        symmetric_iou_3d(pred, gt, up=np.zeros(2))


def test_upright_labelling_reorders_the_corners_only():
    from nerflocbench.geometry.iou import upright_labelling
    a, _ = _random_pairs(20, 5)
    c = torch.from_numpy(a[:, 1:])
    ref = torch.from_numpy(np.random.default_rng(1).normal(size=(20, 3)))
    out = upright_labelling(c, ref)
    for i in range(20):
        assert sorted(map(tuple, out[i].numpy())) == sorted(map(tuple, a[i, 1:]))
    # its +y is the axis closest to ref, pointing along it; the box stays right-handed
    g = out.numpy().reshape(20, 2, 2, 2, 3)
    ey = g[:, :, 1].sum((1, 2)) - g[:, :, 0].sum((1, 2))
    ex = g[:, 1].sum((1, 2)) - g[:, 0].sum((1, 2))
    ez = g[:, :, :, 1].sum((1, 2)) - g[:, :, :, 0].sum((1, 2))
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)       # noqa: E731
    cos = lambda v: np.abs((unit(v) * unit(ref.numpy())).sum(-1))        # noqa: E731
    assert ((unit(ey) * ref.numpy()).sum(-1) > 0).all()
    assert (cos(ey) >= np.maximum(cos(ex), cos(ez)) - 1e-12).all()
    assert (np.linalg.det(np.stack([ex, ey, ez], 1)) > 0).all()
