"""Scene bounds from the cameras and the capture's own points (never from annotated boxes).

World frame of the clip, metres.
"""

from __future__ import annotations

import numpy as np

from ..errors import NerfLocBenchError


def check_poses(clip) -> None:
    """Raise :class:`NerfLocBenchError` naming the first frame with a broken camera.

    Broken: a non-finite pose or intrinsics, a rotation that is not rigid
    (``|R^T R - I| > 1e-3`` or ``det R <= 0``), a bottom row other than (0, 0, 0, 1), or
    non-positive focal lengths.
    """
    c2w = np.asarray(clip.cam_to_world, dtype=np.float64)
    k = np.asarray(clip.intrinsics, dtype=np.float64)
    name = getattr(clip, "clip_id", "?")
    if c2w.ndim != 3 or c2w.shape[1:] != (4, 4):
        raise NerfLocBenchError(f"clip {name}: cam_to_world has shape {c2w.shape}, expected (N, 4, 4)")
    if k.shape != (c2w.shape[0], 3, 3):
        raise NerfLocBenchError(f"clip {name}: intrinsics have shape {k.shape}, expected "
                                f"({c2w.shape[0]}, 3, 3)")
    for i in range(c2w.shape[0]):
        p = c2w[i]
        if not np.isfinite(p).all():
            raise NerfLocBenchError(f"clip {name}: frame {i} has a non-finite camera pose (NaN/inf)")
        r = p[:3, :3]
        err = np.abs(r.T @ r - np.eye(3)).max()
        if err > 1e-3 or np.linalg.det(r) <= 0:
            raise NerfLocBenchError(f"clip {name}: frame {i} has a non-rigid camera rotation "
                                    f"(|R^T R - I| = {err:.3g}, det = {np.linalg.det(r):.3g})")
        if np.abs(p[3] - np.array([0, 0, 0, 1.0])).max() > 1e-6:
            raise NerfLocBenchError(f"clip {name}: frame {i} pose bottom row is {p[3].tolist()}")
        if not np.isfinite(k[i]).all() or k[i, 0, 0] <= 0 or k[i, 1, 1] <= 0:
            raise NerfLocBenchError(f"clip {name}: frame {i} has invalid intrinsics")


def convergence_point(cam_to_world: np.ndarray) -> np.ndarray:
    """(3,) point closest (least squares) to all optical axes of (N, 4, 4) cameras, metres.

    Falls back to the mean camera centre plus 1 m along the mean viewing direction when the
    axes are (nearly) parallel.
    """
    c = cam_to_world[:, :3, 3]
    f = cam_to_world[:, :3, 2]
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    proj = np.eye(3)[None] - f[:, :, None] * f[:, None, :]
    a = proj.sum(0)
    b = (proj @ c[:, :, None]).sum(0)[:, 0]
    if np.linalg.cond(a) > 1e4:
        mf = f.mean(0)
        return c.mean(0) + mf / max(np.linalg.norm(mf), 1e-9)
    p = np.linalg.solve(a, b)
    # must lie in front of the cameras on average
    if np.mean(np.einsum("ij,ij->i", p[None] - c, f)) <= 0:
        mf = f.mean(0)
        return c.mean(0) + mf / max(np.linalg.norm(mf), 1e-9)
    return p


def capture_focus(cam_to_world: np.ndarray) -> tuple[np.ndarray, float]:
    """Where a capture looks and from how far: ``(p*, r)``, the convergence point (3,) of the
    optical axes of (N, 4, 4) OpenCV cameras (:func:`convergence_point`) and the median
    camera distance to it (metres, at least 1 cm). Poses only: never the annotations."""
    c2w = np.asarray(cam_to_world, dtype=np.float64)
    p = convergence_point(c2w)
    r = float(np.median(np.linalg.norm(c2w[:, :3, 3] - p, axis=1)))
    return p, max(r, 1e-2)


def looked_at_points(clip, points: np.ndarray, central: float = 0.6, step: int = 3) -> np.ndarray:
    """Mask (P,) of points seen in front of some camera (every ``step``-th frame) inside the
    central ``central`` fraction of its image (what the cameras look at)."""
    c2w = np.asarray(clip.cam_to_world, dtype=np.float64)
    ks = np.asarray(clip.intrinsics, dtype=np.float64)
    seen = np.zeros(len(points), dtype=bool)
    half_w, half_h = 0.5 * central * clip.width, 0.5 * central * clip.height
    for i in range(0, len(c2w), max(1, step)):
        r, t = c2w[i, :3, :3], c2w[i, :3, 3]
        pc = (points - t) @ r
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = ks[i, 0, 0] * pc[:, 0] / z
            v = ks[i, 1, 1] * pc[:, 1] / z
        seen |= (z > 0) & (np.abs(u + ks[i, 0, 2] - clip.width / 2) < half_w) & \
            (np.abs(v + ks[i, 1, 2] - clip.height / 2) < half_h)
    return seen


def scene_bounds(clip, margin: float = 0.15, percentile: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """The inner scene box (lo (3,), hi (3,)), world metres: where the cameras look.

    Derived only from the cameras and the capture's own points (``points_world`` and the plane
    anchors' origins), never from annotated objects:

    1. ``p*``: the least-squares convergence point of the cameras' optical axes;
       ``r`` = median camera distance to ``p*``.
    2. The capture points within ``r`` of ``p*`` that some camera sees in the central 60 % of
       its image; their ``percentile`` .. ``100 - percentile`` range per axis, united with a
       cube of half size ``0.3 r`` around ``p*``.
    3. Enlarged by ``margin`` of its size on each side.

    Without (8 or more) usable points: a cube of half size ``0.6 r`` around ``p*``.
    """
    check_poses(clip)
    p, r = capture_focus(clip.cam_to_world)
    pts = np.asarray(clip.points_world, dtype=np.float64).reshape(-1, 3)
    planes = np.asarray(clip.plane_transforms, dtype=np.float64).reshape(-1, 4, 4)
    if len(planes):
        pts = np.concatenate([pts, planes[:, :3, 3]], axis=0)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts):
        pts = pts[np.linalg.norm(pts - p, axis=1) < r]
    if len(pts):
        pts = pts[looked_at_points(clip, pts)]
    if len(pts) >= 8:
        lo = np.percentile(pts, percentile, axis=0)
        hi = np.percentile(pts, 100 - percentile, axis=0)
        lo = np.minimum(lo, p - 0.3 * r)
        hi = np.maximum(hi, p + 0.3 * r)
    else:
        lo, hi = p - 0.6 * r, p + 0.6 * r
    size = hi - lo
    return lo - margin * size, hi + margin * size


#: instant-ngp's defaults of ``scale`` and ``offset`` (file units -> its unit cube), which
#: colmap2nerf.py leaves out of transforms.json
NGP_SCALE = 0.33
NGP_OFFSET = 0.5


def aabb_far(source_info: dict | None, center, half_extent) -> float | None:
    """How far beyond the inner box instant-ngp's scene box reaches, in units of the inner
    box's mean half extent (a :class:`~nerflocbench.nerf.field.GridField`'s ``far``), or None
    when the scene has no ``aabb_scale``.

    instant-ngp maps file points ``p`` to ``p * scale + offset`` and models the cube of side
    ``aabb_scale`` centred on (0.5, 0.5, 0.5) of its space (``scale`` 0.33 and ``offset`` 0.5
    when the file has none): in the file's frame a cube of half side
    ``aabb_scale / (2 scale)`` about ``(0.5 - offset) / scale``. The far value returned is the
    largest distance from the inner box's faces to that cube's corners along an axis (at
    least 1). ``center`` and ``half_extent`` (3,) are the inner box, world (file) units."""
    info = source_info or {}
    aabb = info.get("aabb_scale")
    if not isinstance(aabb, (int, float)) or isinstance(aabb, bool) or not aabb > 0:
        return None
    scale = info.get("scale") or NGP_SCALE
    offset = info.get("offset")
    offset = np.full(3, NGP_OFFSET) if offset is None else np.asarray(offset, np.float64)
    centre = (0.5 - offset) / scale
    half = aabb / (2.0 * scale)
    c, h = np.asarray(center, np.float64), np.asarray(half_extent, np.float64)
    reach = np.maximum(np.abs(centre + half - c), np.abs(centre - half - c)) - h
    return max(1.0, float(reach.max()) / float(h.mean()))
