"""Box keypoint convention, construction and nearest-box fitting (nerflocbench.geometry.boxes)."""

import itertools

import numpy as np
import pytest
import torch

from nerflocbench.geometry import (BOX_EDGES, BOX_FACES, UNIT_BOX_KEYPOINTS, box_from_corners,
                                   box_volume, corners_from_box, fit_box_corners)
from nerflocbench.geometry.boxes import box_axes, corners_from_axes


def random_rotations(rng, n):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]       # det +1
    return q


def random_boxes(rng, n):
    return (random_rotations(rng, n), rng.normal(size=(n, 3)), rng.uniform(0.05, 2.0, (n, 3)))


# The table of OBJECTRON_FORMAT.md "Box keypoints", written out by hand.
DOC_SIGNS = {1: "---", 2: "--+", 3: "-+-", 4: "-++", 5: "+--", 6: "+-+", 7: "++-", 8: "+++"}


def test_unit_keypoints_follow_the_documented_order():
    assert UNIT_BOX_KEYPOINTS.shape == (9, 3)
    np.testing.assert_array_equal(UNIT_BOX_KEYPOINTS[0], [0, 0, 0])
    for k, signs in DOC_SIGNS.items():
        expected = [0.5 if c == "+" else -0.5 for c in signs]
        np.testing.assert_array_equal(UNIT_BOX_KEYPOINTS[k], expected)


def test_edges_are_the_documented_twelve():
    assert BOX_EDGES.shape == (12, 2)
    doc = {"x": [(1, 5), (2, 6), (3, 7), (4, 8)], "y": [(1, 3), (5, 7), (2, 4), (6, 8)],
           "z": [(1, 2), (3, 4), (5, 6), (7, 8)]}
    got = {tuple(e) for e in BOX_EDGES.tolist()}
    assert got == {e for edges in doc.values() for e in edges}
    for axis, edges in enumerate(doc.values()):
        for i, j in edges:
            diff = UNIT_BOX_KEYPOINTS[j] - UNIT_BOX_KEYPOINTS[i]
            np.testing.assert_array_equal(diff, np.eye(3)[axis])


def test_faces_are_wound_with_outward_normals():
    assert BOX_FACES.shape == (6, 4)
    assert sorted(BOX_FACES.ravel().tolist()) == sorted(list(range(1, 9)) * 3)
    edge_set = {frozenset(e) for e in BOX_EDGES.tolist()}
    for f, face in enumerate(BOX_FACES):
        p = UNIT_BOX_KEYPOINTS[face]
        axis, sign = f // 2, (-1.0 if f % 2 == 0 else 1.0)         # -x, +x, -y, +y, -z, +z
        np.testing.assert_array_equal(p[:, axis], 0.5 * sign)
        for k in range(4):                                          # consecutive = box edges
            assert frozenset((face[k], face[(k + 1) % 4])) in edge_set
            n = np.cross(p[(k + 1) % 4] - p[k], p[(k + 2) % 4] - p[(k + 1) % 4])
            np.testing.assert_array_equal(n, sign * np.eye(3)[axis])  # outward at every corner
    # The documented top (3,7,8,4) and front (2,4,8,6) faces, possibly wound the other way.
    assert set(BOX_FACES[3]) == {3, 7, 8, 4} and set(BOX_FACES[5]) == {2, 4, 8, 6}


def test_corners_from_box_axis_aligned_numpy_and_torch():
    t = np.array([1.0, -2.0, 3.0])
    s = np.array([0.4, 1.0, 2.0])
    kp = corners_from_box(np.eye(3), t, s)
    assert isinstance(kp, np.ndarray) and kp.shape == (9, 3)
    np.testing.assert_allclose(kp, t + s * UNIT_BOX_KEYPOINTS)
    kt = corners_from_box(torch.eye(3, dtype=torch.float32), torch.tensor(t, dtype=torch.float32),
                          torch.tensor(s, dtype=torch.float32))
    assert isinstance(kt, torch.Tensor) and kt.dtype == torch.float32
    np.testing.assert_allclose(kt.numpy(), kp, atol=1e-6)


def test_corners_from_box_matches_the_test_vectors(iou_cases):
    for case in iou_cases[:20]:
        for box in (case["box1"], case["box2"]):
            kp = corners_from_box(np.array(box["rotation"]), np.array(box["translation"]),
                                  np.array(box["scale"]))
            np.testing.assert_allclose(kp, np.array(box["vertices"]), atol=1e-12)


def test_corners_from_box_rotation_applies_object_to_world():
    # 90 degrees about z: local +x -> world +y.
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    kp = corners_from_box(rz, np.zeros(3), np.array([2.0, 1.0, 1.0]))
    np.testing.assert_allclose(kp[5], [0.5, 1.0, -0.5], atol=1e-15)   # (+,-,-) local


def test_batched_shapes():
    rng = np.random.default_rng(1)
    r, t, s = random_boxes(rng, 6)
    kp = corners_from_box(r.reshape(2, 3, 3, 3), t.reshape(2, 3, 3), s.reshape(2, 3, 3))
    assert kp.shape == (2, 3, 9, 3)
    rot, tr, sc = box_from_corners(kp)
    assert rot.shape == (2, 3, 3, 3) and tr.shape == (2, 3, 3) and sc.shape == (2, 3, 3)
    assert fit_box_corners(kp).shape == (2, 3, 9, 3)
    assert box_volume(kp).shape == (2, 3)


@pytest.mark.parametrize("npoints", [8, 9])
def test_box_from_corners_round_trip_float64(npoints):
    rng = np.random.default_rng(2)
    r, t, s = random_boxes(rng, 200)
    kp = corners_from_box(r, t, s)[:, 9 - npoints:]
    rot, tr, sc = box_from_corners(kp)
    np.testing.assert_allclose(rot, r, atol=1e-9)
    np.testing.assert_allclose(tr, t, atol=1e-9)
    np.testing.assert_allclose(sc, s, atol=1e-9)
    # and the torch path
    rot_t, tr_t, sc_t = box_from_corners(torch.from_numpy(kp))
    assert isinstance(rot_t, torch.Tensor) and rot_t.dtype == torch.float64
    np.testing.assert_allclose(rot_t.numpy(), r, atol=1e-9)
    np.testing.assert_allclose(sc_t.numpy(), s, atol=1e-9)


def test_box_from_corners_float32_keeps_dtype():
    rng = np.random.default_rng(3)
    r, t, s = random_boxes(rng, 10)
    kp = torch.tensor(corners_from_box(r, t, s), dtype=torch.float32)
    rot, tr, sc = box_from_corners(kp)
    assert rot.dtype == tr.dtype == sc.dtype == torch.float32
    np.testing.assert_allclose(sc.numpy(), s, atol=1e-5)


def test_box_from_corners_on_noisy_corners_is_a_nearby_true_box():
    rng = np.random.default_rng(4)
    r, t, s = random_boxes(rng, 100)
    s = s + 0.3                                                     # sizes >= 0.35 m
    noisy = corners_from_box(r, t, s) + rng.normal(scale=1e-3, size=(100, 9, 3))
    rot, tr, sc = box_from_corners(noisy)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2),
                               np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(tr, noisy[:, 1:].mean(1), atol=1e-12)  # centre = mean corner
    assert np.abs(tr - t).max() < 3e-3
    assert np.abs(sc - s).max() < 5e-3
    assert np.abs(rot - r).max() < 2e-2
    # sizes are the mean edge lengths
    edges = np.linalg.norm(noisy[:, BOX_EDGES[:, 1]] - noisy[:, BOX_EDGES[:, 0]], axis=-1)
    np.testing.assert_allclose(sc, edges.reshape(100, 3, 4).mean(-1), atol=1e-12)
    # the fitted box is a true box: fitting it again changes nothing
    fitted = fit_box_corners(noisy)
    np.testing.assert_allclose(fit_box_corners(fitted), fitted, atol=1e-12)
    # and it is the nearest box in the sense that it beats the true one only by a little
    assert np.abs(fitted - noisy).max() < 1e-2


def test_box_from_corners_degenerate_never_nan():
    same = np.tile(np.array([1.0, 2.0, 3.0]), (8, 1))
    rot, tr, sc = box_from_corners(same)
    assert np.isfinite(rot).all() and np.isfinite(sc).all()
    np.testing.assert_array_equal(sc, 0.0)
    np.testing.assert_allclose(tr, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    assert np.isfinite(fit_box_corners(same)).all()
    # flat box (zero height)
    flat = corners_from_box(np.eye(3), np.zeros(3), np.array([1.0, 0.0, 2.0]))
    rot, tr, sc = box_from_corners(flat)
    assert np.isfinite(rot).all()
    np.testing.assert_allclose(sc, [1.0, 0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(fit_box_corners(flat), flat, atol=1e-12)
    # zeros
    assert np.isfinite(np.stack(box_from_corners(np.zeros((3, 8, 3)))[0])).all()


def test_box_from_corners_mirrored_order_still_gives_a_rotation():
    # Corners of a box listed with z flipped (a left-handed ordering).
    kp = corners_from_box(np.eye(3), np.zeros(3), np.array([1.0, 2.0, 3.0]))
    mirrored = kp.copy()
    mirrored[:, 2] *= -1
    rot, _, sc = box_from_corners(mirrored)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(sc, [1.0, 2.0, 3.0], atol=1e-12)


def test_box_from_corners_rejects_wrong_shape():
    with pytest.raises(ValueError, match="8, 3"):
        box_from_corners(np.zeros((7, 3)))


def test_box_volume_is_the_product_of_sizes():
    rng = np.random.default_rng(5)
    r, t, s = random_boxes(rng, 50)
    kp = corners_from_box(r, t, s)
    np.testing.assert_allclose(box_volume(kp), s.prod(-1), rtol=1e-12)
    np.testing.assert_allclose(box_volume(kp[:, 1:]), s.prod(-1), rtol=1e-12)
    v32 = box_volume(torch.tensor(kp, dtype=torch.float32))
    assert v32.dtype == torch.float32
    np.testing.assert_allclose(v32.numpy(), s.prod(-1), rtol=1e-5)
    np.testing.assert_array_equal(box_volume(np.zeros((2, 9, 3))), 0.0)


def test_corners_of_every_sign_combination_are_present():
    kp = corners_from_box(np.eye(3), np.zeros(3), np.ones(3))
    got = {tuple(np.sign(p).astype(int)) for p in kp[1:]}
    assert got == set(itertools.product([-1, 1], repeat=3))


def test_box_axes_recover_a_box_and_corners_from_axes_inverts_them():
    """The one box frame (the losses', the crop refiner's and the IoU's): centre, rows = local
    axes, half sizes; differentiable, and corners_from_axes rebuilds the corners exactly."""
    rng = np.random.default_rng(3)
    rot, centre, scale = random_boxes(rng, 5)
    corners = torch.as_tensor(np.asarray(corners_from_box(rot, centre, scale))[:, 1:])
    corners.requires_grad_(True)
    c, axes, half = box_axes(corners)
    np.testing.assert_allclose(c.detach().numpy(), centre, atol=1e-12)
    np.testing.assert_allclose(axes.detach().numpy(), np.transpose(rot, (0, 2, 1)), atol=1e-12)
    np.testing.assert_allclose(half.detach().numpy(), scale / 2, atol=1e-12)
    back = corners_from_axes(c, axes, half)
    np.testing.assert_allclose(back.detach().numpy(), corners.detach().numpy(), atol=1e-12)
    (half.sum() + axes[..., 0, 0].sum()).backward()
    assert corners.grad is not None and torch.isfinite(corners.grad).all()
    assert corners.grad.abs().sum() > 0

