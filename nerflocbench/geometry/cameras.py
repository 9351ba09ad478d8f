"""Camera conventions, converted once at the edge of the toolkit.

Inside the toolkit every camera is **OpenCV**: x right, y down, z forward (points in front of
the camera have z > 0), intrinsics in pixels of the image as decoded (portrait for Objectron),
pixel (column j, row i) has its centre at (j + 0.5, i + 0.5).

Outside conventions met at the edges:

- **ARKit** (Objectron ``ARCamera.transform``): camera axes defined on the *landscape* sensor
  image, x right, y up, z backwards. The portrait OpenCV camera has x_cv = y_ark, y_cv = x_ark,
  z_cv = -z_ark, so ``cam_to_world_cv = transform @ ARKIT_TO_OPENCV``.
- **OpenGL** (nerfstudio ``transform_matrix``): x right, y up, z backwards, on the image as
  stored, so ``cam_to_world_cv = c2w_gl @ OPENGL_TO_OPENCV``.

All functions accept numpy arrays or torch tensors (batched over leading dimensions) and return
the same kind, except the constructors that take plain sizes.
"""

from __future__ import annotations

import numpy as np

try:  # torch is a core dependency, but keep geometry importable without it
    import torch
except ImportError:  # pragma: no cover
    torch = None

#: Right-multiply an ARKit camera-to-world (4, 4) to get the portrait OpenCV camera-to-world.
#: It is its own inverse.
ARKIT_TO_OPENCV = np.array([[0.0, 1.0, 0.0, 0.0],
                            [1.0, 0.0, 0.0, 0.0],
                            [0.0, 0.0, -1.0, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])

#: Right-multiply an OpenGL camera-to-world (4, 4) to get the OpenCV camera-to-world (self-inverse).
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def is_torch(x) -> bool:
    """Whether ``x`` is a torch tensor (the array-type test of every geometry function)."""
    return torch is not None and isinstance(x, torch.Tensor)


def _like(matrix: np.ndarray, ref):
    """``matrix`` as the same array type (and float dtype, device) as ``ref``."""
    if is_torch(ref):
        return torch.as_tensor(matrix, dtype=ref.dtype, device=ref.device)
    dtype = np.asarray(ref).dtype
    return matrix.astype(dtype if np.issubdtype(dtype, np.floating) else np.float64)


def arkit_to_opencv_pose(transform):
    """ARKit camera-to-world (..., 4, 4) -> portrait OpenCV camera-to-world (..., 4, 4)."""
    return transform @ _like(ARKIT_TO_OPENCV, transform)


def opencv_to_arkit_pose(cam_to_world):
    """Inverse of :func:`arkit_to_opencv_pose` (..., 4, 4)."""
    return cam_to_world @ _like(ARKIT_TO_OPENCV, cam_to_world)


def arkit_to_opencv_points(points):
    """Points (..., 3) in ARKit camera axes -> portrait OpenCV camera axes (..., 3)."""
    return points[..., [1, 0, 2]] * _like(np.array([1.0, 1.0, -1.0]), points)


def opencv_to_arkit_points(points):
    """Points (..., 3) in OpenCV camera axes -> ARKit camera axes (self-inverse map)."""
    return arkit_to_opencv_points(points)


def opengl_to_opencv_pose(cam_to_world_gl):
    """OpenGL camera-to-world (..., 4, 4) -> OpenCV camera-to-world (..., 4, 4)."""
    return cam_to_world_gl @ _like(OPENGL_TO_OPENCV, cam_to_world_gl)


def opencv_to_opengl_pose(cam_to_world):
    """OpenCV camera-to-world (..., 4, 4) -> OpenGL camera-to-world (..., 4, 4)."""
    return cam_to_world @ _like(OPENGL_TO_OPENCV, cam_to_world)


def portrait_intrinsics(k_landscape, landscape_height: float, scale: float = 1.0):
    """Exact portrait intrinsics (..., 3, 3) from landscape ones (..., 3, 3).

    The portrait image is the landscape one turned 90 degrees clockwise,
    u_p = H_l - v_l, v_p = u_l, so fx' = fy, fy' = fx, cx' = H_l - cy, cy' = cx; then every
    entry of the first two rows is multiplied by ``scale`` = decoded portrait width / H_l.
    (The common shortcut cx' = cy is off by |H_l - 2 cy| pixels.)
    """
    fx, fy = k_landscape[..., 0, 0], k_landscape[..., 1, 1]
    cx, cy = k_landscape[..., 0, 2], k_landscape[..., 1, 2]
    out = k_landscape * 0
    out[..., 0, 0] = fy * scale
    out[..., 1, 1] = fx * scale
    out[..., 0, 2] = (landscape_height - cy) * scale
    out[..., 1, 2] = cx * scale
    out[..., 2, 2] = 1
    return out


def landscape_intrinsics(k_portrait, landscape_height: float, scale: float = 1.0):
    """Inverse of :func:`portrait_intrinsics`: portrait K at ``scale`` -> landscape K."""
    fx, fy = k_portrait[..., 0, 0] / scale, k_portrait[..., 1, 1] / scale
    cx, cy = k_portrait[..., 0, 2] / scale, k_portrait[..., 1, 2] / scale
    out = k_portrait * 0
    out[..., 0, 0] = fy
    out[..., 1, 1] = fx
    out[..., 0, 2] = cy
    out[..., 1, 2] = landscape_height - cx
    out[..., 2, 2] = 1
    return out


def scale_intrinsics(k, sx: float, sy: float | None = None):
    """Intrinsics (..., 3, 3) for the image resized by ``sx`` horizontally, ``sy`` vertically.

    With continuous pixel coordinates (pixel centres at +0.5) resizing is exact scaling:
    fx, cx by sx and fy, cy by sy.
    """
    sy = sx if sy is None else sy
    out = k * 1
    out[..., 0, :] = k[..., 0, :] * sx
    out[..., 1, :] = k[..., 1, :] * sy
    return out


def invert_pose(pose):
    """Inverse of rigid transforms (..., 4, 4) (rotation transposed, not a general inverse):
    the one rigid inverse of the toolkit (numpy or torch)."""
    r = pose[..., :3, :3]
    t = pose[..., :3, 3:]
    rt = r.transpose(-1, -2) if is_torch(pose) else np.swapaxes(r, -1, -2)
    out = pose * 0
    out[..., :3, :3] = rt
    out[..., :3, 3:] = -(rt @ t)
    out[..., 3, 3] = 1
    return out


def look_at(eye, target, up=(0.0, 1.0, 0.0), roll: float = 0.0) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world pose of a camera at ``eye`` (3,) looking at ``target`` (3,).

    The camera's z axis points at the target, its x axis is ``z x up`` (level with the
    ``up`` direction, default world +y), its y axis ``z x x`` (down in the image); then the
    camera turns by ``roll`` radians about its own z axis. Numpy, float64.
    """
    from .rotations import rot_z
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1)
    if roll:
        r = r @ rot_z(roll)
    pose = np.eye(4)
    pose[:3, :3] = r
    pose[:3, 3] = eye
    return pose


def transform_points(matrix, points):
    """Apply a (4, 4) (or (..., 4, 4) broadcastable) transform to points (..., 3).

    The leading dimensions of ``matrix`` broadcast against those of ``points``: (B, 4, 4)
    poses with (B, 3) points give (B, 3), one point per pose.
    """
    return (matrix[..., :3, :3] @ points[..., None])[..., 0] + matrix[..., :3, 3]


def world_to_camera(points_world, cam_to_world):
    """Points (..., 3) in the world -> in the camera of ``cam_to_world`` (4, 4)."""
    return transform_points(invert_pose(cam_to_world), points_world)


def camera_to_world(points_cam, cam_to_world):
    """Points (..., 3) in the camera of ``cam_to_world`` (4, 4) -> world."""
    return transform_points(cam_to_world, points_cam)


def project(points_cam, k):
    """Pinhole projection of OpenCV camera points (..., 3) with K -> pixels (..., 2).

    ``k``: (3, 3), or (..., 3, 3) broadcast over the points' leading dimensions. No check of
    the sign of z: callers test ``points_cam[..., 2] > 0`` themselves (or use
    :func:`in_image`).
    """
    z = points_cam[..., 2:3]
    if is_torch(k) and is_torch(points_cam) and k.dtype != points_cam.dtype:
        dt = torch.promote_types(k.dtype, points_cam.dtype)
        k, points_cam = k.to(dt), points_cam.to(dt)
    if k.ndim == 2:
        uv1 = points_cam @ (k.T if not is_torch(k) else k.transpose(-1, -2))
    else:
        uv1 = (k @ points_cam[..., None])[..., 0]
    return uv1[..., :2] / z


def in_image(points_cam, k, height: float, width: float):
    """(...,) bool: the one visibility rule of the toolkit for a point.

    A point (OpenCV camera frame, (..., 3)) is in the image when it is in front of the camera
    (z > 0: Objectron's depth ``-z_arkit`` is positive) and its pinhole projection with ``k``
    ((3, 3), or (..., 3, 3) broadcast over the points' leading dimensions, e.g. (B, 1, 3, 3)
    for points (B, O, 3)) lies in the ``width`` x ``height`` image, borders included:
    0 <= u <= width and 0 <= v <= height (continuous pixels, centres at +0.5). Numpy or torch.
    """
    front = points_cam[..., 2] > 0
    if is_torch(points_cam):
        ahead = torch.tensor([0.0, 0.0, 1.0], dtype=points_cam.dtype, device=points_cam.device)
        safe = torch.where(front[..., None], points_cam, ahead)
    else:
        safe = np.where(front[..., None], points_cam, np.array([0.0, 0.0, 1.0]))
    uv = project(safe, k)
    u, v = uv[..., 0], uv[..., 1]
    return front & (u >= 0) & (u <= width) & (v >= 0) & (v <= height)


def outside_image(points_cam, k, height: float, width: float):
    """(...,) bool: not :func:`in_image` (behind the camera, z <= 0, or projecting outside
    the image); the evaluation's ignore rule for box centres."""
    return ~in_image(points_cam, k, height, width)


def corner_visibility(keypoints_cam, k, height: float, width: float):
    """Fraction of a box's 8 corners that are :func:`in_image`: the visibility of a box.

    Args:
        keypoints_cam: (..., 9, 3) keypoints (centre first, ignored) or (..., 8, 3) corners,
            OpenCV camera frame, metres.
        k: (3, 3) intrinsics, or (..., 3, 3) per box (leading dimensions of the keypoints').
        height, width: the image size, pixels.

    Returns:
        (...) float64 (numpy; torch: the points' dtype) in [0, 1], k/8 for k corners in view.
    """
    n = keypoints_cam.shape[-2]
    if n not in (8, 9):
        raise ValueError(f"box keypoints must have shape (..., 9, 3) or (..., 8, 3), got "
                         f"{tuple(keypoints_cam.shape)}")
    corners = keypoints_cam[..., n - 8:, :]
    if k.ndim > 2:
        k = k[..., None, :, :]
    inside = in_image(corners, k, height, width)
    if is_torch(inside):
        return inside.to(keypoints_cam.dtype).mean(dim=-1)
    return inside.mean(axis=-1)


def pixel_centers(height: int, width: int, like=None):
    """(H, W, 2) continuous (u, v) coordinates of the pixel centres: (j + 0.5, i + 0.5)."""
    if like is not None and is_torch(like):
        v, u = torch.meshgrid(torch.arange(height, dtype=like.dtype, device=like.device),
                              torch.arange(width, dtype=like.dtype, device=like.device),
                              indexing="ij")
        return torch.stack([u + 0.5, v + 0.5], dim=-1)
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64),
                       indexing="ij")
    return np.stack([u + 0.5, v + 0.5], axis=-1)


def camera_rays(k, height: int, width: int, cam_to_world=None):
    """Rays through the pixel centres of an OpenCV camera.

    Args:
        k: (3, 3) intrinsics in pixels of an image ``height`` x ``width``.
        cam_to_world: optional (4, 4) pose; without it the rays stay in the camera frame.

    Returns:
        origins (H, W, 3) and directions (H, W, 3). The directions have a unit z component in
        the camera frame (as the original NeRF code casts them), so the point at parameter t is
        at camera depth z = t; they are *not* unit vectors.
    """
    uv = pixel_centers(height, width, like=k)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    x = (uv[..., 0] - cx) / fx
    y = (uv[..., 1] - cy) / fy
    if is_torch(k):
        dirs = torch.stack([x, y, torch.ones_like(x)], dim=-1)
        origins = torch.zeros_like(dirs)
    else:
        dirs = np.stack([x, y, np.ones_like(x)], axis=-1)
        origins = np.zeros_like(dirs)
    if cam_to_world is None:
        return origins, dirs
    rot = cam_to_world[:3, :3]
    dirs = dirs @ (rot.T if not is_torch(rot) else rot.transpose(0, 1))
    origins = origins + cam_to_world[:3, 3]
    return origins, dirs

