"""The checks of one shard's content (``nerflocbench validate``, and step 1 of :mod:`.verify`):
the schema (attributes, shapes, dtypes, :mod:`.schema`), then plausible values: finite and
plausible intrinsics, poses, sample depths, ground truth and visibilities, category ids inside
the class list, image sizes and box sizes inside the bounds below.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .reader import Shard, open_shard
from .schema import Schema, ShardError, attribute_problems, check_arrays, load_schema

__all__ = ["IMAGE_SIDE_RANGE", "FOV_DEGREES_RANGE", "MAX_SCENE_METRES", "BOX_SIDE_METRES_RANGE",
           "GROUND_TRUTH_DATASETS", "validate_shard", "shard_problems", "nonfinite_problems"]


def validate_shard(path: str | os.PathLike) -> list[str]:
    """Every deviation of the shard from the schema and from plausible values
    (:func:`shard_problems`), as ``"<file name>: <problem>"`` lines (empty when it conforms)."""
    try:
        shard = open_shard(path)
    except ShardError as exc:
        return [str(exc)]
    with shard:
        problems = shard_problems(shard)
    return [f"{Path(path).name}: {p}" for p in problems]


def shard_problems(shard: Shard) -> list[str]:
    """Every deviation of an open shard from the schema (attributes, shapes, dtypes) and, when
    it conforms, from plausible values (:func:`_check_values`), as ``"<problem>"`` lines.

    Cheap enough to run before every ``score``: it reads the attributes, the datasets' shapes
    and the small per-view and per-object datasets (poses, intrinsics, depths, ground truth),
    never the sample arrays or the renders."""
    schema = load_schema()
    problems = attribute_problems(shard.attrs, schema)
    present = {}
    for name in schema.datasets:
        if name in shard.file:
            present[name] = shard.file[name]
    try:
        check_arrays(present, schema)
    except ShardError as exc:
        problems.extend(str(exc).split("; "))
    if not problems:
        problems.extend(_check_values(shard, schema))
    return problems


# Plausibility bounds of a shard's values. They are wide: each refuses only values no capture
# of objects on a phone (or a NeRF scene of them) can have, which a careless or hostile edit of
# a shard can (the checksums are only as good as the manifest that holds them).
#: Rays per image side (H and W, pixels): below this a box centre barely has a pixel to fall
#: in (every box is ignored, a class vanishes from the mean); above it one view's samples alone
#: would not fit in memory.
IMAGE_SIDE_RANGE = (4, 8192)
#: Field of view along each image axis, degrees (2 atan(side / 2f)): a pinhole camera outside
#: it is a telescope or a fisheye, which no NeRF sampling here models (fx = 1e-30 is 180).
FOV_DEGREES_RANGE = (1.0, 170.0)
#: Largest distance in metres of a camera from the world origin, of a box keypoint from the
#: camera, and of the far sample depth: a hand-held capture of objects spans a room, not this.
MAX_SCENE_METRES = 1000.0
#: Full box sides in metres: smaller than a grain of rice or larger than a house is not an
#: annotated object (Objectron's readers already skip zero sides).
BOX_SIDE_METRES_RANGE = (1e-3, 100.0)
#: Tolerances of exact relations the writer keeps (float32 storage of ``up``; float64 K).
_UNIT_TOL, _K_TOL = 1e-3, 1e-6


def _finite(arr: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(arr)))


def _g(x: float) -> str:
    return f"{float(x):.3g}"


def _intrinsics_problems(name: str, k: np.ndarray, h: int, w: int) -> list[str]:
    """Problems of finite intrinsics ``k`` (V, 3, 3), pixels, of H x W views: a pinhole matrix
    (last row 0 0 1, K[1, 0] = 0), positive focal lengths, a field of view inside
    :data:`FOV_DEGREES_RANGE` on both axes and the principal point inside the image widened by
    half its size on each side."""
    if not len(k):
        return []
    if (np.abs(k[:, [1, 2, 2], [0, 0, 1]]).max() > _K_TOL
            or np.abs(k[:, 2, 2] - 1.0).max() > _K_TOL):
        return [f"{name} is not a pinhole camera matrix (its last row must be 0 0 1 and "
                f"K[1, 0] 0)"]
    problems = []
    lo, hi = FOV_DEGREES_RANGE
    for axis, f, side in (("x", k[:, 0, 0], w), ("y", k[:, 1, 1], h)):
        if f.min() <= 0:
            problems.append(f"{name}: focal length f{axis} = {_g(f.min())} pixels is not "
                            f"positive")
            continue
        fov = np.degrees(2 * np.arctan(side / (2 * f)))
        bad = (fov < lo) | (fov > hi)
        if bad.any():
            i = int(np.argmax(bad))
            problems.append(f"{name}: focal length f{axis} = {_g(f[i])} pixels on a "
                            f"{side}-pixel side is a field of view of {fov[i]:.4g} degrees, "
                            f"outside [{lo:g}, {hi:g}]")
    for axis, c, side in (("cx", k[:, 0, 2], w), ("cy", k[:, 1, 2], h)):
        if c.min() < -side / 2 or c.max() > 1.5 * side:
            worst = c.min() if c.min() < -side / 2 else c.max()
            problems.append(f"{name}: principal point {axis} = {_g(worst)} pixels is far "
                            f"outside the {side}-pixel side")
    return problems


def _check_values(shard: Shard, schema: Schema) -> list[str]:
    """Value-level checks beyond shapes: ids in range, finite values, rigid poses, ordered
    depths, and values inside the plausibility bounds (:data:`IMAGE_SIDE_RANGE`,
    :data:`FOV_DEGREES_RANGE`, :data:`MAX_SCENE_METRES`, :data:`BOX_SIDE_METRES_RANGE`)."""
    problems = []
    f, attrs = shard.file, shard.attrs
    classes = shard.classes
    cid = f["objects/category_id"][()]
    if cid.size and (cid.min() < 0 or cid.max() >= len(classes)):
        problems.append(f"objects/category_id {int(cid.min() if cid.min() < 0 else cid.max())}"
                        f" out of range of the classes attribute ({len(classes)} classes)")
    elif cid.size:
        cats = shard.categories()
        for c, i in zip(cats, cid):
            if classes[int(i)] != c:
                problems.append(f"objects/category {c!r} disagrees with category_id {int(i)}")
                break
    for key in ("near", "far", "sample_spacing", "coarse_focal_divisor", "sigma_max",
                "nerf_psnr_heldout"):
        value = float(attrs[key])
        if np.isnan(value) or (key != "nerf_psnr_heldout" and not np.isfinite(value)):
            problems.append(f"attribute {key} is {value}")
        elif key in ("sample_spacing", "coarse_focal_divisor", "sigma_max") and value <= 0:
            problems.append(f"attribute {key} is {_g(value)}, not positive")
    near, far = float(attrs["near"]), float(attrs["far"])
    if np.isfinite(near) and np.isfinite(far) and not 0 <= near < far <= MAX_SCENE_METRES:
        problems.append(f"attributes near {_g(near)} and far {_g(far)} are not 0 <= near < far "
                        f"<= {MAX_SCENE_METRES:g} m")
    h, w = f["views/fine/rgb"].shape[1:3]        # the schema's H x W, shared by the streams
    lo, hi = IMAGE_SIDE_RANGE
    if not (lo <= h <= hi and lo <= w <= hi):
        problems.append(f"views are {h}x{w} pixels (H x W); each side must be in [{lo}, {hi}]")
    kmats = {}
    for stream in schema.streams:
        name = f"views/{stream}/K"
        k = np.asarray(f[name][()], np.float64)
        if not _finite(k):
            problems.append(f"{name} has non-finite values")
            continue
        kmats[stream] = k
        problems.extend(_intrinsics_problems(name, k, h, w))
    div = float(attrs["coarse_focal_divisor"])
    if len(kmats) == 2 and np.isfinite(div) and div > 0 and len(kmats["fine"]):
        fine, coarse = kmats["fine"], kmats["coarse"]
        if not (np.allclose(coarse[:, [0, 1], [0, 1]] * div, fine[:, [0, 1], [0, 1]],
                            rtol=1e-6, atol=0)
                and np.allclose(coarse[:, :2, 2], fine[:, :2, 2], rtol=0, atol=_K_TOL)):
            problems.append(f"views/coarse/K is not views/fine/K with its focal lengths divided "
                            f"by coarse_focal_divisor ({div:g}) about the same principal point")
    poses = np.asarray(f["views/cam_to_world"][()], np.float64)
    if not _finite(poses):
        problems.append("views/cam_to_world has non-finite values")
    elif len(poses):
        r = poses[:, :3, :3]
        err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max()
        dist = np.linalg.norm(poses[:, :3, 3], axis=-1).max()
        if np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max() > _K_TOL:
            problems.append("views/cam_to_world: a bottom row is not 0 0 0 1")
        if err > 1e-4:
            problems.append(f"views/cam_to_world rotations are not orthonormal (error {err:.2e})")
        elif np.linalg.det(r).min() < 0:
            problems.append("views/cam_to_world: a rotation is a reflection (determinant -1)")
        if dist > MAX_SCENE_METRES:
            problems.append(f"views/cam_to_world: a camera {_g(dist)} m from the world origin "
                            f"(more than {MAX_SCENE_METRES:g} m)")
    for stream in schema.streams:
        t = f[f"views/{stream}/t"][()]
        if not _finite(t):
            problems.append(f"views/{stream}/t has non-finite values")
            continue
        if t.shape[-1] > 1 and not np.all(np.diff(t, axis=-1) > 0):
            problems.append(f"views/{stream}/t is not increasing")
        if t.size and (t.min() < near - 1e-4 or t.max() > far + 1e-4):
            problems.append(f"views/{stream}/t leaves [near, far]")
    frames, novel = f["views/frame_index"][()], f["views/is_novel"][()]
    if frames.size and frames.min() < 0:
        problems.append("views/frame_index has negative frame indices")
    if novel.size and novel.max() > 1:
        problems.append("views/is_novel holds values other than 0 and 1")
    up = np.asarray(f["views/up"][()], np.float64)
    if not _finite(up):
        problems.append("views/up has non-finite values")
    elif up.size and np.abs(np.linalg.norm(up, axis=-1) - 1.0).max() > _UNIT_TOL:
        problems.append("views/up is not a unit vector in every view")
    vis = f["views/gt_visibility"][()]
    if vis.size and _finite(vis) and (vis.min() < 0 or vis.max() > 1):
        problems.append("views/gt_visibility outside [0, 1]")
    corners = np.asarray(f["views/gt_corners"][()], np.float64)
    if corners.size and _finite(corners):
        dist = np.linalg.norm(corners, axis=-1).max()
        if dist > MAX_SCENE_METRES:
            problems.append(f"views/gt_corners: a keypoint {_g(dist)} m from the camera (more "
                            f"than {MAX_SCENE_METRES:g} m)")
    scale = np.asarray(f["objects/scale"][()], np.float64)
    lo, hi = BOX_SIDE_METRES_RANGE
    if scale.size and _finite(scale) and (scale.min() < lo or scale.max() > hi):
        worst = scale.min() if scale.min() < lo else scale.max()
        problems.append(f"objects/scale: a box side of {_g(worst)} m, outside [{lo:g}, {hi:g}] m")
    problems.extend(nonfinite_problems(shard))
    return problems


#: The float datasets holding ground truth: none may hold NaN or infinity (``validate``
#: reports them; ``score`` and ``train-model`` refuse the shard).
GROUND_TRUTH_DATASETS = ("views/gt_corners", "views/gt_visibility", "objects/scale")


def nonfinite_problems(shard: Shard, names=GROUND_TRUTH_DATASETS) -> list[str]:
    """``"<dataset> has non-finite values"`` for each of ``names`` holding NaN or infinity."""
    return [f"{n} has non-finite values" for n in names
            if n in shard.file and not np.all(np.isfinite(shard.file[n][()]))]
