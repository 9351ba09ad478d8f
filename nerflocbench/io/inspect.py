"""Human-readable views of a clip: a text summary and a PNG grid of frames with their boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .clip import Clip
from ..errors import NerfLocBenchError
from ..geometry.boxes import BOX_EDGES as _EDGES

#: Box edges as keypoint index pairs (Objectron order), grouped by the object axis they follow
#: (:data:`nerflocbench.geometry.boxes.BOX_EDGES`: 4 along x, 4 along y, 4 along z).
BOX_EDGES = {axis: tuple((int(a), int(b)) for a, b in _EDGES[4 * i:4 * i + 4])
             for i, axis in enumerate("xyz")}
#: RGB colour of the edges along each object axis (annotated boxes); projected ones are paler.
_AXIS_COLOURS = {"x": (230, 40, 40), "y": (40, 200, 40), "z": (40, 90, 240)}


def clip_summary(clip: Clip) -> str:
    """A multi-line text summary of ``clip``.

    Lists: frame count and decoded size (pixels), whether frames are available, time span (s)
    and frame rate from the timestamps, frame 0's intrinsics (pixels) and whether they vary, the
    camera trajectory length (metres), every object (id, category, full sizes and centre in
    metres, number of annotated frames), and the counts of feature points and planes.
    """
    n = clip.num_frames
    lines = [f"clip {clip.clip_id} ({clip.source_format})" + (f" from {clip.path}" if clip.path else "")]
    lines.append(f"frames: {n}, {clip.width}x{clip.height} px (width x height), "
                 f"video: {'yes' if clip.has_video else 'no (annotation + geometry only)'}")
    ts = np.asarray(clip.timestamps, dtype=np.float64)
    if n:
        span = float(ts[-1] - ts[0]) if n > 1 else 0.0
        fps = (n - 1) / span if n > 1 and span > 0 else float("nan")
        rate = f"{fps:.2f} fps" if np.isfinite(fps) else "fps unknown"
        lines.append(f"time: {ts[0]:.3f} .. {ts[-1]:.3f} s (span {span:.3f} s), {rate}")
        k = clip.intrinsics[0]
        varies = bool(np.ptp(clip.intrinsics.reshape(n, 9), axis=0).max() > 1e-6) if n > 1 else False
        lines.append(f"intrinsics (frame 0): fx={k[0, 0]:.2f} fy={k[1, 1]:.2f} cx={k[0, 2]:.2f} "
                     f"cy={k[1, 2]:.2f} px" + (" (vary across frames)" if varies else
                                              " (same in every frame)"))
    lines.append(f"trajectory: {clip.trajectory_length():.3f} m")
    lines.append(f"objects: {len(clip.objects)}")
    for ob in clip.objects:
        s, t = np.asarray(ob.scale), np.asarray(ob.translation)
        annotated = sum(1 for a in clip.annotations if ob.object_id in a)
        lines.append(f"  id {ob.object_id}: {ob.category}, size {s[0]:.3f} x {s[1]:.3f} x "
                     f"{s[2]:.3f} m, centre ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) m, annotated in "
                     f"{annotated}/{n} frames")
    lines.append(f"points: {len(clip.points_world)} feature points, "
                 f"{len(clip.plane_transforms)} planes")
    return "\n".join(lines)


def _box_pixels(clip: Clip, i: int, object_id: int) -> tuple[np.ndarray | None, bool]:
    """(9, 2) pixels of an object's box in frame ``i`` and whether they are the annotated ones
    (else projected from the world box); ``None`` when the box is behind the camera."""
    ann = clip.annotations[i].get(object_id) if i < len(clip.annotations) else None
    if ann is not None:
        return np.asarray(ann.keypoints_2d, dtype=np.float64), True
    from ..geometry.cameras import world_to_camera
    from .objectron import project_safe
    kc = world_to_camera(clip.object(object_id).keypoints_world(), clip.cam_to_world[i])
    if np.any(kc[:, 2] <= 1e-6):
        return None, False
    return project_safe(kc, clip.intrinsics[i]), False


def draw_clip(clip: Clip, out_png, num_frames: int = 4, max_tile_width: int = 480) -> Path:
    """Draw a grid of ``num_frames`` evenly spaced frames with their boxes into ``out_png``.

    Each tile is the frame (or a blank grey canvas when the clip has no video), scaled to at
    most ``max_tile_width`` pixels wide, with every object's box edges (red along the object's
    x, green y, blue z; thick for annotated keypoints, thin for a box projected from the world
    box where the frame has no annotation), a dot on the centre keypoint and the corner numbers
    1..8. Returns the path written.

    Raises:
        NerfLocBenchError: the PNG cannot be written.
    """
    import cv2
    out_png = Path(out_png)
    n = clip.num_frames
    if n == 0:
        raise NerfLocBenchError(f"clip {clip.clip_id}: no frames to draw")
    count = max(1, min(int(num_frames), n))
    idx = np.unique(np.round(np.linspace(0, n - 1, count)).astype(int))
    s = min(1.0, max_tile_width / float(clip.width))
    tw, th = max(1, int(round(clip.width * s))), max(1, int(round(clip.height * s)))
    tiles = []
    for i in idx:
        if clip.has_video:
            img = cv2.resize(clip.frame(int(i)), (tw, th), interpolation=cv2.INTER_AREA)
        else:
            img = np.full((th, tw, 3), 64, dtype=np.uint8)
        img = np.ascontiguousarray(img)
        for ob in clip.objects:
            px, annotated = _box_pixels(clip, int(i), ob.object_id)
            if px is None or not np.all(np.isfinite(px)) or np.abs(px).max() > 1e6:
                continue
            p = px * s
            thick = 2 if annotated else 1
            for axis, edges in BOX_EDGES.items():
                col = _AXIS_COLOURS[axis] if annotated else tuple(int(c * 0.5 + 100)
                                                                  for c in _AXIS_COLOURS[axis])
                for a, b in edges:
                    cv2.line(img, _pt(p[a]), _pt(p[b]), col, thick, cv2.LINE_AA)
            cv2.circle(img, _pt(p[0]), 4, (255, 255, 0), -1, cv2.LINE_AA)
            for c in range(1, 9):
                cv2.putText(img, str(c), _pt(p[c] + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                            (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(img, f"frame {int(i)}", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    cols = min(4, len(tiles))
    rows = (len(tiles) + cols - 1) // cols
    grid = np.zeros((rows * th, cols * tw, 3), dtype=np.uint8)
    for k, img in enumerate(tiles):
        r, c = divmod(k, cols)
        grid[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = img
    out_png.parent.mkdir(parents=True, exist_ok=True)
    try:
        ok = cv2.imwrite(str(out_png), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    except Exception as exc:
        raise NerfLocBenchError(f"cannot write {out_png}: {exc}") from None
    if not ok:
        raise NerfLocBenchError(f"cannot write {out_png}")
    return out_png


def _pt(p: np.ndarray) -> tuple[int, int]:
    """A continuous pixel position (u, v) -> the integer point OpenCV draws at."""
    return int(np.floor(p[0])), int(np.floor(p[1]))
