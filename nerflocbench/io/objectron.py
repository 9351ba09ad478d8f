"""Objectron clips: ``geometry.pbdata`` + ``annotation.pbdata`` (+ ``video.MOV``) <-> :class:`Clip`.

Reading converts once, at this edge, from Objectron conventions to the toolkit's (see
``shared/OBJECTRON_FORMAT.md`` and :mod:`nerflocbench.geometry.cameras`):

- ``Clip.intrinsics[i]`` (3, 3): exact portrait K from the frame's landscape ``ARCamera
  .intrinsics`` (fx' = fy, fy' = fx, cx' = H_l - cy, cy' = cx), times ``W_p / H_l`` where ``W_p``
  is the decoded portrait width (``H_l`` itself when read without video).
- ``Clip.cam_to_world[i]`` (4, 4): ``ARCamera.transform @ ARKIT_TO_OPENCV`` (OpenCV axes).
- keypoints: ``point_2d`` times the portrait size (pixels), ``point_3d`` from ARKit camera axes to
  OpenCV (x_cv = y_ark, y_cv = x_ark, z_cv = -z_ark), ordered by ``AnnotatedKeyPoint.id``.

Every problem with the files raises :class:`ClipFormatError` naming the clip; no other exception
type leaves :func:`read_clip` (protobuf ``DecodeError``, ``struct.error``, OpenCV errors, numpy
errors are all wrapped).
"""

from __future__ import annotations

import struct
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from .clip import Clip, ClipFormatError, ClipObject, FrameAnnotation
from ..errors import NerfLocBenchError
from ..geometry.cameras import (ARKIT_TO_OPENCV, arkit_to_opencv_points, corner_visibility,
                                landscape_intrinsics, portrait_intrinsics)
from ..geometry.conventions import OBJECTRON_CLASSES
from ..geometry.rotations import nearest_rotation

VIDEO_NAME = "video.MOV"
GEOMETRY_NAME = "geometry.pbdata"
ANNOTATION_NAME = "annotation.pbdata"

# Near/far planes of the projection matrices written by :func:`write_objectron_clip`, metres.
_NEAR, _FAR = 0.001, 1000.0


def _pb():
    """The generated protobuf modules (imported lazily so ``import nerflocbench.io`` is cheap)."""
    from ._proto import a_r_capture_metadata_pb2 as ar
    from ._proto import annotation_data_pb2 as ann
    from ._proto import object_pb2 as obj
    return ar, ann, obj


# ---------------------------------------------------------------------------- low-level parsing
def parse_geometry(data: bytes, clip_name: str = "?") -> list:
    """Split a ``geometry.pbdata`` into ``ARFrame`` messages.

    Args:
        data: the file's bytes: repeated ``[uint32 little-endian length][ARFrame bytes]``.

    Raises:
        ClipFormatError: truncated prefix or message, length past the end, undecodable bytes,
            empty file.
    """
    ar, _, _ = _pb()
    from google.protobuf.message import DecodeError
    frames = []
    off, size = 0, len(data)
    if size == 0:
        raise ClipFormatError(f"clip {clip_name}: {GEOMETRY_NAME} is empty")
    while off < size:
        if off + 4 > size:
            raise ClipFormatError(f"clip {clip_name}: {GEOMETRY_NAME} truncated: {size - off} "
                                  f"trailing bytes after ARFrame {len(frames)}, no room for a "
                                  f"uint32 length prefix")
        (n,) = struct.unpack_from("<I", data, off)
        if off + 4 + n > size:
            hint = _varint_hint(data, off)
            raise ClipFormatError(f"clip {clip_name}: {GEOMETRY_NAME}: ARFrame {len(frames)} at "
                                  f"byte {off} claims {n} bytes, past the end of the file "
                                  f"({size} bytes){hint}")
        msg = ar.ARFrame()
        try:
            msg.ParseFromString(data[off + 4:off + 4 + n])
        except (DecodeError, ValueError, RuntimeError, TypeError) as exc:
            raise ClipFormatError(f"clip {clip_name}: {GEOMETRY_NAME}: ARFrame {len(frames)} at "
                                  f"byte {off} cannot be decoded ({exc})") from None
        frames.append(msg)
        off += 4 + n
    return frames


def _varint_hint(data: bytes, off: int) -> str:
    """A hint for the error message if the bytes at ``off`` look varint-delimited."""
    n, shift, i = 0, 0, off
    while i < len(data) and i < off + 5:
        b = data[i]
        n |= (b & 0x7F) << shift
        shift += 7
        i += 1
        if not b & 0x80:
            if 0 < n <= len(data) - i:
                return (" (it looks varint-length-delimited; Objectron geometry uses uint32 "
                        "little-endian length prefixes)")
            break
    return " (truncated file or wrong framing)"


def parse_annotation(data: bytes, clip_name: str = "?"):
    """Parse an ``annotation.pbdata`` (one ``Sequence`` message, no prefix).

    Raises:
        ClipFormatError: undecodable bytes.
    """
    _, ann, _ = _pb()
    from google.protobuf.message import DecodeError
    seq = ann.Sequence()
    try:
        seq.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError, TypeError) as exc:
        raise ClipFormatError(f"clip {clip_name}: {ANNOTATION_NAME} cannot be decoded as a "
                              f"Sequence ({exc})") from None
    return seq


def _floats(values, n: int, what: str, clip_name: str) -> np.ndarray:
    arr = np.asarray(list(values), dtype=np.float64)
    if arr.shape != (n,):
        raise ClipFormatError(f"clip {clip_name}: {what} has {arr.size} values, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise ClipFormatError(f"clip {clip_name}: {what} has non-finite values")
    return arr


# ------------------------------------------------------------------------------------ reading
def _category(obj_category: str, fixed: str | None, folder: Path, clip_name: str,
              object_id: int) -> str:
    if fixed is not None:
        return fixed
    if obj_category in OBJECTRON_CLASSES:
        return obj_category
    for part in reversed(folder.resolve().parts):
        if part in OBJECTRON_CLASSES:
            return part
    warnings.warn(f"clip {clip_name}: object {object_id} has category {obj_category!r}, not an "
                  f"Objectron class, and no class names the folder: using 'unknown'", stacklevel=3)
    return "unknown"


def _locate(path: Path, clip_id: str | None) -> tuple[Path, Path, Path, str, str | None]:
    """(video, geometry, annotation, clip name, fixed category or None) of a clip."""
    if clip_id is not None:
        cid = clip_id.strip().strip("/")
        parts = cid.split("/")
        if len(parts) != 3 or not all(parts):
            raise ClipFormatError(f"clip {clip_id}: a clip id looks like 'chair/batch-24/33'")
        vdir = path / "videos" / cid
        ann = path / "annotations" / parts[0] / parts[1] / (parts[2] + ".pbdata")
        cls = parts[0]
        if cls not in OBJECTRON_CLASSES:
            warnings.warn(f"clip {cid}: class {cls!r} is not one of the nine Objectron classes",
                          stacklevel=3)
        return vdir / VIDEO_NAME, vdir / GEOMETRY_NAME, ann, cid, cls
    # A folder of the public layout given directly: <root>/videos/<class>/batch-i/j
    if not (path / ANNOTATION_NAME).exists() and len(path.parts) >= 4 and \
            path.parts[-4] == "videos":
        root = path.parents[3]
        return _locate(root, "/".join(path.parts[-3:]))
    return path / VIDEO_NAME, path / GEOMETRY_NAME, path / ANNOTATION_NAME, path.name, None


def read_objectron(path: Path | str, clip_id: str | None = None, video: bool = True) -> Clip:
    """Read an Objectron clip (standalone folder, or ``clip_id`` under the public layout root).

    Args:
        path: a clip folder holding ``video.MOV``, ``geometry.pbdata``, ``annotation.pbdata``;
            or, with ``clip_id`` (e.g. ``"chair/batch-24/33"``), the root holding ``videos/`` and
            ``annotations/``.
        clip_id: see ``path``.
        video: read the video too; ``False`` reads annotation and geometry alone (no frames;
            intrinsics and pixels refer to the full portrait size W_p = H_l, H_p = W_l).

    Returns:
        The :class:`Clip` (``source_format="objectron"``).

    Raises:
        ClipFormatError: missing files, malformed bytes, inconsistent counts, bad values.
    """
    path = Path(path)
    vpath, gpath, apath, name, fixed = _locate(path, clip_id)
    try:
        return _read(path, vpath, gpath, apath, name, fixed, video)
    except (ClipFormatError, MemoryError):
        raise
    except NerfLocBenchError as exc:
        raise ClipFormatError(f"clip {name}: {exc}") from None
    except Exception as exc:  # anything unforeseen is still a format problem of this clip
        raise ClipFormatError(f"clip {name}: unreadable ({type(exc).__name__}: {exc})") from None


def _read_bytes(p: Path, what: str, name: str) -> bytes:
    if not p.is_file():
        raise ClipFormatError(f"clip {name}: missing {what} {p}")
    try:
        return p.read_bytes()
    except OSError as exc:
        raise ClipFormatError(f"clip {name}: cannot read {what} {p}: {exc}") from None


#: The hint of a missing video's error, in the API's words (the command line says its own
#: option instead: ``nerflocbench.cli.cli_message``).
NO_VIDEO_HINT = " (pass video=False to read annotation and geometry alone)"


def _read(folder: Path, vpath: Path, gpath: Path, apath: Path, name: str, fixed: str | None,
          video: bool) -> Clip:
    if video and not vpath.is_file():
        raise ClipFormatError(f"clip {name}: missing video {vpath}{NO_VIDEO_HINT}")
    arframes = parse_geometry(_read_bytes(gpath, "geometry", name), name)
    seq = parse_annotation(_read_bytes(apath, "annotation", name), name)
    n = len(arframes)

    # ------------------------------------------------------------------ cameras
    k_land = np.zeros((n, 3, 3))
    transforms = np.zeros((n, 4, 4))
    timestamps = np.zeros(n)
    res = None
    for i, fr in enumerate(arframes):
        if not fr.HasField("camera"):
            raise ClipFormatError(f"clip {name}: ARFrame {i} has no camera")
        cam = fr.camera
        transforms[i] = _floats(cam.transform, 16, f"ARFrame {i} camera.transform",
                                name).reshape(4, 4)
        if not np.allclose(transforms[i, 3], [0, 0, 0, 1], atol=1e-3):
            raise ClipFormatError(f"clip {name}: ARFrame {i} camera.transform's last row is "
                                  f"{transforms[i, 3].tolist()}, not [0, 0, 0, 1]")
        k = _floats(cam.intrinsics, 9, f"ARFrame {i} camera.intrinsics", name).reshape(3, 3)
        if not np.allclose(k[2], [0, 0, 1], atol=1e-3):
            raise ClipFormatError(f"clip {name}: ARFrame {i} camera.intrinsics' last row is "
                                  f"{k[2].tolist()}, not [0, 0, 1]")
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            raise ClipFormatError(f"clip {name}: ARFrame {i} has non-positive focal lengths "
                                  f"fx={k[0, 0]} fy={k[1, 1]}")
        k_land[i] = k
        r = (int(cam.image_resolution_width), int(cam.image_resolution_height))
        if r[0] <= 0 or r[1] <= 0:
            raise ClipFormatError(f"clip {name}: ARFrame {i} has image resolution {r[0]}x{r[1]}")
        if res is None:
            res = r
        elif r != res:
            raise ClipFormatError(f"clip {name}: ARFrame {i} image resolution {r[0]}x{r[1]} "
                                  f"differs from frame 0's {res[0]}x{res[1]}")
        ts = float(fr.timestamp)
        if not np.isfinite(ts):
            raise ClipFormatError(f"clip {name}: ARFrame {i} timestamp is not finite")
        timestamps[i] = ts
    w_land, h_land = res

    # -------------------------------------------------------------------- video
    frame_reader = frame_iterator = None
    width, height = h_land, w_land  # implied portrait size
    if video:
        from .video import VideoFrames, probe_video
        dw, dh, count = probe_video(vpath, name)
        if count != n:
            raise ClipFormatError(f"clip {name}: video has {count} frames, geometry has {n} "
                                  f"ARFrames")
        rotate = _is_landscape(dw, dh, w_land, h_land, name)
        width, height = (dh, dw) if rotate else (dw, dh)
        sx, sy = width / h_land, height / w_land
        if abs(sx - sy) * max(h_land, w_land) > 1.0 + 1e-9:  # more than a pixel of rounding
            raise ClipFormatError(f"clip {name}: decoded portrait frames {width}x{height} are not "
                                  f"a uniform resize of {h_land}x{w_land}")
        frames = VideoFrames(vpath, n, rotate, (width, height), name)
        frame_reader, frame_iterator = frames, frames.iter_frames
    scale = width / h_land
    intrinsics = portrait_intrinsics(k_land, float(h_land), scale)
    cam_to_world = transforms @ ARKIT_TO_OPENCV

    # ------------------------------------------------------------------ objects
    objects: list[ClipObject] = []
    known_ids = set()
    for j, ob in enumerate(seq.objects):
        oid = int(ob.id)
        what = f"object {oid}"
        rot = _floats(ob.rotation, 9, f"{what} rotation", name).reshape(3, 3)
        trans = _floats(ob.translation, 3, f"{what} translation", name)
        sc = _floats(ob.scale, 3, f"{what} scale", name)
        known_ids.add(oid)
        if np.any(sc <= 0):
            warnings.warn(f"clip {name}: skipping object {oid} with non-positive scale "
                          f"{sc.tolist()}", stacklevel=3)
            continue
        if np.linalg.svd(rot, compute_uv=False).min() < 1e-6:
            raise ClipFormatError(f"clip {name}: {what} rotation is singular")
        if any(o.object_id == oid for o in objects):
            raise ClipFormatError(f"clip {name}: object id {oid} appears twice")
        cat = _category(ob.category, fixed, folder, name, oid)
        objects.append(ClipObject(object_id=oid, category=cat, rotation=nearest_rotation(rot),
                                  translation=trans, scale=sc))
    kept = {o.object_id for o in objects}

    # -------------------------------------------------------------- annotations
    if len(seq.frame_annotations) != n:
        raise ClipFormatError(f"clip {name}: annotation has {len(seq.frame_annotations)} frame "
                              f"annotations, geometry has {n} ARFrames")
    annotations: list[dict[int, FrameAnnotation]] = []
    for i, fa in enumerate(seq.frame_annotations):
        if int(fa.frame_id) != i:
            raise ClipFormatError(f"clip {name}: frame annotation {i} has frame_id {fa.frame_id}")
        per: dict[int, FrameAnnotation] = {}
        for oa in fa.annotations:
            oid = int(oa.object_id)
            if oid not in known_ids:
                raise ClipFormatError(f"clip {name}: frame {i} annotates object {oid}, which the "
                                      f"Sequence does not define")
            if oid not in kept:
                continue
            if oid in per:
                raise ClipFormatError(f"clip {name}: frame {i} annotates object {oid} twice")
            kps = sorted(oa.keypoints, key=lambda kp: kp.id)
            ids = [int(kp.id) for kp in kps]
            if ids != list(range(9)):
                raise ClipFormatError(f"clip {name}: frame {i} object {oid} keypoint ids are "
                                      f"{ids}, expected 0..8")
            p2 = np.array([[kp.point_2d.x, kp.point_2d.y] for kp in kps], dtype=np.float64)
            p3 = np.array([[kp.point_3d.x, kp.point_3d.y, kp.point_3d.z] for kp in kps],
                          dtype=np.float64)
            vis = float(oa.visibility)
            if not (np.all(np.isfinite(p2)) and np.all(np.isfinite(p3)) and np.isfinite(vis)):
                raise ClipFormatError(f"clip {name}: frame {i} object {oid} has non-finite "
                                      f"keypoints or visibility")
            per[oid] = FrameAnnotation(keypoints_2d=p2 * np.array([width, height], dtype=float),
                                       keypoints_3d=arkit_to_opencv_points(p3),
                                       visibility=vis)
        annotations.append(per)

    # ------------------------------------------------------------ points, planes
    points_world = _points(arframes, name)
    plane_transforms = _planes(arframes, name)

    if not np.all(np.isfinite(cam_to_world)) or not np.all(np.isfinite(intrinsics)):
        raise ClipFormatError(f"clip {name}: non-finite poses or intrinsics")
    return Clip(clip_id=name, width=int(width), height=int(height), intrinsics=intrinsics,
                cam_to_world=cam_to_world, timestamps=timestamps, objects=objects,
                annotations=annotations, points_world=points_world,
                plane_transforms=plane_transforms, source_format="objectron",
                path=str(folder if fixed is None else folder / "videos" / name),
                frame_reader=frame_reader, frame_iterator=frame_iterator)


def _is_landscape(dw: int, dh: int, w_land: int, h_land: int, name: str) -> bool:
    """Whether decoded frames ``dw`` x ``dh`` are landscape (to be turned) or portrait."""
    if w_land == h_land:  # square: cannot tell, take as stored
        return False
    aspect, land, port = dw / dh, w_land / h_land, h_land / w_land
    tol = 2.0 / min(dw, dh)  # rounding of a resize
    if abs(aspect - land) <= tol * land:
        return True
    if abs(aspect - port) <= tol * port:
        return False
    raise ClipFormatError(f"clip {name}: decoded frames are {dw}x{dh}, neither the landscape "
                          f"{w_land}x{h_land} nor the portrait {h_land}x{w_land} shape")


def _points(arframes, name: str) -> np.ndarray:
    """(P, 3) raw feature points of all frames; last estimate per identifier where ids exist."""
    by_id: dict[int, np.ndarray] = {}
    anonymous = []
    for i, fr in enumerate(arframes):
        if not fr.HasField("raw_feature_points"):
            continue
        pc = fr.raw_feature_points
        pts = np.array([[p.x, p.y, p.z] for p in pc.point], dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(pts)):
            raise ClipFormatError(f"clip {name}: ARFrame {i} has non-finite feature points")
        ids = list(pc.identifier)
        if ids and len(ids) != len(pts):
            raise ClipFormatError(f"clip {name}: ARFrame {i} has {len(pts)} feature points but "
                                  f"{len(ids)} identifiers")
        if ids:
            for pid, p in zip(ids, pts):
                by_id[int(pid)] = p  # dicts keep first-insertion order; the value is the latest
        else:
            anonymous.append(pts)
    parts = ([np.array(list(by_id.values())).reshape(-1, 3)] if by_id else []) + anonymous
    return np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))


def _planes(arframes, name: str) -> np.ndarray:
    """(A, 4, 4) plane-to-world transforms, one per plane identifier (its last estimate)."""
    by_id: dict[str, np.ndarray] = {}
    for i, fr in enumerate(arframes):
        for j, pa in enumerate(fr.plane_anchor):
            t = _floats(pa.transform, 16, f"ARFrame {i} plane anchor {j} transform",
                        name).reshape(4, 4)
            by_id[pa.identifier or f"#{i}.{j}"] = t
    return np.array(list(by_id.values())).reshape(-1, 4, 4) if by_id else np.zeros((0, 4, 4))


# ------------------------------------------------------------------------------------ writing
def projection_matrix(k_landscape: np.ndarray, w_land: int, h_land: int,
                      near: float = _NEAR, far: float = _FAR) -> np.ndarray:
    """(4, 4) OpenGL-style ARKit projection for a landscape K (3, 3) of a ``w_land`` x ``h_land``
    image, such that ``ndc = (P @ V @ X_w)[:3] / w`` gives ``u_p = (1 + ndc_y) / 2 * W_p`` and
    ``v_p = (1 + ndc_x) / 2 * H_p`` in the portrait image (W_p = h_land, H_p = w_land)."""
    fx, fy, cx, cy = k_landscape[0, 0], k_landscape[1, 1], k_landscape[0, 2], k_landscape[1, 2]
    return np.array([[2 * fx / w_land, 0, 1 - 2 * cx / w_land, 0],
                     [0, 2 * fy / h_land, 2 * cy / h_land - 1, 0],
                     [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                     [0, 0, -1, 0]])


def project_safe(points_cam: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Pinhole projection (..., 2) pixels of OpenCV camera points (..., 3) with K (3, 3).

    Like :func:`~nerflocbench.geometry.cameras.project` but a point at z = 0 is divided by
    1e-12 instead of 0 (no warning, a huge finite pixel); points behind the camera are
    projected as they come (callers check z).
    """
    z = points_cam[..., 2:3]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    return (points_cam[..., :2] / zs) @ k[:2, :2].T + k[:2, 2]


def write_objectron_clip(folder, clip: Clip, *, frames: Iterable[np.ndarray] | None = None,
                         fps: float = 30.0, points_per_frame=None,
                         point_ids_per_frame=None) -> Path:
    """Write ``clip`` as an Objectron clip folder; return the folder.

    Writes ``folder/geometry.pbdata`` (uint32-LE-framed ARFrames), ``folder/annotation.pbdata``
    (one Sequence) and, when there are frames, ``folder/video.MOV`` (portrait, no rotation tag,
    lossless; see :data:`nerflocbench.io.video.VIDEO_CODECS`).

    Args:
        folder: output folder (created).
        clip: an in-memory clip in toolkit conventions: ``intrinsics`` (N, 3, 3) OpenCV portrait
            K in pixels of ``clip.width`` x ``clip.height``; ``cam_to_world`` (N, 4, 4) OpenCV
            axes; ``timestamps`` (N,) s; objects in the world (metres).
        frames: iterable of N (H, W, 3) uint8 RGB portrait frames; default ``clip.iter_frames()``
            when the clip has frames, else no video is written.
        fps: frames per second of the video container.
        points_per_frame: optional list of N arrays (P_i, 3) of world points (metres) written as
            each ARFrame's raw feature points; default all of ``clip.points_world`` in every frame.
        point_ids_per_frame: optional list of N int arrays (P_i,) of their identifiers; default
            0..P_i-1.

    Conventions written: landscape resolution W_l = H_p, H_l = W_p; landscape K via
    :func:`landscape_intrinsics`; ARKit ``transform = cam_to_world @ ARKIT_TO_OPENCV``,
    ``view_matrix`` its inverse; ``projection_matrix`` per :func:`projection_matrix`; keypoint
    ``point_3d = view_matrix @ world keypoint``, ``point_2d`` normalised to the portrait image
    with depth = -z; ``FrameAnnotation.timestamp`` 0 as in public files; plane anchors'
    transforms unpacked.

    Raises:
        NerfLocBenchError: inconsistent inputs or no usable video writer.
    """
    ar, ann, obpb = _pb()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = clip.num_frames
    w_p, h_p = int(clip.width), int(clip.height)
    w_l, h_l = h_p, w_p
    k_p = np.asarray(clip.intrinsics, dtype=np.float64).reshape(n, 3, 3)
    c2w = np.asarray(clip.cam_to_world, dtype=np.float64).reshape(n, 4, 4)
    ts = np.asarray(clip.timestamps, dtype=np.float64).reshape(n)
    if not (np.all(np.isfinite(k_p)) and np.all(np.isfinite(c2w)) and np.all(np.isfinite(ts))):
        raise NerfLocBenchError(f"clip {clip.clip_id}: non-finite intrinsics, poses or timestamps")
    if points_per_frame is None:
        pw = np.asarray(clip.points_world, dtype=np.float64).reshape(-1, 3)
        points_per_frame = [pw] * n
        if point_ids_per_frame is None:
            point_ids_per_frame = [np.arange(len(pw))] * n
    if len(points_per_frame) != n:
        raise NerfLocBenchError(f"clip {clip.clip_id}: points_per_frame has "
                                f"{len(points_per_frame)} entries for {n} frames")
    if point_ids_per_frame is None:
        point_ids_per_frame = [np.arange(len(np.asarray(p).reshape(-1, 3)))
                               for p in points_per_frame]
    if len(point_ids_per_frame) != n:
        raise NerfLocBenchError(f"clip {clip.clip_id}: point_ids_per_frame has "
                                f"{len(point_ids_per_frame)} entries for {n} frames")

    # ------------------------------------------------------------ geometry
    transforms = c2w @ ARKIT_TO_OPENCV
    views = np.linalg.inv(transforms)
    k_land = landscape_intrinsics(k_p, float(h_l))
    cameras = []
    geometry = bytearray()
    planes = np.asarray(clip.plane_transforms, dtype=np.float64).reshape(-1, 4, 4)
    for i in range(n):
        cam = ar.ARCamera(tracking_state=ar.ARCamera.NORMAL,
                          tracking_state_reason=ar.ARCamera.NONE,
                          image_resolution_width=w_l, image_resolution_height=h_l)
        cam.transform.extend(transforms[i].ravel().tolist())
        cam.intrinsics.extend(k_land[i].ravel().tolist())
        cam.projection_matrix.extend(projection_matrix(k_land[i], w_l, h_l).ravel().tolist())
        cam.view_matrix.extend(views[i].ravel().tolist())
        cameras.append(cam)
        fr = ar.ARFrame(timestamp=float(ts[i]))
        fr.camera.CopyFrom(cam)
        for a, t in enumerate(planes):
            pa = fr.plane_anchor.add(identifier=f"plane-{a}")
            pa.transform.extend(t.ravel().tolist())
            up = abs(float(t[1, 1]))  # plane normal (its y axis) against world up
            pa.alignment = (ar.ARPlaneAnchor.HORIZONTAL if up > 0.9
                            else ar.ARPlaneAnchor.VERTICAL)
        pts = np.asarray(points_per_frame[i], dtype=np.float64).reshape(-1, 3)
        ids = np.asarray(point_ids_per_frame[i]).reshape(-1)
        if len(ids) != len(pts):
            raise NerfLocBenchError(f"clip {clip.clip_id}: frame {i} has {len(pts)} points "
                                    f"but {len(ids)} ids")
        pc = fr.raw_feature_points
        pc.count = len(pts)
        for p in pts:
            pc.point.add(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        pc.identifier.extend(int(v) for v in ids)
        data = fr.SerializeToString()
        geometry += struct.pack("<I", len(data)) + data
    (folder / GEOMETRY_NAME).write_bytes(bytes(geometry))

    # ---------------------------------------------------------- annotation
    seq = ann.Sequence()
    world_kps = {}
    for ob in clip.objects:
        o = seq.objects.add(id=int(ob.object_id), category=str(ob.category),
                            type=obpb.Object.BOUNDING_BOX, method=obpb.Object.ANNOTATION)
        o.rotation.extend(np.asarray(ob.rotation, dtype=np.float64).ravel().tolist())
        o.translation.extend(np.asarray(ob.translation, dtype=np.float64).ravel().tolist())
        o.scale.extend(np.asarray(ob.scale, dtype=np.float64).ravel().tolist())
        kw = ob.keypoints_world()
        world_kps[ob.object_id] = kw
        for p in kw:
            o.keypoints.add(x=float(p[0]), y=float(p[1]), z=float(p[2]))
    for i in range(n):
        fa = seq.frame_annotations.add(frame_id=i, timestamp=0.0)
        fa.camera.CopyFrom(cameras[i])
        for ob in clip.objects:
            kw = world_kps[ob.object_id]
            p_ark = kw @ views[i, :3, :3].T + views[i, :3, 3]
            p_cv = arkit_to_opencv_points(p_ark)
            uv = project_safe(p_cv, k_p[i])
            stored = clip.annotations[i].get(ob.object_id) if i < len(clip.annotations) else None
            vis = (float(stored.visibility) if stored is not None
                   else float(corner_visibility(p_cv, k_p[i], h_p, w_p)))
            oa = fa.annotations.add(object_id=int(ob.object_id), visibility=vis)
            for kid in range(9):
                akp = oa.keypoints.add(id=kid)
                akp.point_3d.x, akp.point_3d.y, akp.point_3d.z = (float(v) for v in p_ark[kid])
                akp.point_2d.x = float(uv[kid, 0] / w_p)
                akp.point_2d.y = float(uv[kid, 1] / h_p)
                akp.point_2d.depth = float(-p_ark[kid, 2])
    (folder / ANNOTATION_NAME).write_bytes(seq.SerializeToString())

    # --------------------------------------------------------------- video
    if frames is None and clip.has_video:
        frames = clip.iter_frames()
    if frames is not None:
        from .video import write_video
        write_video(folder / VIDEO_NAME, frames, (w_p, h_p), fps=fps, expected=n)
    return folder


# ----------------------------------------------------------------------------- clip listings
def read_index(index_file: Path | str) -> list[str]:
    """Clip ids listed in ``index_file``: one a line; blank lines and ``#`` comments ignored."""
    try:
        text = Path(index_file).read_text()
    except OSError as exc:
        raise ClipFormatError(f"cannot read clip index {index_file}: {exc}") from None
    ids = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            ids.append(line)
    return ids
