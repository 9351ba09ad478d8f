"""The views of a clip that a shard holds: their poses, cameras, sample depths and ground truth.

Per view (see ``data_specs/shard_schema.yaml``):

- the view's pose is a clip frame's pose (every k-th frame, about ``num_views`` per clip,
  :func:`choose_views`), or a jittered pose between two frames (``novel_views``,
  :func:`novel_poses`);
- the fine camera is the frame's intrinsics rescaled to H x W (focal f), the coarse camera the
  same pose with focal f / delta and the same principal point (a wider view), delta = 1.5
  (:func:`view_intrinsics`);
- both streams sample N camera depths t_1..t_N equally spaced in [near, far)
  (:func:`sample_depths`) along rays through the pixel centres with unit camera-z direction;
  the range is the view's own (:func:`sample_range`): centred on the camera depth of the point
  the capture looks at (the least-squares convergence of its optical axes), half-width
  ``focus_halfwidth`` x the median camera distance to it, clipped to the fine frustum's range
  inside the fitted scene bounds; poses and capture points only, never the annotations;
- ``views/up``: the capture's up direction (gravity, ``Clip.world_up``) in the view's camera
  (:func:`view_up`);
- ground truth: the 9 keypoints of every object of the clip in the view's camera frame;
  visibility = fraction of the 8 corners in front of the camera and inside the fine image
  (:func:`~nerflocbench.geometry.cameras.corner_visibility`). Objects out of view stay, with
  visibility 0 (:func:`view_ground_truth`); class ids index the shard's class list
  (:func:`clip_classes`).

The builder (:func:`~nerflocbench.dataset.rendering.build_clip_arrays`) and the tracker
(:mod:`nerflocbench.evaluation.track`) compute every view through these functions, so that a
tracked frame's inputs are those a shard would hold for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import NerfLocBenchError
from ..geometry.cameras import corner_visibility
from ..geometry.conventions import OBJECTRON_CLASSES

if TYPE_CHECKING:
    from .build_config import BuildPreset

__all__ = ["choose_views", "view_intrinsics", "novel_poses", "sample_range", "view_ranges",
           "sample_depths", "view_up", "view_ground_truth", "clip_classes"]


def choose_views(num_frames: int, num_views: int) -> np.ndarray:
    """Indices of about ``num_views`` frames, every k-th with k = max(1, num_frames // num_views)."""
    k = max(1, num_frames // max(1, num_views))
    return np.arange(0, num_frames, k)[:num_views]


def view_intrinsics(k_frame: np.ndarray, frame_w: int, frame_h: int, width: int, height: int,
                    divisor: float) -> tuple[np.ndarray, np.ndarray]:
    """Fine and coarse (3, 3) intrinsics for an H x W view of a frame with intrinsics ``k_frame``.

    Fine: the frame's camera resized to W x H (exact scaling of continuous pixel coordinates).
    Coarse: the fine camera with both focal lengths divided by ``divisor`` (same centre).
    """
    from ..geometry.cameras import scale_intrinsics
    fine = scale_intrinsics(np.asarray(k_frame, np.float64), width / frame_w, height / frame_h)
    coarse = fine.copy()
    coarse[0, 0] /= divisor
    coarse[1, 1] /= divisor
    return fine, coarse


def _jitter_pose(pose: np.ndarray, rng: np.random.Generator, metres: float, degrees: float):
    from scipy.spatial.transform import Rotation
    out = pose.copy()
    rot = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(degrees) / np.sqrt(3)).as_matrix()
    out[:3, :3] = pose[:3, :3] @ rot
    out[:3, 3] = pose[:3, 3] + rng.normal(size=3) * metres / np.sqrt(3)
    return out


def novel_poses(cam_to_world: np.ndarray, count: int, rng: np.random.Generator,
                metres: float, degrees: float) -> tuple[list[np.ndarray], list[int]]:
    """``count`` novel observation poses inside the region the capture's cameras covered.

    Each: a random frame i and a frame j at most a quarter of the clip away, a pose
    interpolated between them at a uniform fraction (centres linearly, rotations by slerp),
    then jittered (``metres``, ``degrees`` rms). Returns the (4, 4) OpenCV poses and, per pose,
    the nearer source frame (whose intrinsics it uses). Deterministic for a given ``rng``.
    """
    from scipy.spatial.transform import Rotation, Slerp
    n = len(cam_to_world)
    reach = max(1, n // 4)
    poses, sources = [], []
    for _ in range(count):
        i = int(rng.integers(0, n))
        j = int(np.clip(i + rng.integers(-reach, reach + 1), 0, n - 1))
        s = float(rng.uniform())
        a, b = np.asarray(cam_to_world[i]), np.asarray(cam_to_world[j])
        pose = np.eye(4)
        rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
        pose[:3, :3] = Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
        pose[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
        poses.append(_jitter_pose(pose, rng, metres, degrees))
        sources.append(i if s < 0.5 else j)
    return poses, sources


def sample_range(bounds, focus, radius: float, pose: np.ndarray, k_fine: np.ndarray,
                 height: int, width: int, halfwidth: float, min_near: float = 0.05
                 ) -> tuple[float, float]:
    """(near, far) camera depths (metres) of one view's samples.

    ``[z* - h, z* + h]`` with z* the camera depth of ``focus`` (the capture's convergence
    point, :func:`~nerflocbench.nerf.capture_focus`) and ``h = halfwidth * radius`` (the
    median camera distance to it), intersected with the fine frustum's depth range inside
    ``bounds`` (:func:`~nerflocbench.nerf.near_far_for_view`); near >= ``min_near``. A view
    that does not face the focus point (or whose intersection is under a quarter of h) keeps
    the frustum range. Camera poses and capture points only: moving an annotation changes
    nothing.
    """
    from ..geometry.cameras import invert_pose
    from ..nerf import near_far_for_view
    lo_b, hi_b = near_far_for_view(bounds, pose, k_fine, height, width, min_near)
    w2c = invert_pose(np.asarray(pose, np.float64))
    z = float(w2c[2, :3] @ np.asarray(focus, np.float64) + w2c[2, 3])
    h = halfwidth * float(radius)
    near, far = max(z - h, lo_b, min_near), min(z + h, hi_b)
    if z <= min_near or far - near < 0.25 * h:
        return lo_b, hi_b
    return near, far


def view_ranges(clip, bounds, poses, ks, preset: BuildPreset) -> np.ndarray:
    """(V, 2) sample ranges (near, far), metres of camera depth, of views of ``clip`` with
    (4, 4) ``poses`` and (fine, coarse) intrinsics ``ks``, by ``preset.sample_range``:
    ``focus`` (per view, :func:`sample_range`) or ``scene`` (schema v1's rule: one range
    for every view, the union of the coarse frustums inside ``bounds``). Views i get
    ``t = linspace(near_i, far_i, N, endpoint=False)``."""
    from ..nerf import capture_focus, near_far_for_view
    if preset.sample_range == "focus":
        focus, radius = capture_focus(clip.cam_to_world)
        return np.array([sample_range(bounds, focus, radius, p, kf, preset.height,
                                      preset.width, preset.focus_halfwidth)
                         for p, (kf, _) in zip(poses, ks)]).reshape(-1, 2)
    if preset.sample_range == "scene":
        nf = np.array([near_far_for_view(bounds, p, kc, preset.height, preset.width)
                       for p, (_, kc) in zip(poses, ks)]).reshape(-1, 2)
        nf[:] = nf[:, 0].min(), nf[:, 1].max()
        return nf
    raise NerfLocBenchError(f"unknown sample_range rule {preset.sample_range!r}; choose focus "
                            f"or scene")


def sample_depths(near: float, far: float, num_samples: int) -> np.ndarray:
    """(N,) float64 camera depths (metres) of one view's samples: ``num_samples`` equally
    spaced from ``near``, the last one a spacing short of ``far`` (``endpoint=False``: each
    sample starts a segment of the range)."""
    return np.linspace(near, far, num_samples, endpoint=False)


def view_up(clip, pose: np.ndarray) -> np.ndarray:
    """(3,) float64: the capture's up direction (``clip.world_up()``, unit, world frame) in the
    camera frame of the (4, 4) camera-to-world ``pose``."""
    return np.asarray(pose)[:3, :3].T @ clip.world_up()


def view_ground_truth(clip, pose: np.ndarray, k_fine: np.ndarray,
                      preset: BuildPreset) -> tuple[np.ndarray, np.ndarray]:
    """Every object's (O, 9, 3) keypoints in the camera of ``pose`` (metres, Objectron order)
    and (O,) visibility in the fine H x W image."""
    from ..geometry.cameras import world_to_camera
    if not clip.objects:
        return np.zeros((0, 9, 3)), np.zeros(0)
    cam = world_to_camera(np.stack([obj.keypoints_world() for obj in clip.objects]), pose)
    return cam, corner_visibility(cam, k_fine, preset.height, preset.width)


def clip_classes(clip) -> tuple[list[str], list[int]]:
    """The shard's class list (the nine Objectron classes, then any other category of the
    clip in order of appearance) and each object's index into it."""
    classes = list(OBJECTRON_CLASSES)
    for obj in clip.objects:
        if obj.category not in classes:
            classes.append(obj.category)
    return classes, [classes.index(obj.category) for obj in clip.objects]
