"""HDF5 shards: one file per clip, laid out by ``data_specs/shard_schema.yaml``.

The schema file is the single definition: :func:`write_shard` checks what it writes against it,
:func:`open_shard` refuses files written with an unknown or newer schema version, and
:func:`validate_shard` (``nerflocbench validate``) reports every deviation. The files of a
built benchmark (``manifest.json``, ``shards/``, ``fields/<stem>/field.pt``) are laid out by
:class:`BenchLayout`, and :func:`verify_bench` checks one before it is read.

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

import hashlib
import json
import os
import re
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np
import yaml

from .. import __version__
from ..atomic import atomic_path, write_json_atomic
from ..errors import NerfLocBenchError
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
    """Every deviation of the shard from the schema, as lines (empty when it conforms)."""
    try:
        shard = open_shard(path)
    except ShardError as exc:
        return [str(exc)]
    with shard:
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
    return [f"{Path(path).name}: {p}" for p in problems]


def _check_values(shard: Shard, schema: Schema) -> list[str]:
    """Value-level checks beyond shapes: ids in range, poses rigid, depths ordered."""
    problems = []
    classes = shard.classes
    cid = shard.file["objects/category_id"][()]
    if cid.size and (cid.min() < 0 or cid.max() >= len(classes)):
        problems.append("objects/category_id out of range of the classes attribute")
    elif cid.size:
        cats = shard.categories()
        for c, i in zip(cats, cid):
            if classes[int(i)] != c:
                problems.append(f"objects/category {c!r} disagrees with category_id {int(i)}")
                break
    poses = shard.file["views/cam_to_world"][()]
    if not np.all(np.isfinite(poses)):
        problems.append("views/cam_to_world has non-finite values")
    else:
        r = poses[:, :3, :3]
        err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max() if len(r) else 0.0
        if err > 1e-4:
            problems.append(f"views/cam_to_world rotations are not orthonormal (error {err:.2e})")
    for stream in schema.streams:
        t = shard.file[f"views/{stream}/t"][()]
        if t.shape[-1] > 1 and not np.all(np.diff(t, axis=-1) > 0):
            problems.append(f"views/{stream}/t is not increasing")
        if t.size and (t.min() < shard.attrs["near"] - 1e-4 or t.max() > shard.attrs["far"] + 1e-4):
            problems.append(f"views/{stream}/t leaves [near, far]")
    vis = shard.file["views/gt_visibility"][()]
    if vis.size and (np.nanmin(vis) < 0 or np.nanmax(vis) > 1):
        problems.append("views/gt_visibility outside [0, 1]")
    problems.extend(nonfinite_problems(shard, GROUND_TRUTH_DATASETS + tuple(
        f"views/{s}/K" for s in schema.streams) + ("views/up",)))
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
        ROOT/.verify_cache.json             shards already hashed by ``verify_bench``

    A manifest entry's ``file`` is the shard's path relative to ROOT (``shards/<name>.h5``);
    the field folder of a shard is named by the shard file's stem.
    """

    root: Path

    MANIFEST_NAME = "manifest.json"
    SHARDS_DIR = "shards"
    FIELDS_DIR = "fields"
    FIELD_NAME = "field.pt"
    FAILURES_NAME = "build_failures.json"
    VERIFY_CACHE_NAME = ".verify_cache.json"     # see verify_bench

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

    @property
    def verify_cache(self) -> Path:
        return self.root / self.VERIFY_CACHE_NAME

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
        except (OSError, ValueError) as exc:
            raise NerfLocBenchError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise NerfLocBenchError(f"{path}: not a benchmark manifest (not a JSON object)")
        return doc


_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def shard_filename(clip_id: str) -> str:
    """File name of a clip's shard: the clip id with path separators as ``__`` (``chair__batch-24__33.h5``)."""
    return _SAFE.sub("_", clip_id.replace("/", "__")) + ".h5"


def clip_shard_name(clip_id: str) -> str:
    """File name of a clip's shard, unique per exact clip id (the one home of the name; the
    clip's NeRF goes to ``fields/<name without .h5>``).

    A readable id (ASCII letters, digits, ``._-``, ``/`` separators, no ``__``) keeps
    :func:`shard_filename`'s name (``chair/batch-24/33`` -> ``chair__batch-24__33.h5``); any
    other id, whose slug loses information (``cam ü 1`` and ``cam é 1`` both slug to
    ``cam_1``), gets the slug plus the first 10 hex digits of the sha256 of its exact UTF-8
    text (``cam_1-<hash>.h5``)."""
    slug = shard_filename(clip_id)
    if "__" not in clip_id and slug == clip_id.replace("/", "__") + ".h5":
        return slug
    digest = hashlib.sha256(clip_id.encode("utf-8", "surrogatepass")).hexdigest()[:10]
    return f"{slug[:-3]}-{digest}.h5"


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
    """Disagreements of a benchmark's manifest entries with their (readable) shards, as
    ``"<file>: <problem>"`` lines; what :func:`~.manifest.validate_bench` reports
    (missing files, unreadable shards, a broken manifest) is left to it."""
    layout = BenchLayout(bench_dir)
    try:
        entries = list(layout.read_manifest()["shards"])
    except (NerfLocBenchError, KeyError, TypeError):
        return []
    problems = []
    for entry in entries:
        if not isinstance(entry, dict) or not layout.entry_path(entry).is_file():
            continue
        try:
            shard = open_shard(layout.entry_path(entry))
        except ShardError:
            continue
        with shard:
            problems.extend(f"{entry['file']}: {p}" for p in entry_problems(shard, entry))
    return problems


# --------------------------------------------------------------------------------------------
# what score and train-model check before reading a benchmark
# --------------------------------------------------------------------------------------------
#: The benchmark's record of shards already checked against the manifest
#: (:attr:`BenchLayout.verify_cache`): relative file -> size, mtime_ns, ctime_ns, inode and
#: sha256 when it was hashed.
VERIFY_CACHE_NAME = BenchLayout.VERIFY_CACHE_NAME
#: A file changed less than this many seconds before it was hashed is not remembered (a
#: second change within the file system's time resolution would not show in its stat).
_RACY_SECONDS = 2.0
#: This process's memory of hashed files: (resolved path, stat key) -> sha256.
_VERIFIED: dict[tuple, str] = {}


def _stat_key(st: os.stat_result) -> list[int]:
    return [int(st.st_size), int(st.st_mtime_ns), int(st.st_ctime_ns), int(st.st_ino)]


def _load_verify_cache(bench: Path) -> dict:
    try:
        doc = json.loads(BenchLayout(bench).verify_cache.read_text())
        files = doc["files"]
        return files if isinstance(files, dict) else {}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _save_verify_cache(bench: Path, files: dict) -> None:
    """Best effort: a read-only benchmark is verified again next time, nothing more."""
    try:
        write_json_atomic(BenchLayout(bench).verify_cache,
                          {"format": "nerflocbench-verify-cache", "files": files}, indent=2)
    except OSError:
        pass


def _cached_sha256(path: Path, rel: str, disk: dict) -> tuple[str, bool]:
    """(sha256 of ``path``, whether ``disk`` changed): from this process's memory or the
    benchmark's cache when the file's size, times and inode are those it was hashed with,
    else hashed with :func:`~.manifest.file_sha256` (the function ``validate`` uses)."""
    from . import manifest as _manifest  # manifest imports this module
    st = os.stat(path)
    key = _stat_key(st)
    mem_key = (str(path.resolve()), tuple(key))
    if mem_key in _VERIFIED:
        return _VERIFIED[mem_key], False
    rec = disk.get(rel)
    if isinstance(rec, dict) and rec.get("stat") == key and isinstance(rec.get("sha256"), str):
        _VERIFIED[mem_key] = rec["sha256"]
        return rec["sha256"], False
    digest = _manifest.file_sha256(path)
    changed_at = max(st.st_mtime_ns, st.st_ctime_ns) / 1e9
    if _stat_key(os.stat(path)) == key and time.time() - changed_at >= _RACY_SECONDS:
        _VERIFIED[mem_key] = digest
        disk[rel] = {"stat": key, "sha256": digest}
        return digest, True
    return digest, False


def verify_bench(bench_dir: str | os.PathLike, splits=None) -> dict:
    """Check a benchmark before ``score`` or ``train-model`` reads it; return its manifest.

    The manifest must have this toolkit's shard schema version; every shard with views in
    ``splits`` (None: every shard) must exist with the manifest's size and sha256 (hashed
    once per file: remembered in this process and in ``BENCH/.verify_cache.json``, keyed by
    size, modification / change times and inode), agree with its entry (views, objects) and
    hold finite ground truth (:data:`GROUND_TRUTH_DATASETS`).

    Raises:
        ShardError: one line naming the file, for the first problem found.
    """
    from .splits import view_in_split
    layout = BenchLayout(bench_dir)
    bench, path = layout.root, layout.manifest
    try:
        manifest = layout.read_manifest()
    except NerfLocBenchError as exc:
        raise ShardError(str(exc)) from None
    if not isinstance(manifest.get("shards"), list):
        raise ShardError(f"{path}: not a benchmark manifest (no list of shards)")
    version, supported = manifest.get("schema_version"), load_schema().version
    if version != supported:
        if isinstance(version, int) and version > supported:
            hint = "upgrade nerflocbench"
        else:
            hint = "rebuild the benchmark"
        raise ShardError(f"{path}: shard schema version {version!r}; this toolkit reads "
                         f"version {supported}: {hint}")
    disk = _load_verify_cache(bench)
    dirty = False
    try:
        for entry in manifest["shards"]:
            file = entry.get("file") if isinstance(entry, dict) else None
            if not isinstance(file, str):
                raise ShardError(f"{path}: a shard entry without a file")
            if splits is not None and not any(
                    view_in_split(s, entry.get("split"), v)
                    for s in splits for v in range(int(entry.get("views", 0)))):
                continue
            f = layout.entry_path(file)
            if not f.is_file():
                raise ShardError(f"{f}: missing (listed in {path})")
            size = f.stat().st_size
            if size != entry.get("bytes"):
                raise ShardError(f"{f}: size {size} bytes, the manifest's is "
                                 f"{entry.get('bytes')}: the shard changed after the build; "
                                 f"rebuild it (`nerflocbench validate` lists every problem)")
            digest, changed = _cached_sha256(f, file, disk)
            dirty |= changed
            if digest != entry.get("sha256"):
                raise ShardError(f"{f}: checksum differs from the manifest's: the shard "
                                 f"changed after the build; rebuild it (`nerflocbench "
                                 f"validate` lists every problem)")
            with open_shard(f) as shard:
                problems = entry_problems(shard, entry) + nonfinite_problems(shard)
            if problems:
                raise ShardError(f"{f}: {'; '.join(problems)}")
    finally:
        if dirty:
            _save_verify_cache(bench, disk)
    return manifest
