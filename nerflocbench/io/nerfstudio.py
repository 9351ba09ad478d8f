"""nerfstudio scenes (``transforms.json`` + images + an ``objects.json`` sidecar) -> :class:`Clip`.

``transforms.json``: intrinsics ``fl_x, fl_y, cx, cy, w, h`` (pixels; global, or per frame
overriding the global ones), ``frames[].file_path`` (relative to the scene folder, or absolute),
``frames[].transform_matrix`` (4x4 camera-to-world in OpenGL axes: x right, y up, z backwards;
converted with :func:`~nerflocbench.geometry.cameras.opengl_to_opencv_pose`), optional
``ply_file_path`` (points -> ``Clip.points_world``, read with trimesh). Distortion is ignored.
nerfstudio stores no capture times: ``Clip.timestamps`` are the frame indices (``frames[].time``
where given).

``objects.json`` (optional; schema ``data_specs/nerfstudio_objects.schema.json``):
``{"objects": [{"id", "category", "rotation" (3x3 row-major object->world), "translation" (3,),
"scale" (3, full sizes)}]}`` in the same world frame, metres. Annotations are computed per frame
by projecting the world boxes: keypoints_3d in the OpenCV camera frame, keypoints_2d in pixels,
visibility = fraction of the 8 corners in front of the camera and inside the image.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .clip import Clip, ClipFormatError, ClipObject, FrameAnnotation
from ..errors import NerfLocBenchError
from ..geometry.cameras import opengl_to_opencv_pose, world_to_camera
from .objectron import (OBJECTRON_CLASSES, _world_keypoints, box_visibility, nearest_rotation,
                        project_safe)

TRANSFORMS_NAME = "transforms.json"
OBJECTS_NAME = "objects.json"
SCHEMA_NAME = "nerfstudio_objects.schema.json"


def _load_json(path: Path, name: str) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise ClipFormatError(f"clip {name}: cannot read {path}: {exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ClipFormatError(f"clip {name}: {path} is not valid JSON: {exc}") from None


def read_objects_json(path: Path | str, clip_name: str = "?") -> list[ClipObject]:
    """Read and validate an ``objects.json`` sidecar -> objects (world frame, metres).

    Raises:
        ClipFormatError: invalid JSON, a schema violation (the message names the first), duplicate
            ids, a singular rotation.
    """
    from ..schemas import first_problem
    path = Path(path)
    data = _load_json(path, clip_name)
    problem = first_problem(data, SCHEMA_NAME)
    if problem:
        raise ClipFormatError(f"clip {clip_name}: {path.name} does not follow {SCHEMA_NAME}: "
                              f"{problem}")
    objects: list[ClipObject] = []
    for j, o in enumerate(data["objects"]):
        rot = np.asarray(o["rotation"], dtype=np.float64)
        if np.linalg.svd(rot, compute_uv=False).min() < 1e-6:
            raise ClipFormatError(f"clip {clip_name}: {path.name} objects[{j}] has a singular "
                                  f"rotation")
        if any(p.object_id == o["id"] for p in objects):
            raise ClipFormatError(f"clip {clip_name}: {path.name} object id {o['id']} appears "
                                  f"twice")
        cat = o["category"]
        if cat not in OBJECTRON_CLASSES:
            warnings.warn(f"clip {clip_name}: object {o['id']} has category {cat!r}, not an "
                          f"Objectron class: using 'unknown'", stacklevel=3)
            cat = "unknown"
        objects.append(ClipObject(object_id=int(o["id"]), category=cat,
                                  rotation=nearest_rotation(rot),
                                  translation=np.asarray(o["translation"], dtype=np.float64),
                                  scale=np.asarray(o["scale"], dtype=np.float64)))
    return objects


# ---------------------------------------------------------------------------------- the scene
def _number(d: dict, key: str, fallback: dict, where: str, name: str) -> float:
    v = d.get(key, fallback.get(key))
    if v is None:
        raise ClipFormatError(f"clip {name}: {where} has no {key!r} (nor does the file)")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ClipFormatError(f"clip {name}: {where} {key!r} is {v!r}, not a finite number")
    return float(v)


def read_nerfstudio(folder: Path | str) -> Clip:
    """Read a nerfstudio scene folder (``transforms.json``, images, optional ``objects.json``).

    Returns:
        A :class:`Clip` (``source_format="nerfstudio"``) with frames read lazily from the image
        files (``cv2.imread``, BGR -> RGB), ``intrinsics`` (N, 3, 3) pixels, ``cam_to_world``
        (N, 4, 4) OpenCV axes, annotations from the projected world boxes.

    Raises:
        ClipFormatError: a missing or malformed file, images of the wrong size, bad values.
    """
    folder = Path(folder)
    if folder.is_file() and folder.name == TRANSFORMS_NAME:
        folder = folder.parent
    name = folder.name
    try:
        return _read_nerfstudio(folder, name)
    except (ClipFormatError, MemoryError):
        raise
    except NerfLocBenchError as exc:
        raise ClipFormatError(f"clip {name}: {exc}") from None
    except Exception as exc:
        raise ClipFormatError(f"clip {name}: unreadable nerfstudio scene "
                              f"({type(exc).__name__}: {exc})") from None


def _read_nerfstudio(folder: Path, name: str) -> Clip:
    tpath = folder / TRANSFORMS_NAME
    if not tpath.is_file():
        raise ClipFormatError(f"clip {name}: missing {tpath}")
    meta = _load_json(tpath, name)
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or \
            not meta["frames"]:
        raise ClipFormatError(f"clip {name}: {TRANSFORMS_NAME} needs a non-empty 'frames' list")
    n = len(meta["frames"])
    intrinsics = np.zeros((n, 3, 3))
    c2w = np.zeros((n, 4, 4))
    timestamps = np.arange(n, dtype=np.float64)
    files: list[Path] = []
    size = None
    for i, fr in enumerate(meta["frames"]):
        where = f"frames[{i}]"
        if not isinstance(fr, dict):
            raise ClipFormatError(f"clip {name}: {TRANSFORMS_NAME} {where} is not an object")
        fx, fy, cx, cy = (_number(fr, k, meta, where, name) for k in ("fl_x", "fl_y", "cx", "cy"))
        w, h = (_number(fr, k, meta, where, name) for k in ("w", "h"))
        if not (fx > 0 and fy > 0 and w >= 1 and h >= 1 and w == int(w) and h == int(h)):
            raise ClipFormatError(f"clip {name}: {where} has invalid intrinsics or size "
                                  f"(fl_x={fx}, fl_y={fy}, w={w}, h={h})")
        if size is None:
            size = (int(w), int(h))
        elif size != (int(w), int(h)):
            raise ClipFormatError(f"clip {name}: {where} is {int(w)}x{int(h)}, frame 0 is "
                                  f"{size[0]}x{size[1]}: all frames must share one size")
        intrinsics[i] = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
        try:
            m = np.asarray(fr.get("transform_matrix"), dtype=np.float64)
        except (TypeError, ValueError):
            m = np.zeros(0)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ClipFormatError(f"clip {name}: {where} transform_matrix must be a finite 4x4 "
                                  f"matrix")
        if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise ClipFormatError(f"clip {name}: {where} transform_matrix's last row is "
                                  f"{m[3].tolist()}, not [0, 0, 0, 1]")
        c2w[i] = opengl_to_opencv_pose(m)
        if "time" in fr:
            timestamps[i] = _number(fr, "time", {}, where, name)
        fp = fr.get("file_path")
        if not isinstance(fp, str) or not fp:
            raise ClipFormatError(f"clip {name}: {where} has no file_path")
        p = Path(fp) if Path(fp).is_absolute() else folder / fp
        if not p.is_file():
            raise ClipFormatError(f"clip {name}: {where} image {p} does not exist")
        files.append(p)
    width, height = size

    objects: list[ClipObject] = []
    if (folder / OBJECTS_NAME).exists():
        objects = read_objects_json(folder / OBJECTS_NAME, name)

    annotations = []
    world = {ob.object_id: _world_keypoints(ob.rotation, ob.translation, ob.scale)
             for ob in objects}
    for i in range(n):
        per = {}
        for ob in objects:
            kc = world_to_camera(world[ob.object_id], c2w[i])
            kp2 = project_safe(kc, intrinsics[i])
            per[ob.object_id] = FrameAnnotation(
                keypoints_2d=kp2, keypoints_3d=kc,
                visibility=box_visibility(kc[1:], intrinsics[i], width, height))
        annotations.append(per)

    points = np.zeros((0, 3))
    ply = meta.get("ply_file_path")
    if ply:
        points = _read_ply(folder / ply if not Path(ply).is_absolute() else Path(ply), name)

    reader = _ImageFrames(files, (width, height), name)
    return Clip(clip_id=name, width=width, height=height, intrinsics=intrinsics,
                cam_to_world=c2w, timestamps=timestamps, objects=objects,
                annotations=annotations, points_world=points, source_format="nerfstudio",
                path=str(folder), frame_reader=reader, up_world=mean_camera_up(c2w))


def mean_camera_up(cam_to_world: np.ndarray) -> np.ndarray:
    """(3,) unit mean of the cameras' up axes (-y of OpenCV cameras) in the world frame: the
    scene's up for a hand-held capture whose world frame has no gravity axis (nerfstudio
    scenes), as nerfstudio's "up" orientation assumes. Poses only."""
    up = -np.asarray(cam_to_world, dtype=np.float64)[:, :3, 1].mean(axis=0)
    n = float(np.linalg.norm(up))
    return up / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])


def _read_ply(path: Path, name: str) -> np.ndarray:
    """(P, 3) float64 vertices of a point-cloud file, metres (world frame of the scene)."""
    if not path.is_file():
        raise ClipFormatError(f"clip {name}: ply_file_path {path} does not exist")
    try:
        import trimesh
    except ImportError:  # pragma: no cover - core dependency
        warnings.warn(f"clip {name}: trimesh is not installed, ignoring {path}")
        return np.zeros((0, 3))
    try:
        geom = trimesh.load(str(path), process=False)
        pts = np.asarray(geom.vertices, dtype=np.float64).reshape(-1, 3)
    except Exception as exc:
        raise ClipFormatError(f"clip {name}: cannot read points from {path}: {exc}") from None
    if not np.all(np.isfinite(pts)):
        raise ClipFormatError(f"clip {name}: {path} has non-finite points")
    return pts


class _ImageFrames:
    """``frame_reader`` over image files: frame i -> (H, W, 3) uint8 RGB, read on demand."""

    def __init__(self, files: list[Path], size: tuple[int, int], clip_name: str):
        self.files = files
        self.size = size
        self.clip_name = clip_name

    def __call__(self, i: int) -> np.ndarray:
        import cv2
        p = self.files[int(i)]
        try:
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        except Exception as exc:
            raise ClipFormatError(f"clip {self.clip_name}: cannot read image {p}: {exc}") from None
        if bgr is None:
            raise ClipFormatError(f"clip {self.clip_name}: cannot decode image {p}")
        w, h = self.size
        if bgr.shape[:2] != (h, w):
            raise ClipFormatError(f"clip {self.clip_name}: image {p} is {bgr.shape[1]}x"
                                  f"{bgr.shape[0]}, transforms.json says {w}x{h}")
        return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
