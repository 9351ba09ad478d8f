"""One home per convention: the class list, rotations, look-at, rigid inverse, the visibility
rule of points and box corners (nerflocbench.geometry)."""

import numpy as np
import pytest
import torch

from nerflocbench.geometry import (OBJECTRON_CLASSES, corner_visibility, in_image, invert_pose,
                                   look_at, nearest_rotation, outside_image, project, rot_x,
                                   rot_y, rot_z)

K = np.array([[128.0, 0.0, 40.0], [0.0, 128.0, 30.0], [0.0, 0.0, 1.0]])   # image 80 x 60
H, W = 60, 80


def test_the_class_list_has_one_definition():
    from nerflocbench.dataset import schema
    from nerflocbench.io import OBJECTRON_CLASSES as from_io
    from nerflocbench.io import objectron
    from nerflocbench.io.synth import CATEGORIES
    assert OBJECTRON_CLASSES == ("bike", "book", "bottle", "camera", "cereal_box", "chair", "cup",
                                 "laptop", "shoe")
    for other in (from_io, objectron.OBJECTRON_CLASSES, schema.OBJECTRON_CLASSES, CATEGORIES):
        assert other is OBJECTRON_CLASSES


@pytest.mark.parametrize("rot, axis", [(rot_x, 0), (rot_y, 1), (rot_z, 2)])
def test_axis_rotations_are_right_handed(rot, axis):
    r = rot(0.3)
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    e = np.eye(3)
    assert np.allclose(r @ e[axis], e[axis])                        # the axis stays
    a, b = e[(axis + 1) % 3], e[(axis + 2) % 3]
    assert np.allclose(r @ a, np.cos(0.3) * a + np.sin(0.3) * b)    # a turns towards b
    assert np.allclose(rot(0.3) @ rot(-0.3), np.eye(3))


def test_nearest_rotation():
    rng = np.random.default_rng(0)
    r = rot_y(0.7) @ rot_x(-0.2)
    noisy = r + rng.normal(0, 1e-3, (3, 3))
    q = nearest_rotation(noisy)
    assert np.allclose(q @ q.T, np.eye(3)) and np.isclose(np.linalg.det(q), 1.0)
    assert np.abs(q - r).max() < 5e-3
    assert np.isclose(np.linalg.det(nearest_rotation(-np.eye(3))), 1.0)   # a reflection in


def test_look_at_is_an_opencv_camera_aimed_at_the_target():
    eye, target = np.array([1.0, 0.5, 2.0]), np.array([0.0, 0.1, 0.0])
    pose = look_at(eye, target)
    r = pose[:3, :3]
    assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
    assert np.allclose(pose[:3, 3], eye)
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    view = (target - eye) / np.linalg.norm(target - eye)
    assert np.allclose(r[:, 2], view)                 # z forward, at the target
    assert abs(r[:, 0] @ [0.0, 1.0, 0.0]) < 1e-12     # x level
    assert r[:, 1] @ [0.0, 1.0, 0.0] < 0              # y down in the image
    # the target projects onto the principal point
    pc = (invert_pose(pose) @ np.r_[target, 1.0])[:3]
    assert np.allclose(project(pc, K), K[:2, 2])
    # roll turns the camera about its own z axis
    rolled = look_at(eye, target, roll=0.25)[:3, :3]
    assert np.allclose(rolled[:, 2], view) and np.allclose(rolled, r @ rot_z(0.25))
    # another up direction
    up_z = look_at(np.zeros(3), [1.0, 0.0, 0.0], up=(0.0, 0.0, 1.0))[:3, :3]
    assert abs(up_z[:, 0] @ [0.0, 0.0, 1.0]) < 1e-12 and up_z[:, 1] @ [0, 0, 1.0] < 0


def test_invert_pose_numpy_and_torch():
    pose = look_at([0.3, -0.2, 1.0], [0.0, 0.0, 0.0], roll=0.1)
    inv = invert_pose(pose)
    assert np.allclose(inv @ pose, np.eye(4)) and np.array_equal(inv[3], [0, 0, 0, 1])
    batch = torch.as_tensor(np.stack([pose, np.eye(4)]))
    assert torch.allclose(invert_pose(batch) @ batch, torch.eye(4, dtype=batch.dtype))


def test_in_image_is_strictly_in_front_with_borders_inside():
    pts = np.array([[0.0, 0.0, 1.0],                 # principal point: in
                    [40 / 128, 30 / 128, 1.0],       # (u, v) = (W, H), the corner: in
                    [-40 / 128, -30 / 128, 1.0],     # (0, 0): in
                    [41 / 128, 0.0, 1.0],            # u = W + 1: out
                    [0.0, -31 / 128, 1.0],           # v = -1: out
                    [0.0, 0.0, 1e-12],               # just in front, on the principal point: in
                    [0.0, 0.0, 0.0],                 # at the camera centre: out
                    [0.0, 0.0, -1.0]])               # behind (would "project" inside): out
    want = [True, True, True, False, False, True, False, False]
    assert in_image(pts, K, H, W).tolist() == want
    assert outside_image(pts, K, H, W).tolist() == [not w for w in want]
    got = in_image(torch.as_tensor(pts)[None], torch.as_tensor(K)[None, None], H, W)
    assert got.shape == (1, 8) and got[0].tolist() == want
    # float32 points with float64 K (torch promotes)
    got32 = in_image(torch.as_tensor(pts, dtype=torch.float32), torch.as_tensor(K), H, W)
    assert got32.tolist() == want


def test_project_broadcasts_per_point_intrinsics():
    pts = np.array([[[0.1, 0.2, 2.0]], [[-0.3, 0.1, 1.5]]])          # (B=2, 1, 3)
    ks = np.stack([K, K * [[2.0], [2.0], [1.0]]])                    # (2, 3, 3)
    uv = project(pts, ks[:, None])
    for b in range(2):
        assert np.allclose(uv[b, 0], project(pts[b, 0], ks[b]))


def test_corner_visibility_counts_corners_not_the_centre():
    kp = np.zeros((9, 3))
    kp[:, 2] = 1.0
    kp[0, 2] = -5.0                                   # the centre is ignored
    assert corner_visibility(kp, K, H, W) == 1.0
    kp[1:4, 0] = 1.0                                  # three corners at u = 168: out
    assert corner_visibility(kp, K, H, W) == pytest.approx(5 / 8)
    assert corner_visibility(kp[1:], K, H, W) == pytest.approx(5 / 8)
    # batched boxes with one K each; torch gives the same
    boxes = np.stack([kp, np.tile([0.0, 0.0, -1.0], (9, 1))])
    ks = np.stack([K, K])
    assert corner_visibility(boxes, ks, H, W).tolist() == [5 / 8, 0.0]
    t = corner_visibility(torch.as_tensor(boxes), torch.as_tensor(ks), H, W)
    assert t.dtype == torch.float64 and t.tolist() == [5 / 8, 0.0]
    with pytest.raises(ValueError, match=r"\(\.\.\., 9, 3\)"):
        corner_visibility(np.zeros((7, 3)), K, H, W)


def test_writers_and_readers_use_the_one_rule(tmp_path):
    """The Objectron writer stores, and the nerfstudio reader computes, the corner visibility of
    geometry.cameras (z > 0, borders inside)."""
    from nerflocbench.io import read_clip, write_objectron_clip
    from nerflocbench.io.clip import Clip, ClipObject
    k = np.array([[64.0, 0.0, 24.0], [0.0, 64.0, 32.0], [0.0, 0.0, 1.0]])
    poses = np.stack([look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
                      look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.3])])
    ob = ClipObject(1, "cup", np.eye(3), np.array([0.0, 0.0, 2.0]), np.array([0.3, 0.3, 0.3]))
    clip = Clip("c", 48, 64, np.stack([k, k]), poses, np.array([0.0, 1 / 30]), [ob],
                annotations=[{}, {}])
    back = read_clip(write_objectron_clip(tmp_path / "c", clip), video=False)
    for i in range(2):
        kc = back.keypoints_3d(i, 1)
        assert back.visibility(i, 1) == pytest.approx(corner_visibility(kc, k, 64, 48), abs=1e-6)
    assert back.visibility(0, 1) == 1.0 and back.visibility(1, 1) < 1.0
