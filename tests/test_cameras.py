"""Camera conventions (nerflocbench.geometry.cameras)."""

import numpy as np
import pytest
import torch

from nerflocbench.geometry import (ARKIT_TO_OPENCV, OPENGL_TO_OPENCV, arkit_to_opencv_points,
                                   arkit_to_opencv_pose, camera_rays, camera_to_world,
                                   invert_pose, landscape_intrinsics, opencv_to_arkit_points,
                                   opencv_to_arkit_pose, opencv_to_opengl_pose,
                                   opengl_to_opencv_pose, pixel_centers, portrait_intrinsics,
                                   project, scale_intrinsics, transform_points, world_to_camera)

# Landscape intrinsics of the synthetic sample clip (shared/data/README.md), 1920 x 1440.
FX, FY, CX, CY, W_L, H_L = 1492.0, 1491.0, 959.3, 726.1, 1920, 1440
K_LAND = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])


def random_poses(rng, n):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    pose = np.tile(np.eye(4), (n, 1, 1))
    pose[:, :3, :3] = q
    pose[:, :3, 3] = rng.normal(size=(n, 3))
    return pose


def test_axis_changes_are_self_inverse_and_right_handed():
    for m in (ARKIT_TO_OPENCV, OPENGL_TO_OPENCV):
        np.testing.assert_array_equal(m @ m, np.eye(4))
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)


def test_transform_points_broadcasts_batched_poses():
    rng = np.random.default_rng(0)
    poses = random_poses(rng, 5)
    pts = rng.normal(size=(5, 3))
    got = transform_points(poses, pts)
    assert got.shape == (5, 3)                      # one point per pose, not (5, 5, 3)
    expected = np.stack([p[:3, :3] @ x + p[:3, 3] for p, x in zip(poses, pts)])
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # one pose, many points of any shape
    many = rng.normal(size=(4, 6, 3))
    np.testing.assert_allclose(transform_points(poses[0], many),
                               many @ poses[0, :3, :3].T + poses[0, :3, 3], atol=1e-12)
    # torch, the same
    got_t = transform_points(torch.from_numpy(poses), torch.from_numpy(pts))
    assert isinstance(got_t, torch.Tensor)
    np.testing.assert_allclose(got_t.numpy(), expected, atol=1e-12)


def test_invert_pose_and_world_camera_round_trip():
    rng = np.random.default_rng(1)
    poses = random_poses(rng, 4)
    np.testing.assert_allclose(invert_pose(poses) @ poses, np.tile(np.eye(4), (4, 1, 1)),
                               atol=1e-12)
    pts = rng.normal(size=(4, 3))
    cam = world_to_camera(pts, poses)
    np.testing.assert_allclose(camera_to_world(cam, poses), pts, atol=1e-12)
    inv_t = invert_pose(torch.from_numpy(poses))
    np.testing.assert_allclose(inv_t.numpy(), np.linalg.inv(poses), atol=1e-12)


def test_arkit_points_and_poses_agree():
    rng = np.random.default_rng(2)
    pose_ark = random_poses(rng, 1)[0]
    world = rng.normal(size=(10, 3))
    in_ark = world_to_camera(world, pose_ark)
    in_cv = world_to_camera(world, arkit_to_opencv_pose(pose_ark))
    np.testing.assert_allclose(arkit_to_opencv_points(in_ark), in_cv, atol=1e-12)
    np.testing.assert_allclose(opencv_to_arkit_points(in_cv), in_ark, atol=1e-12)
    np.testing.assert_allclose(opencv_to_arkit_pose(arkit_to_opencv_pose(pose_ark)), pose_ark,
                               atol=1e-15)
    # in front of an ARKit camera means z < 0; in front of the OpenCV one, z > 0
    ahead = np.array([[0.1, 0.2, -2.0]])
    assert arkit_to_opencv_points(ahead)[0, 2] == pytest.approx(2.0)


def test_opengl_round_trip():
    rng = np.random.default_rng(3)
    pose = random_poses(rng, 3)
    np.testing.assert_allclose(opencv_to_opengl_pose(opengl_to_opencv_pose(pose)), pose,
                               atol=1e-15)
    # OpenGL looks down -z: a point ahead has z > 0 in the OpenCV camera
    cv = opengl_to_opencv_pose(np.eye(4))
    assert world_to_camera(np.array([0.0, 0.0, -3.0]), cv)[2] == pytest.approx(3.0)


def test_portrait_intrinsics_match_rotating_the_landscape_pixels():
    # A point in front of the camera, in ARKit camera axes.
    rng = np.random.default_rng(4)
    p_ark = np.c_[rng.uniform(-0.5, 0.5, (20, 2)), -rng.uniform(1, 3, 20)]
    # landscape pixel: OpenCV axes on the landscape image are (x_ark, -y_ark, -z_ark)
    land_cv = p_ark * np.array([1.0, -1.0, -1.0])
    uv_l = project(land_cv, K_LAND)
    # the portrait image is the landscape one turned 90 degrees clockwise
    expected = np.stack([H_L - uv_l[:, 1], uv_l[:, 0]], axis=-1)
    k_port = portrait_intrinsics(K_LAND, H_L)
    np.testing.assert_allclose(project(arkit_to_opencv_points(p_ark), k_port), expected,
                               atol=1e-9)
    np.testing.assert_allclose(k_port, [[FY, 0, H_L - CY], [0, FX, CX], [0, 0, 1]])
    assert abs(k_port[0, 2] - CY) == pytest.approx(12.2)   # the cx' = cy shortcut is off
    # scaled to a half-size decode, and back
    k_half = portrait_intrinsics(K_LAND, H_L, scale=0.5)
    np.testing.assert_allclose(k_half[:2], k_port[:2] * 0.5)
    np.testing.assert_allclose(landscape_intrinsics(k_half, H_L, scale=0.5), K_LAND, atol=1e-12)
    kt = portrait_intrinsics(torch.from_numpy(K_LAND), H_L)
    assert isinstance(kt, torch.Tensor)
    np.testing.assert_allclose(kt.numpy(), k_port)


def test_scale_intrinsics_is_exact_for_continuous_pixels():
    k = portrait_intrinsics(K_LAND, H_L)
    k2 = scale_intrinsics(k, 0.25, 0.5)
    p = np.array([0.1, -0.2, 2.0])
    np.testing.assert_allclose(project(p, k2), project(p, k) * [0.25, 0.5], atol=1e-9)
    np.testing.assert_allclose(scale_intrinsics(k, 0.5), k * [[0.5], [0.5], [1]])


def test_pixel_centres_and_rays():
    k = np.array([[100.0, 0, 32.0], [0, 110.0, 24.0], [0, 0, 1]])
    uv = pixel_centers(48, 64)
    assert uv.shape == (48, 64, 2)
    np.testing.assert_array_equal(uv[0, 0], [0.5, 0.5])
    np.testing.assert_array_equal(uv[2, 5], [5.5, 2.5])
    origins, dirs = camera_rays(k, 48, 64)
    np.testing.assert_array_equal(dirs[..., 2], 1.0)
    np.testing.assert_allclose(project(origins + 3.0 * dirs, k), uv, atol=1e-9)
    pose = random_poses(np.random.default_rng(5), 1)[0]
    o_w, d_w = camera_rays(k, 48, 64, pose)
    np.testing.assert_allclose(o_w[0, 0], pose[:3, 3])
    np.testing.assert_allclose(world_to_camera(o_w + 2.0 * d_w, pose), 2.0 * dirs, atol=1e-9)
    o_t, d_t = camera_rays(torch.from_numpy(k), 48, 64, torch.from_numpy(pose))
    np.testing.assert_allclose(d_t.numpy(), d_w, atol=1e-12)


def test_outside_image_hand_cases_numpy_and_torch():
    from nerflocbench.geometry.cameras import outside_image
    k = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])     # image 100 x 80
    pts = np.array([[0.0, 0.0, 1.0],       # centre pixel: inside
                    [0.5, 0.0, 1.0],       # u = 100: on the right border, inside
                    [0.51, 0.0, 1.0],      # u = 101: outside
                    [0.0, -0.41, 1.0],     # v = -1: outside
                    [0.0, 0.0, -1.0],      # behind the camera
                    [0.0, 0.0, 0.0]])      # at the camera centre: z <= 0
    want = [False, False, True, True, True, True]
    assert outside_image(pts, k, 80, 100).tolist() == want
    got = outside_image(torch.as_tensor(pts)[None], torch.as_tensor(k)[None, None], 80, 100)
    assert got.shape == (1, 6) and got[0].tolist() == want
