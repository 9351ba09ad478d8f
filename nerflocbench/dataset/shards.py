"""HDF5 shards: one file per clip, laid out by ``data_specs/shard_schema.yaml``.

The schema file is the single definition: :func:`write_shard` checks what it writes against it,
:func:`open_shard` refuses files written with an unknown or newer schema version, and
:func:`validate_shard` (``nerflocbench validate``) reports every deviation. The files of a
built benchmark (``manifest.json``, ``shards/``, ``fields/<stem>/field.pt``) are laid out by
:class:`BenchLayout`, and :func:`verify_bench` (:mod:`.verify`) checks one before it is read.

Storage choices (measured with ``benchmarks/shard_storage.py`` and ``benchmarks/shard_read.py``):

- ``samples`` are float16 (rgb in [0, 1] loses nothing a network sees; sigma is clamped to
  ``[0, sigma_max]`` with ``sigma_max`` = 60000 /m, inside float16's range), one HDF5 chunk per
  view and stream, so reading a view is one chunk read;
- no compression: a fitted field's density is small but rarely exactly 0, so LZF saves
  nearly nothing and gzip a little, while both slow every read of the data loader, every
  epoch (figures: README, "Measurements behind the defaults");
- no pickled objects anywhere: strings are stored as UTF-8 variable-length HDF5 strings.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
import yaml

from .. import __version__
from ..atomic import atomic_path
from ..errors import NerfLocBenchError
from ..names import clip_shard_name
#: Classes every shard's ``classes`` attribute starts with (alphabetical); defined once in
#: :mod:`nerflocbench.geometry.conventions`.
from ..geometry.conventions import OBJECTRON_CLASSES

#: Sigma is clamped to this before storing as float16 (float16 max is 65504).
SIGMA_MAX = 60000.0

CONVENTIONS = {
    "camera": "OpenCV: x right, y down, z forward; intrinsics in pixels, pixel centres at +0.5",
    "world": "the clip's world frame (ARKit for Objectron: +y up), metres",
    "box": "9 keypoints: centre, then the 8 unit-cube corners in Objectron order "
           "(---, --+, -+-, -++, +--, +-+, ++-, +++ for x, y, z)",
    "sigma": "per metre",
    "samples": "rays through pixel centres with unit camera-z direction; slice k is the plane z = t_k",
}


class ShardError(NerfLocBenchError):
    """A shard is missing, malformed, or written with a schema this reader does not know."""


@dataclass(frozen=True)
class Schema:
    version: int
    streams: tuple[str, ...]
    attributes: dict[str, dict]
    datasets: dict[str, dict]  # expanded: one entry per stream

    def dataset_names(self) -> list[str]:
        return list(self.datasets)


@lru_cache(maxsize=1)
def load_schema() -> Schema:
    """The shard schema from ``data_specs/shard_schema.yaml``, with ``{stream}`` expanded."""
    from ..data_specs import spec_path
    raw = yaml.safe_load(spec_path("shard_schema.yaml").read_text())
    streams = tuple(raw["streams"])
    datasets: dict[str, dict] = {}
    for name, spec in raw["datasets"].items():
        for stream in (streams if "{stream}" in name else (None,)):
            datasets[name.format(stream=stream) if stream else name] = dict(spec)
    return Schema(int(raw["schema_version"]), streams, dict(raw["attributes"]), datasets)


def _dtype_ok(expected: str, actual: np.dtype) -> bool:
    if expected == "str":
        return h5py.check_string_dtype(actual) is not None or actual.kind in ("U", "S", "O")
    return np.dtype(expected) == actual


def check_arrays(arrays: Mapping[str, np.ndarray], schema: Schema | None = None) -> dict[str, int]:
    """Check shapes and dtypes of ``arrays`` against the schema; return the dimension sizes.

    Raises :class:`ShardError` listing every problem.
    """
    schema = schema or load_schema()
    dims: dict[str, int] = {}
    problems = []
    for name, spec in schema.datasets.items():
        if name not in arrays:
            problems.append(f"missing dataset {name}")
            continue
        arr = arrays[name]
        shape = tuple(arr.shape)
        want = spec["shape"]
        if len(shape) != len(want):
            problems.append(f"{name}: shape {shape}, schema wants {want}")
            continue
        for size, sym in zip(shape, want):
            if isinstance(sym, int):
                if size != sym:
                    problems.append(f"{name}: shape {shape}, schema wants {want}")
            elif dims.setdefault(sym, size) != size:
                problems.append(f"{name}: dimension {sym} is {size}, elsewhere {dims[sym]}")
        if not _dtype_ok(spec["dtype"], arr.dtype):
            problems.append(f"{name}: dtype {arr.dtype}, schema wants {spec['dtype']}")
    if problems:
        raise ShardError("; ".join(problems))
    return dims


def _check_attrs(attrs: Mapping[str, Any], schema: Schema) -> list[str]:
    problems = []
    for key, spec in schema.attributes.items():
        if key not in attrs:
            problems.append(f"missing attribute {key}")
            continue
        value = attrs[key]
        kind = spec["type"]
        ok = {"int": lambda v: isinstance(v, (int, np.integer)),
              "float": lambda v: isinstance(v, (float, int, np.floating, np.integer)),
              "str": lambda v: isinstance(v, (str, bytes)),
              "str_list": lambda v: len(v) > 0 and all(isinstance(x, (str, bytes)) for x in v),
              }[kind](value)
        if not ok:
            problems.append(f"attribute {key}: {value!r} is not of type {kind}")
    classes = attrs.get("classes")
    if classes is not None:
        head = tuple(c.decode() if isinstance(c, bytes) else str(c)
                     for c in list(classes)[:len(OBJECTRON_CLASSES)])
        if head != OBJECTRON_CLASSES:
            problems.append("attribute classes must start with the nine Objectron classes in "
                            "alphabetical order")
    return problems


def store_samples(samples) -> np.ndarray:
    """Samples (..., 4) rgb + sigma as stored: rgb clipped to [0, 1], sigma to [0, SIGMA_MAX]
    (NaN -> 0, +inf -> SIGMA_MAX), float16."""
    s = np.array(samples, dtype=np.float32)
    s = np.nan_to_num(s, nan=0.0, posinf=SIGMA_MAX, neginf=0.0)
    s[..., :3] = np.clip(s[..., :3], 0.0, 1.0)
    s[..., 3] = np.clip(s[..., 3], 0.0, SIGMA_MAX)
    return s.astype(np.float16)


def write_shard(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                attrs: Mapping[str, Any]) -> Path:
    """Write one shard atomically: to a temporary beside ``path`` (unique per process and call,
    :func:`nerflocbench.atomic.atomic_path`), flushed to disk, then renamed into place; a failed
    write leaves no temporary and no partial shard.

    Args:
        arrays: every dataset of the schema, by path (``views/fine/samples`` ...). ``samples``
            may be given as float32; sigma is clamped to [0, SIGMA_MAX] and stored as float16.
        attrs: every attribute of the schema except ``schema_version`` and ``toolkit_version``,
            which the writer sets, and ``conventions`` / ``sigma_max`` (defaults provided).
    """
    schema = load_schema()
    path = Path(path)
    arrays = dict(arrays)
    for stream in schema.streams:
        key = f"views/{stream}/samples"
        if key in arrays and np.asarray(arrays[key]).dtype != np.float16:
            arrays[key] = store_samples(arrays[key])
    for name, spec in schema.datasets.items():
        if name not in arrays:
            continue
        if spec["dtype"] == "str":
            arrays[name] = np.asarray([str(v) for v in arrays[name]], dtype=str)
        else:
            arrays[name] = np.asarray(arrays[name]).astype(spec["dtype"], copy=False)
    check_arrays(arrays, schema)
    full_attrs = {"conventions": json.dumps(CONVENTIONS, sort_keys=True), "sigma_max": SIGMA_MAX,
                  **dict(attrs), "schema_version": schema.version,
                  "toolkit_version": __version__}
    problems = _check_attrs(full_attrs, schema)
    if problems:
        raise ShardError(f"{path.name}: " + "; ".join(problems))

    path.parent.mkdir(parents=True, exist_ok=True)
    str_dtype = h5py.string_dtype(encoding="utf-8")
    with atomic_path(path, fsync=True) as tmp, h5py.File(tmp, "w") as f:
        for key, value in full_attrs.items():
            if isinstance(value, (list, tuple)):
                f.attrs.create(key, [str(v) for v in value], dtype=str_dtype)
            else:
                f.attrs[key] = value
        for name, spec in schema.datasets.items():
            arr = arrays[name]
            if spec["dtype"] == "str":
                f.create_dataset(name, data=[str(v) for v in arr], dtype=str_dtype)
                continue
            kwargs = {}
            if arr.ndim >= 3 and arr.shape[0] > 0 and arr.size > 4096:
                kwargs = {"chunks": (1,) + arr.shape[1:]}
            f.create_dataset(name, data=arr, **kwargs)
        f.flush()
    return path


def _attr(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.dtype.kind in ("O", "S", "U"):
        return [v.decode() if isinstance(v, bytes) else str(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


class Shard:
    """Read access to one shard; datasets are read lazily (``shard['views/fine/samples'][i]``).

    Attributes:
        path, attrs (dict, decoded), num_views V, num_objects O, classes (list of str).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise ShardError(f"{self.path}: no such shard")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError as exc:
            raise ShardError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        self.attrs = {k: _attr(v) for k, v in self.file.attrs.items()}
        schema = load_schema()
        version = self.attrs.get("schema_version")
        if not isinstance(version, int):
            self.close()
            raise ShardError(f"{self.path}: no schema_version attribute; not a NeRFLocBench shard")
        if version > schema.version:
            self.close()
            raise ShardError(f"{self.path}: written with shard schema version {version}, newer "
                             f"than this toolkit's {schema.version}; upgrade nerflocbench")
        if version < 1:
            self.close()
            raise ShardError(f"{self.path}: unknown shard schema version {version}")
        if version < schema.version:
            self.close()
            raise ShardError(f"{self.path}: written with shard schema version {version}; this "
                             f"toolkit reads version {schema.version} (per-view sample ranges):"
                             f" rebuild the benchmark")

    def __getitem__(self, name: str) -> h5py.Dataset:
        try:
            return self.file[name]
        except KeyError:
            raise ShardError(f"{self.path}: no dataset {name}") from None

    @property
    def num_views(self) -> int:
        return int(self.file["views/frame_index"].shape[0])

    @property
    def num_objects(self) -> int:
        return int(self.file["objects/instance_id"].shape[0])

    @property
    def classes(self) -> list[str]:
        return list(self.attrs["classes"])

    def categories(self) -> list[str]:
        return [c.decode() if isinstance(c, bytes) else str(c)
                for c in self.file["objects/category"][()]]

    def read_view(self, i: int, names: list[str] | None = None) -> dict[str, np.ndarray]:
        """All (or the named) per-view datasets of view ``i`` as numpy arrays."""
        names = names or [n for n in load_schema().datasets if n.startswith("views/")]
        out = {}
        for n in names:
            ds = self.file[n]
            out[n] = ds[i]
        return out

    def close(self) -> None:
        try:
            self.file.close()
        except Exception:  # noqa: BLE001 - closing a half-open file must not mask the real error
            pass

    def __enter__(self) -> "Shard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_shard(path: str | os.PathLike) -> Shard:
    """Open a shard for reading; refuses unknown or newer schema versions with a clear message."""
    return Shard(path)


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
    problems = _check_attrs(shard.attrs, schema)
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


# --------------------------------------------------------------------------------------------
# the files of a built benchmark
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BenchLayout:
    """The files of a built benchmark folder, the one definition of its layout::

        ROOT/manifest.json                  the manifest (:mod:`.manifest`)
        ROOT/shards/<name>.h5               one shard per clip (``clip_shard_name``)
        ROOT/fields/<name>/field.pt         the clip's fitted NeRF (and its metrics.json)
        ROOT/build_failures.json            clips that failed (``build --keep-going``)

    A manifest entry's ``file`` is the shard's path relative to ROOT (``shards/<name>.h5``);
    the field folder of a shard is named by the shard file's stem.
    """

    root: Path

    MANIFEST_NAME = "manifest.json"
    SHARDS_DIR = "shards"
    FIELDS_DIR = "fields"
    FIELD_NAME = "field.pt"
    FAILURES_NAME = "build_failures.json"

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    @property
    def manifest(self) -> Path:
        return self.root / self.MANIFEST_NAME

    @property
    def shards_dir(self) -> Path:
        return self.root / self.SHARDS_DIR

    @property
    def fields_dir(self) -> Path:
        return self.root / self.FIELDS_DIR

    @property
    def failures(self) -> Path:
        return self.root / self.FAILURES_NAME

    def is_bench(self) -> bool:
        """Whether ROOT holds a manifest (a built, or partly built, benchmark)."""
        return self.manifest.is_file()

    @classmethod
    def shard_file(cls, shard) -> str:
        """The manifest's ``file`` of a shard in ROOT/shards, given its file name or path
        (only the name counts): ``shards/<name>``."""
        return f"{cls.SHARDS_DIR}/{Path(str(shard)).name}"

    def shard_entry_file(self, clip_id: str) -> str:
        """The manifest's ``file`` of ``clip_id``'s shard: ``shards/<clip_shard_name>``."""
        return self.shard_file(clip_shard_name(clip_id))

    def shard_path(self, clip_id: str) -> Path:
        """ROOT/shards/<clip_shard_name(clip_id)>."""
        return self.root / self.shard_entry_file(clip_id)

    def entry_path(self, entry) -> Path:
        """The shard file a manifest entry (a dict with ``file``) names."""
        return self.root / str(entry.get("file", "") if isinstance(entry, dict) else entry)

    def field_dir(self, shard) -> Path:
        """ROOT/fields/<stem>: the field folder of a shard (its file name, manifest ``file``
        or path; only the stem counts)."""
        return self.fields_dir / Path(str(shard)).stem

    def field_path(self, shard) -> Path:
        """ROOT/fields/<stem>/field.pt of a shard (see :meth:`field_dir`)."""
        return self.field_dir(shard) / self.FIELD_NAME

    def clip_field_path(self, clip_id: str) -> Path:
        """ROOT/fields/<stem of clip_shard_name(clip_id)>/field.pt."""
        return self.field_path(clip_shard_name(clip_id))

    def read_manifest(self) -> dict:
        """The manifest as a dict. Raises :class:`NerfLocBenchError` (one line) when it is
        missing, not valid JSON or not a JSON object."""
        path = self.manifest
        if not path.is_file():
            raise NerfLocBenchError(f"{self.root}: no {self.MANIFEST_NAME}; build the benchmark "
                                    f"first")
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError) as exc:  # (RecursionError: nested deeply)
            raise NerfLocBenchError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise NerfLocBenchError(f"{path}: not a benchmark manifest (not a JSON object)")
        return doc


def entry_problems(shard: Shard, entry: Mapping[str, Any]) -> list[str]:
    """Where a manifest entry disagrees with its shard (clip id, view and object counts)."""
    problems = []
    if shard.attrs.get("clip_id") != entry.get("clip_id"):
        problems.append(f"manifest.json lists clip {entry.get('clip_id')!r}, the shard is "
                        f"{shard.attrs.get('clip_id')!r}")
    for key, have in (("views", shard.num_views), ("objects", shard.num_objects)):
        if key in entry and entry[key] != have:
            problems.append(f"manifest.json lists {entry[key]} {key}, the shard has {have}")
    return problems


def bench_entry_problems(bench_dir: str | os.PathLike) -> list[str]:
    """Where a benchmark's manifest disagrees with itself or with its shards (steps 0 and 2
    of :mod:`.verify`, without the shards' values and checksums), as the lines
    :func:`~.manifest.validate_bench` gives them (which lists these among the rest)."""
    from .verify import bench_problems  # verify imports this module
    return bench_problems(bench_dir, values=False, checksums=False)


# --------------------------------------------------------------------------------------------
# what score and train-model check before reading a benchmark
# --------------------------------------------------------------------------------------------
def verify_bench(bench_dir: str | os.PathLike, splits=None, *, checksums: bool = True) -> dict:
    """Check a benchmark before it is read; return its manifest. The one verification:
    :func:`nerflocbench.dataset.verify.verify_bench` (values, manifest consistency, checksums;
    raises :class:`ShardError`, one line naming the file)."""
    from .verify import verify_bench as _verify  # verify imports this module
    return _verify(bench_dir, splits, checksums=checksums)
