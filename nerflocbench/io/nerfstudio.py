"""nerfstudio scenes (``transforms.json`` + images + an ``objects.json`` sidecar) -> :class:`Clip`.

``transforms.json`` variants read as written, without hand-editing: nerfstudio's
``ns-process-data`` (COLMAP, Polycam, Record3D), instant-ngp's ``colmap2nerf.py`` and the
Blender-synthetic NeRF format. Every camera key may sit at the top level or inside a frame (a
frame's own key wins, key by key; a frame's ``fl_x`` or ``camera_angle_x`` replaces both of the
top level's):

- focal lengths (pixels): ``fl_x``/``fl_y``; else ``fl = 0.5 w / tan(0.5 camera_angle_x)``
  (``camera_angle_y`` with ``h`` for ``fl_y``; ``fl_y = fl_x`` when only ``camera_angle_x`` is
  given, as Blender's square pixels). An explicit ``fl_x`` without ``fl_y`` is an error.
- ``cx``/``cy`` (pixels, pixel centres at +0.5, as nerfstudio and COLMAP) default to the image
  centre ``w / 2``, ``h / 2``; ``w``/``h`` default to the size of the first present image.
- distortion: ``camera_model`` ``OPENCV`` (``k1 k2 p1 p2``, optional ``k3``), ``PINHOLE`` /
  ``SIMPLE_PINHOLE`` (none), ``OPENCV_FISHEYE`` (``k1..k4``, equidistant: undistorted even when
  all are 0); without ``camera_model``, as instant-ngp writes them: ``k1 k2 [k3] p1 p2`` for
  the perspective model, ``k1..k4`` with ``"is_fisheye": true`` for the fisheye one. Distorted
  frames are undistorted on read (OpenCV's ``cv2.undistort`` / ``cv2.fisheye.undistortImage``
  maps, bilinear, pixels with no source black) onto the ORIGINAL intrinsics ``K`` of the frame,
  or onto ``new_intrinsics`` when one is given; ``Clip.intrinsics`` are those of the undistorted
  frames. Other models (``EQUIRECTANGULAR``, ``k4`` with ``OPENCV``, ...) are errors.
- ``frames[].file_path``: relative to the folder of the JSON file, or absolute; without an image
  extension (Blender's ``./train/r_0``) ``.png``/``.jpg``/``.jpeg`` is tried. Frames whose image
  is missing are skipped with one warning counting them (``strict=True``: an error).
- images: read as stored (EXIF orientation not applied, as COLMAP and nerfstudio), 8 or 16 bit,
  grey, RGB or RGBA; RGBA (Blender synthetic) is composited over ``background`` (RGB 0..255,
  default white, as nerfstudio and instant-ngp train Blender scenes):
  ``round((c a + b (255 - a)) / 255)``.
- ``frames[].transform_matrix``: 4x4 camera-to-world in OpenGL axes (x right, y up, z
  backwards), converted with :func:`~nerflocbench.geometry.cameras.opengl_to_opencv_pose`.
- ``poses_exact`` (this toolkit's key, ignored by nerfstudio and instant-ngp): ``true`` where
  the poses are exact by construction (a scene rendered from its own cameras, as
  ``benchmarks/phone_capture.py`` writes the toolkit's synthetic clips), so that fits leave
  them alone (:func:`~nerflocbench.nerf.pose_refine.poses_known_exact`); absent or ``false``:
  estimates (COLMAP, a phone's tracking), refined where the fit preset says ``"auto"``.
- ``ply_file_path`` (points -> ``Clip.points_world``, read with trimesh); without it the scene
  bounds come from the cameras alone (:func:`~nerflocbench.nerf.bounds.scene_bounds`).
- ``aabb_scale`` (instant-ngp), ``scale``/``offset`` (instant-ngp) and ``applied_transform``
  (nerfstudio) are REPORTED in ``Clip.source_info``, never applied: poses, points and
  ``objects.json`` stay in the file's world frame, and ``aabb_scale`` bounds instant-ngp's
  background, not the inner scene box the toolkit samples.

A folder without ``transforms.json`` but with Blender's ``transforms_{train,val,test}.json``
reads the splits present, concatenated in that order; a JSON file given by path reads that
file alone (clip id ``<folder>_<split>`` for ``transforms_<split>.json``).

nerfstudio stores no capture times: ``Clip.timestamps`` are the frames' indices in the file
(``frames[].time`` where given), so skipped frames leave gaps.

``Clip.source_info`` (a dict set on the returned clip) reports what was read: ``transforms``
(the JSON paths), ``frames_in_file``, ``frame_indices`` (file index of each clip frame),
``skipped_missing`` (file indices), ``camera_models`` (as applied: ``PINHOLE`` for no
distortion, ``OPENCV``, ``OPENCV_FISHEYE``), ``undistorted_frames``,
``new_intrinsics`` (``"original"`` or ``"given"``), ``intrinsics_from`` (``"fl"``,
``"camera_angle"``), ``size_from`` (``"file"`` or ``"image"``), ``alpha`` (the first image has
an alpha channel), ``background_rgb``, ``bounds_from`` (``"points"`` or ``"cameras"``),
``aabb_scale``, ``scale``, ``offset``, ``applied_transform`` (``None`` when absent),
``poses_exact`` (bool, False when absent).

``objects.json`` (optional; schema ``data_specs/nerfstudio_objects.schema.json``):
``{"objects": [{"id", "category", "rotation" (3x3 row-major object->world), "translation" (3,),
"scale" (3, full sizes)}]}`` in the same world frame, metres. Annotations are computed per frame
by projecting the world boxes: keypoints_3d in the OpenCV camera frame, keypoints_2d in pixels,
visibility = fraction of the 8 corners in front of the camera and inside the image.
"""

from __future__ import annotations

import json
import math
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .clip import Clip, ClipFormatError, ClipObject, FrameAnnotation
from ..errors import NerfLocBenchError
from ..geometry.cameras import corner_visibility, opengl_to_opencv_pose, world_to_camera
from ..geometry.conventions import OBJECTRON_CLASSES
from ..geometry.rotations import nearest_rotation
from .objectron import project_safe

TRANSFORMS_NAME = "transforms.json"
OBJECTS_NAME = "objects.json"
SCHEMA_NAME = "nerfstudio_objects.schema.json"


#: Largest magnitude of a position or size in a scene (poses' translations, boxes' centres
#: and sizes, points), in the scene's units (metres for a metric capture; COLMAP's are
#: arbitrary, of the order of the scene): far beyond any capture, and small enough that
#: squares and float32 casts downstream stay finite (1e308 would overflow to inf there).
MAX_COORDINATE = 1e6
#: Largest magnitude of a camera number or time (focal lengths and sizes in pixels,
#: distortion coefficients, seconds: a Unix time is about 2e9).
MAX_NUMBER = 1e12


def _load_json(path: Path, name: str) -> Any:
    try:
        return json.loads(path.read_bytes())
    except OSError as exc:
        raise ClipFormatError(f"clip {name}: cannot read {path}: {exc}") from None
    except (UnicodeDecodeError, RecursionError) as exc:  # not text, or nested past reading
        from ..reporting import reason
        raise ClipFormatError(f"clip {name}: {path}: {reason(exc)}") from None
    except ValueError as exc:
        raise ClipFormatError(f"clip {name}: {path} is not valid JSON: {exc}") from None


def _check_range(values, limit: float, what: str) -> None:
    """Refuse (one line, ``what`` naming the file and entry) values beyond ``limit``."""
    v = np.asarray(values, dtype=np.float64)
    if v.size and np.abs(v).max() > limit:
        raise ClipFormatError(f"{what} holds {np.abs(v).max():.3g}, beyond the limit of "
                              f"{limit:g} (no capture is that large)")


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
        for key in ("rotation", "translation", "scale"):
            _check_range(o[key], MAX_COORDINATE,
                         f"clip {clip_name}: {path} objects[{j}] {key}")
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
#: Blender-synthetic split files, read (concatenated) when a folder has no transforms.json.
SPLIT_NAMES = ("transforms_train.json", "transforms_val.json", "transforms_test.json")
#: Keys of the camera that a frame may carry to override the top level.
CAMERA_KEYS = ("camera_model", "is_fisheye", "fl_x", "fl_y", "camera_angle_x", "camera_angle_y",
               "cx", "cy", "w", "h", "k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")
#: Top-level keys reported in ``Clip.source_info`` and never applied.
REPORTED_KEYS = ("aabb_scale", "scale", "offset", "applied_transform")
#: Top-level key (this toolkit's): the poses are exact by construction (module docstring).
POSES_EXACT_KEY = "poses_exact"
PERSPECTIVE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
FISHEYE_MODELS = ("OPENCV_FISHEYE",)
_IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")
_BACKGROUNDS = {"white": (255, 255, 255), "black": (0, 0, 0)}


def _number(d: dict, key: str, fallback: dict, where: str, name: str) -> float:
    v = d.get(key, fallback.get(key))
    if v is None:
        raise ClipFormatError(f"clip {name}: {where} has no {key!r} (nor does the file)")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ClipFormatError(f"clip {name}: {where} {key!r} is {v!r}, not a finite number")
    if abs(v) > MAX_NUMBER:
        raise ClipFormatError(f"clip {name}: {where} {key!r} is {v:.3g}, beyond the limit "
                              f"of {MAX_NUMBER:g}")
    return float(v)


def _optional(fr: dict, meta: dict, key: str, where: str, name: str) -> float | None:
    """The frame's ``key``, else the top level's, as a float; ``None`` when neither has it."""
    if fr.get(key) is None and meta.get(key) is None:
        return None
    return _number(fr if fr.get(key) is not None else {}, key, meta, where, name)


def _focal(fr: dict, meta: dict, axis: str, size: int, where: str, name: str
           ) -> tuple[float | None, str | None]:
    """(focal length in pixels or None, "fl" | "camera_angle" | None) along ``axis`` ("x"/"y"):
    the frame's ``fl_<axis>`` or ``camera_angle_<axis>``, else the top level's."""
    fl_key, angle_key = f"fl_{axis}", f"camera_angle_{axis}"
    for src in (fr, meta):
        if src.get(fl_key) is not None:
            return _number(src, fl_key, {}, where, name), "fl"
        if src.get(angle_key) is not None:
            angle = _number(src, angle_key, {}, where, name)
            if not 0.0 < angle < math.pi:
                raise ClipFormatError(f"clip {name}: {where} {angle_key!r} is {angle}, not in "
                                      f"(0, pi) radians")
            return 0.5 * size / math.tan(0.5 * angle), "camera_angle"
    return None, None


def _distortion(fr: dict, meta: dict, where: str, name: str) -> tuple[str, tuple[float, ...]]:
    """(model, OpenCV coefficients) of a frame's camera: ``("PINHOLE", ())`` for none,
    ``("OPENCV", (k1, k2, p1, p2, k3))`` or ``("OPENCV_FISHEYE", (k1, k2, k3, k4))``."""
    model = fr.get("camera_model", meta.get("camera_model"))
    coef = {k: _optional(fr, meta, k, where, name) or 0.0
            for k in ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")}
    if model is None:
        fisheye = fr.get("is_fisheye", meta.get("is_fisheye", False))
        model = "OPENCV_FISHEYE" if fisheye is True else "OPENCV"
        declared = False
    else:
        declared = True
    if not isinstance(model, str) or model.upper() not in PERSPECTIVE_MODELS + FISHEYE_MODELS:
        raise ClipFormatError(f"clip {name}: {where} camera_model {model!r} is not supported "
                              f"(supported: {', '.join(PERSPECTIVE_MODELS + FISHEYE_MODELS)})")
    model = model.upper()

    def refuse(keys, why):
        bad = [k for k in keys if coef[k] != 0.0]
        if bad:
            raise ClipFormatError(f"clip {name}: {where} has {bad[0]} = {coef[bad[0]]} but "
                                  f"{why}")

    if model in FISHEYE_MODELS:
        refuse(("p1", "p2", "k5", "k6"), "the OPENCV_FISHEYE model has only k1..k4")
        return model, (coef["k1"], coef["k2"], coef["k3"], coef["k4"])
    what = f"camera_model {model}" if declared else "the perspective model (no camera_model)"
    if model != "OPENCV":
        refuse(("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2"), f"{what} has no distortion")
    refuse(("k4", "k5", "k6"), f"{what} has only k1, k2, k3, p1, p2 (k4 has no agreed meaning "
                               f"there; a fisheye camera needs camera_model OPENCV_FISHEYE)")
    dist = (coef["k1"], coef["k2"], coef["p1"], coef["p2"], coef["k3"])
    if not any(dist):
        return "PINHOLE", ()
    return "OPENCV", dist


def _image_path(folder: Path, fp: str) -> Path | None:
    """The image of a ``file_path`` (relative to ``folder`` or absolute), trying the usual
    extensions where it has none (Blender's ``./train/r_0``); ``None`` when missing."""
    p = Path(fp) if Path(fp).is_absolute() else folder / fp
    if p.is_file():
        return p
    if p.suffix not in _IMAGE_EXTENSIONS:
        for ext in _IMAGE_EXTENSIONS:
            q = p.with_name(p.name + ext)
            if q.is_file():
                return q
    return None


def _background(value) -> tuple[int, int, int]:
    """``"white"``, ``"black"`` or 3 integers 0..255 -> (r, g, b)."""
    if isinstance(value, str):
        if value.lower() in _BACKGROUNDS:
            return _BACKGROUNDS[value.lower()]
        raise NerfLocBenchError(f"background {value!r}: expected white, black or R,G,B (0..255)")
    try:
        rgb = [float(c) for c in value]
    except (TypeError, ValueError):
        rgb = []
    if len(rgb) != 3 or not all(math.isfinite(c) and c == int(c) and 0 <= c <= 255 for c in rgb):
        raise NerfLocBenchError(f"background {value!r}: expected white, black or 3 integers "
                                f"0..255 (R, G, B)")
    return tuple(int(c) for c in rgb)


def _new_intrinsics(value) -> np.ndarray | None:
    if value is None:
        return None
    k = np.asarray(value, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0 or \
            not np.allclose(k[2], [0, 0, 1]) or k[1, 0] != 0:
        raise NerfLocBenchError("new_intrinsics must be a finite 3x3 pinhole matrix "
                                "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (pixels)")
    return k


def read_nerfstudio(folder: Path | str, *, strict: bool = False,
                    background="white", new_intrinsics=None) -> Clip:
    """Read a nerfstudio / instant-ngp / Blender-synthetic scene (the variants of the module
    docstring): ``transforms.json`` (or the JSON file given), images, optional ``objects.json``.

    Args:
        folder: the scene folder, or its JSON file.
        strict: a frame whose image file is missing is an error (default: skipped, with one
            warning that counts them).
        background: RGB (0..255 integers) or ``"white"``/``"black"`` under the alpha of RGBA
            images (default white).
        new_intrinsics: (3, 3) pixels, the intrinsics of every undistorted frame (default: each
            distorted frame keeps its own ``K``). Frames without distortion keep theirs.

    Returns:
        A :class:`Clip` (``source_format="nerfstudio"``) with frames read lazily from the image
        files ((H, W, 3) uint8 RGB, composited, undistorted), ``intrinsics`` (N, 3, 3) pixels of
        those frames, ``cam_to_world`` (N, 4, 4) OpenCV axes, annotations from the projected
        world boxes, and ``source_info`` (dict, module docstring).

    Raises:
        ClipFormatError: a missing or malformed file, an unsupported camera model, images of the
            wrong size, bad values, no frame with an image (or, with ``strict``, any missing).
        NerfLocBenchError: a bad ``background`` or ``new_intrinsics``.
    """
    bg = _background(background)
    new_k = _new_intrinsics(new_intrinsics)
    folder = Path(folder)
    json_path = None
    if folder.is_file() and folder.suffix.lower() == ".json":
        folder, json_path = folder.parent, folder
    name = folder.name
    if json_path is not None and json_path.name != TRANSFORMS_NAME:
        stem = json_path.stem
        split = stem[len("transforms_"):] if stem.startswith("transforms_") else stem
        name = f"{folder.name}_{split}"
    try:
        return _read_nerfstudio(folder, name, json_path, strict=strict, background=bg,
                                new_k=new_k)
    except (ClipFormatError, MemoryError):
        raise
    except NerfLocBenchError as exc:
        raise ClipFormatError(f"clip {name}: {exc}") from None
    except Exception as exc:  # unforeseen: still one line naming the scene and the reason
        from ..reporting import reason
        raise ClipFormatError(f"clip {name}: {folder}: unreadable nerfstudio scene "
                              f"({reason(exc)})") from None


def _load_transforms(folder: Path, name: str, json_path: Path | None) -> tuple[dict, list[Path]]:
    """The transforms to read -> (meta with its ``frames`` list, the JSON paths read). Blender's
    split files are concatenated, each one's top-level camera keys copied into its frames."""
    if json_path is not None:
        paths = [json_path]
    elif (folder / TRANSFORMS_NAME).is_file():
        paths = [folder / TRANSFORMS_NAME]
    else:
        paths = [folder / s for s in SPLIT_NAMES if (folder / s).is_file()]
        if not paths:
            raise ClipFormatError(f"clip {name}: missing {folder / TRANSFORMS_NAME}")
    metas = []
    for path in paths:
        meta = _load_json(path, name)
        if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or \
                not meta["frames"]:
            raise ClipFormatError(f"clip {name}: {path.name} needs a non-empty 'frames' list")
        metas.append(meta)
    if len(metas) == 1:
        return metas[0], paths
    merged = {k: v for k, v in metas[0].items() if k not in CAMERA_KEYS and k != "frames"}
    merged["frames"] = []
    for meta in metas:
        top = {k: meta[k] for k in CAMERA_KEYS if k in meta}
        merged["frames"] += [dict(top, **fr) if isinstance(fr, dict) else fr
                             for fr in meta["frames"]]
    return merged, paths


def _read_nerfstudio(folder: Path, name: str, json_path: Path | None, strict: bool,
                     background: tuple[int, int, int], new_k: np.ndarray | None) -> Clip:
    meta, json_paths = _load_transforms(folder, name, json_path)
    frames = meta["frames"]
    n_file = len(frames)

    # 1. which frames have their image
    kept: list[int] = []
    files: list[Path] = []
    missing: list[tuple[int, Path]] = []
    for i, fr in enumerate(frames):
        where = f"frames[{i}]"
        if not isinstance(fr, dict):
            raise ClipFormatError(f"clip {name}: {TRANSFORMS_NAME} {where} is not an object")
        fp = fr.get("file_path")
        if not isinstance(fp, str) or not fp:
            raise ClipFormatError(f"clip {name}: {where} has no file_path")
        p = _image_path(folder, fp)
        if p is None:
            missing.append((i, Path(fp) if Path(fp).is_absolute() else folder / fp))
        else:
            kept.append(i)
            files.append(p)
    if missing:
        i0, p0 = missing[0]
        what = (f"{len(missing)} of {n_file} frames have no image file (first: frames[{i0}] "
                f"{p0} does not exist)")
        if strict or not kept:
            raise ClipFormatError(f"clip {name}: {what}" + ("" if kept else ": no frame left"))
        warnings.warn(f"clip {name}: {what}: skipped", stacklevel=3)

    # 2. the first present image: its size (where w, h are not given) and whether it has alpha
    probe = _read_image(files[0], name)
    probe_size = (probe.shape[1], probe.shape[0])
    alpha = probe.ndim == 3 and probe.shape[2] == 4
    del probe

    # 3. cameras of the kept frames
    n = len(kept)
    intrinsics = np.zeros((n, 3, 3))
    c2w = np.zeros((n, 4, 4))
    timestamps = np.asarray(kept, dtype=np.float64)
    undistort: list[_Undistortion | None] = []
    models: set[str] = set()
    k_from: set[str] = set()
    size_from: set[str] = set()
    size = None
    for j, i in enumerate(kept):
        fr, where = frames[i], f"frames[{i}]"
        w, h = (_optional(fr, meta, k, where, name) for k in ("w", "h"))
        size_from.add("file" if w is not None and h is not None else "image")
        w = float(probe_size[0]) if w is None else w
        h = float(probe_size[1]) if h is None else h
        if not (w >= 1 and h >= 1 and w == int(w) and h == int(h)):
            raise ClipFormatError(f"clip {name}: {where} has an invalid size (w={w}, h={h})")
        if size is None:
            size = (int(w), int(h))
        elif size != (int(w), int(h)):
            raise ClipFormatError(f"clip {name}: {where} is {int(w)}x{int(h)}, frame "
                                  f"{kept[0]} is {size[0]}x{size[1]}: all frames must share "
                                  f"one size")
        fx, fx_from = _focal(fr, meta, "x", int(w), where, name)
        fy, fy_from = _focal(fr, meta, "y", int(h), where, name)
        if fx is None and fy is None:
            raise ClipFormatError(f"clip {name}: {where} has no 'fl_x' nor 'camera_angle_x' "
                                  f"(nor does the file)")
        if fy is None:
            if fx_from != "camera_angle":
                raise ClipFormatError(f"clip {name}: {where} has no 'fl_y' (nor does the file)")
            fy = fx
        if fx is None:
            if fy_from != "camera_angle":
                raise ClipFormatError(f"clip {name}: {where} has no 'fl_x' (nor does the file)")
            fx = fy
        k_from.update(f for f in (fx_from, fy_from) if f)
        cx = _optional(fr, meta, "cx", where, name)
        cy = _optional(fr, meta, "cy", where, name)
        cx = 0.5 * w if cx is None else cx
        cy = 0.5 * h if cy is None else cy
        if not (fx > 0 and fy > 0):
            raise ClipFormatError(f"clip {name}: {where} has invalid intrinsics "
                                  f"(fl_x={fx}, fl_y={fy})")
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        model, dist = _distortion(fr, meta, where, name)
        models.add(model)
        if model == "PINHOLE":
            undistort.append(None)
            intrinsics[j] = k
        else:
            out_k = k if new_k is None else new_k
            undistort.append(_Undistortion(model, k, dist, out_k))
            intrinsics[j] = out_k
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
        _check_range(m, MAX_COORDINATE, f"clip {name}: {where} transform_matrix")
        c2w[j] = opengl_to_opencv_pose(m)
        if "time" in fr:
            timestamps[j] = _number(fr, "time", {}, where, name)
    width, height = size

    objects: list[ClipObject] = []
    if (folder / OBJECTS_NAME).exists():
        objects = read_objects_json(folder / OBJECTS_NAME, name)

    annotations = []
    world = {ob.object_id: ob.keypoints_world() for ob in objects}
    for j in range(n):
        per = {}
        for ob in objects:
            kc = world_to_camera(world[ob.object_id], c2w[j])
            kp2 = project_safe(kc, intrinsics[j])
            per[ob.object_id] = FrameAnnotation(
                keypoints_2d=kp2, keypoints_3d=kc,
                visibility=float(corner_visibility(kc, intrinsics[j], height, width)))
        annotations.append(per)

    points = np.zeros((0, 3))
    ply = meta.get("ply_file_path")
    if ply:
        points = _read_ply(folder / ply if not Path(ply).is_absolute() else Path(ply), name)

    info = {
        "transforms": [str(p) for p in json_paths],
        "frames_in_file": n_file,
        "frame_indices": list(kept),
        "skipped_missing": [i for i, _ in missing],
        "camera_models": sorted(models),
        "undistorted_frames": sum(u is not None for u in undistort),
        "new_intrinsics": "original" if new_k is None else "given",
        "intrinsics_from": sorted(k_from),
        "size_from": "image" if "image" in size_from else "file",
        "alpha": bool(alpha),
        "background_rgb": list(background),
        "bounds_from": "points" if len(points) else "cameras",
    }
    info.update({k: meta.get(k) for k in REPORTED_KEYS})
    exact = meta.get(POSES_EXACT_KEY, False)
    if not isinstance(exact, bool):
        raise ClipFormatError(f"clip {name}: {TRANSFORMS_NAME} {POSES_EXACT_KEY} is "
                              f"{exact!r}, not true or false")
    info[POSES_EXACT_KEY] = exact
    reader = _ImageFrames(files, (width, height), name, background=background,
                          undistort=undistort)
    clip = Clip(clip_id=name, width=width, height=height, intrinsics=intrinsics,
                cam_to_world=c2w, timestamps=timestamps, objects=objects,
                annotations=annotations, points_world=points, source_format="nerfstudio",
                path=str(folder), frame_reader=reader, up_world=mean_camera_up(c2w))
    clip.source_info = info
    clip.valid_mask = reader.valid_mask   # (H, W) bool of frame i, or None: every pixel valid
    return clip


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
    _check_range(pts, MAX_COORDINATE, f"clip {name}: {path}'s points")
    return pts


class _Undistortion:
    """How one frame is undistorted: ``model`` ("OPENCV" or "OPENCV_FISHEYE"), ``k`` (3, 3) and
    ``dist`` (OpenCV order) of the distorted image, ``new_k`` (3, 3) of the undistorted one;
    pixels with centres at +0.5 (shifted by 0.5 for OpenCV, whose centres are integers)."""

    def __init__(self, model: str, k: np.ndarray, dist: tuple[float, ...], new_k: np.ndarray):
        self.model = model
        self.k = np.asarray(k, dtype=np.float64)
        self.dist = tuple(float(d) for d in dist)
        self.new_k = np.asarray(new_k, dtype=np.float64)

    def key(self) -> tuple:
        return (self.model, tuple(self.k.ravel()), self.dist, tuple(self.new_k.ravel()))

    def maps(self, size: tuple[int, int]):
        """The remap tables (fixed point, as ``cv2.undistort`` uses) for a (w, h) image."""
        import cv2
        shift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
        k, new_k = shift @ self.k, shift @ self.new_k
        d = np.asarray(self.dist, dtype=np.float64)
        if self.model == "OPENCV_FISHEYE":
            return cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), new_k, size,
                                                       cv2.CV_16SC2)
        return cv2.initUndistortRectifyMap(k, d, np.eye(3), new_k, size, cv2.CV_16SC2)


def _read_image(p: Path, clip_name: str) -> np.ndarray:
    """The image file as stored: (H, W) or (H, W, C) uint8 / uint16, BGR(A) channel order."""
    import cv2
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except Exception as exc:
        raise ClipFormatError(f"clip {clip_name}: cannot read image {p}: {exc}") from None
    if img is None:
        raise ClipFormatError(f"clip {clip_name}: cannot decode image {p}")
    if img.dtype not in (np.uint8, np.uint16) or not (
            img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))):
        raise ClipFormatError(f"clip {clip_name}: image {p} is {img.dtype} with shape "
                              f"{img.shape}: expected 8 or 16 bit grey, RGB or RGBA")
    return img


def composite_rgb(img: np.ndarray, background=(255, 255, 255)) -> np.ndarray:
    """An image as read by OpenCV ((H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA; uint8 or
    uint16) -> (H, W, 3) uint8 RGB; alpha composited over ``background`` (RGB 0..255):
    ``round((c a + b (255 - a)) / 255)`` per channel, in 8 bits."""
    if img.dtype == np.uint16:
        img = ((img.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] == 1:
        return np.ascontiguousarray(np.repeat(img, 3, axis=2))
    rgb = img[:, :, 2::-1]
    if img.shape[2] == 3:
        return np.ascontiguousarray(rgb)
    a = img[:, :, 3:4].astype(np.uint32)
    bg = np.asarray(background, dtype=np.uint32).reshape(1, 1, 3)
    out = (rgb.astype(np.uint32) * a + bg * (255 - a) + 127) // 255
    return out.astype(np.uint8)


class _ImageFrames:
    """``frame_reader`` over image files: frame i -> (H, W, 3) uint8 RGB, read on demand,
    composited over ``background`` where the image has alpha, then undistorted where
    ``undistort[i]`` says so (remap tables cached for the last few cameras)."""

    _CACHE = 2

    def __init__(self, files: list[Path], size: tuple[int, int], clip_name: str,
                 background=(255, 255, 255), undistort=None):
        self.files = files
        self.size = size
        self.clip_name = clip_name
        self.background = tuple(background)
        self.undistort = list(undistort) if undistort is not None else [None] * len(files)
        self._maps: dict = {}
        self._lock = threading.Lock()

    def __getstate__(self):  # picklable: the cache and its lock stay behind
        state = dict(self.__dict__)
        state["_maps"], state["_lock"] = {}, None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _remap_tables(self, u: _Undistortion):
        key = u.key()
        with self._lock:
            tables = self._maps.pop(key, None)
        if tables is None:
            tables = u.maps(self.size)
        with self._lock:
            self._maps[key] = tables
            while len(self._maps) > self._CACHE:
                self._maps.pop(next(iter(self._maps)))
        return tables

    def valid_mask(self, i: int) -> np.ndarray | None:
        """(H, W) bool: the pixels of undistorted frame ``i`` whose bilinear source lies wholly
        inside the distorted image (the black border's pixels are False), or None for a frame
        not undistorted (every pixel valid). A fit never trains on nor scores the others."""
        import cv2
        u = self.undistort[int(i)]
        if u is None:
            return None
        m1, m2 = self._remap_tables(u)
        ones = np.full((self.size[1], self.size[0]), 255, np.uint8)
        return cv2.remap(ones, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0) == 255

    def __call__(self, i: int) -> np.ndarray:
        import cv2
        p = self.files[int(i)]
        img = _read_image(p, self.clip_name)
        w, h = self.size
        if img.shape[:2] != (h, w):
            raise ClipFormatError(f"clip {self.clip_name}: image {p} is {img.shape[1]}x"
                                  f"{img.shape[0]}, transforms.json says {w}x{h}")
        rgb = composite_rgb(img, self.background)
        u = self.undistort[int(i)]
        if u is not None:
            m1, m2 = self._remap_tables(u)
            rgb = cv2.remap(rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0)
        return np.ascontiguousarray(rgb)
