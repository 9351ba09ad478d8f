"""The one verification of a built benchmark, shared by every command that reads one.

``nerflocbench validate`` lists every problem (:func:`bench_problems`); ``score``,
``train-model``, ``ablate``, ``track`` and the demo refuse a benchmark at its first problem
(:func:`verify_bench`: one line naming the file and what is wrong in it). The same checks, in
this order:

0. the manifest itself: readable JSON, a NeRFLocBench manifest (``format``, ``config``,
   ``config_hash``, ``splits``, ``shards``) of this toolkit's shard schema version;
1. values, of each shard read (:func:`~.shard_checks.shard_problems`: the schema, then finite and
   plausible intrinsics, poses, sample depths, ground truth and visibilities, category ids
   inside the class list, image sizes and box sizes inside the plausibility bounds of
   :mod:`.shard_checks`). Cheap: the small datasets only, never the sample arrays;
2. manifest consistency: each clip and each shard file listed once; each entry's ``split``
   the split its clip has in the ``splits`` lists (and every listed clip an entry); every
   ``file`` a relative path inside the benchmark (not absolute, no ``..``, no backslash, no
   symbolic link out of it: such a file is never opened); each entry agrees with its shard
   in what the readers take from the entry: clip id, view and object counts, build
   configuration, the held-out PSNR (``nerf_psnr_heldout``, the raw protocol's: the one a
   shard records and the build flags on, :func:`~.build.raw_psnr`; an entry's
   ``nerf_psnr_heldout_aligned`` is recorded beside it, never flagged on), and ``poor_fit``
   (a poor fit is left out of training and scoring) with that PSNR and the configuration's
   ``min_psnr``;
3. checksums: each shard's size and sha256 those of the manifest.

Values come first so that a shard edited and re-signed is named for what is wrong in it; a
shard changed without re-signing usually fails a value check too, or else its checksum.

Checksums are computed once per file and remembered, in this process and in the user's cache
folder (:func:`cache_dir`: ``$NERFLOCBENCH_CACHE_DIR``, else ``$XDG_CACHE_HOME/nerflocbench``,
else ``~/.cache/nerflocbench``), keyed by the file's resolved path, device and inode, size,
modification and change times (``st_ctime_ns``, which no user can set): never inside the
benchmark, whose ``.verify_cache.json`` (written by earlier versions) is ignored, since whoever
hands over a benchmark could write one vouching for any bytes. The value and consistency
checks of a shard are remembered in this process only, under the same key.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Iterable, Iterator, Mapping, Sequence

from ..atomic import write_json_atomic
from ..errors import NerfLocBenchError
from .. import hashing
from .layout import BenchLayout
from .manifest import load_manifest
from .reader import Shard, open_shard
from .schema import ShardError, load_schema
from .shard_checks import shard_problems
from .splits import CLIP_SPLITS, view_in_split

__all__ = ["MANIFEST_SPLITS", "CACHE_ENV", "CACHE_NAME", "LEGACY_CACHE_NAME", "cache_dir",
           "entry_path_problem", "check_entry_file", "entry_problems", "bench_problems",
           "validate_bench", "verify_bench"]

#: The clip splits a manifest's ``splits`` and entries name (``test-views`` are views of
#: ``train`` clips, never a clip's split).
MANIFEST_SPLITS = CLIP_SPLITS
#: The environment variable naming the cache folder (tests point it at a temporary folder).
CACHE_ENV = "NERFLOCBENCH_CACHE_DIR"
#: The cache of verified checksums, in :func:`cache_dir`.
CACHE_NAME = "verified-shards.json"
CACHE_FORMAT = "nerflocbench-verified-shards"
#: At most this many files are remembered (the least recently verified are forgotten).
CACHE_MAX_FILES = 20000
#: The name of the in-bench cache of earlier versions: ignored, never trusted nor written.
LEGACY_CACHE_NAME = ".verify_cache.json"
#: A file changed less than this many seconds before it was checked is not remembered (a
#: second change within the file system's time resolution would not show in its stat).
_RACY_SECONDS = 2.0
#: This process's memory of hashed files: (resolved path, identity) -> sha256.
_VERIFIED: dict[tuple, str] = {}
#: This process's memory of the value and entry checks of a shard: key -> (values, entry).
_CHECKED: dict[tuple, tuple[list[str], list[str]]] = {}
_REQUIRED = ("format", "schema_version", "config", "config_hash", "splits", "shards")
_HINT = "(`nerflocbench validate` lists every problem)"


# --------------------------------------------------------------------------------------------
# the cache of verified checksums (the user's, outside every benchmark)
# --------------------------------------------------------------------------------------------
def cache_dir() -> Path:
    """The toolkit's cache folder: ``$NERFLOCBENCH_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/nerflocbench``, else ``~/.cache/nerflocbench`` (not created here)."""
    own = os.environ.get(CACHE_ENV)
    if own:
        return Path(own).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "nerflocbench"


def _identity(st: os.stat_result) -> list[int]:
    """What a file's checksum is remembered under: device, inode, size, mtime_ns, ctime_ns."""
    return [int(st.st_dev), int(st.st_ino), int(st.st_size), int(st.st_mtime_ns),
            int(st.st_ctime_ns)]


def _settled(st: os.stat_result) -> bool:
    return time.time() - max(st.st_mtime_ns, st.st_ctime_ns) / 1e9 >= _RACY_SECONDS


def _load_cache() -> dict:
    try:
        doc = json.loads((cache_dir() / CACHE_NAME).read_text())
        files = doc["files"] if doc.get("format") == CACHE_FORMAT else {}
        return files if isinstance(files, dict) else {}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def _save_cache(new: dict) -> None:
    """Merge ``new`` records into the cache file (read again just before, so that processes
    verifying side by side lose little); best effort: an unwritable cache folder only means
    hashing again next time."""
    try:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        files = {**_load_cache(), **new}
        if len(files) > CACHE_MAX_FILES:
            def when(item):
                at = item[1].get("at") if isinstance(item[1], dict) else None
                return at if isinstance(at, (int, float)) else 0.0
            files = dict(sorted(files.items(), key=when)[-CACHE_MAX_FILES:])
        write_json_atomic(folder / CACHE_NAME, {"format": CACHE_FORMAT, "files": files})
    except OSError:
        pass


def _cached_sha256(path: Path, disk: dict, new: dict) -> str:
    """sha256 of ``path``: from this process's memory or the user's cache (``disk``) when the
    file's :func:`_identity` is the one it was hashed with, else hashed with
    :func:`nerflocbench.hashing.file_sha256` (the function the manifest's checksums were made
    with) and remembered (in ``new``, for the cache file) once the file has settled."""
    real = path.resolve()
    st = os.stat(real)
    ident = _identity(st)
    mem_key = (str(real), tuple(ident))
    if mem_key in _VERIFIED:
        return _VERIFIED[mem_key]
    rec = disk.get(str(real))
    if isinstance(rec, dict) and rec.get("id") == ident and isinstance(rec.get("sha256"), str):
        _VERIFIED[mem_key] = rec["sha256"]
        return rec["sha256"]
    digest = hashing.file_sha256(real)
    if _identity(os.stat(real)) == ident and _settled(st):
        _VERIFIED[mem_key] = digest
        new[str(real)] = {"id": ident, "sha256": digest, "at": time.time()}
    return digest


# --------------------------------------------------------------------------------------------
# the checks
# --------------------------------------------------------------------------------------------
def entry_path_problem(root: str | os.PathLike, file) -> str | None:
    """Why a manifest entry's ``file`` is not a relative path inside the benchmark at ``root``
    (None when it is): not a non-empty string, absolute, with a backslash or a ``..`` part,
    or leading out of it through a symbolic link."""
    if not isinstance(file, str) or not file.strip():
        return "no file name"
    if "\\" in file:
        return "a backslash in the path"
    if PurePosixPath(file).is_absolute() or PureWindowsPath(file).drive:
        return "an absolute path"
    if ".." in PurePosixPath(file).parts:
        return "a path climbing out with '..'"
    base = Path(root).resolve()
    target = (base / file).resolve()
    if target != base and base not in target.parents:
        return f"a symbolic link out of the benchmark (to {target})"
    return None


def _outside_message(manifest_path: Path, entry: dict, why: str) -> str:
    return (f"{manifest_path}: the file {entry.get('file')!r} of clip {entry.get('clip_id')!r} "
            f"is not a relative path inside the benchmark: {why}")


def check_entry_file(root: str | os.PathLike, entry: dict) -> None:
    """Refuse a manifest entry whose ``file`` is not a relative path inside the benchmark at
    ``root`` (:func:`entry_path_problem`): a reader's last guard, so that no shard outside a
    benchmark is ever opened, verified or not.

    Raises:
        ShardError: one line naming the manifest, the entry's file and why.
    """
    why = entry_path_problem(root, entry.get("file") if isinstance(entry, dict) else None)
    if why is not None:
        raise ShardError(_outside_message(BenchLayout(root).manifest, dict(entry or {}), why))


def _manifest_problems(layout: BenchLayout, manifest: dict) -> list[str]:
    """Step 0: the manifest's own keys and schema version (nothing else is checked without)."""
    path = layout.manifest
    missing = [k for k in _REQUIRED if k not in manifest]
    if missing:
        return [f"{path}: not a benchmark manifest (missing key {', '.join(missing)})"]
    if manifest["format"] != "nerflocbench-manifest":
        return [f"{path}: format {manifest['format']!r} is not nerflocbench-manifest"]
    version, supported = manifest["schema_version"], load_schema().version
    if version != supported:
        hint = ("upgrade nerflocbench" if isinstance(version, int) and version > supported
                else "rebuild the benchmark")
        return [f"{path}: shard schema version {version!r}; this toolkit reads version "
                f"{supported}: {hint}"]
    problems = []
    if not isinstance(manifest["shards"], list):
        problems.append(f"{path}: shards is not a list of entries")
    if not isinstance(manifest["config"], dict):
        problems.append(f"{path}: config is not the build configuration (an object)")
    splits = manifest["splits"]
    if not isinstance(splits, dict) or not all(
            isinstance(ids, list) and all(isinstance(c, str) for c in ids)
            for ids in splits.values()):
        problems.append(f"{path}: splits is not an object of lists of clip ids")
    elif set(splits) - set(MANIFEST_SPLITS):
        other = ", ".join(sorted(set(splits) - set(MANIFEST_SPLITS)))
        problems.append(f"{path}: splits names {other}; a clip's split is one of "
                        f"{', '.join(MANIFEST_SPLITS)}")
    return problems


def _selected(entry, splits: Sequence[str] | None) -> bool:
    """Whether ``entry`` has views in one of ``splits`` (None: every entry); a malformed entry
    is always selected (checked)."""
    if splits is None or not isinstance(entry, dict):
        return True
    split, views = entry.get("split"), entry.get("views")
    if split not in MANIFEST_SPLITS or not isinstance(views, int) or isinstance(views, bool):
        return True
    return any(view_in_split(s, split, v) for s in splits for v in range(views))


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


def _entry_problems(shard, entry: dict, manifest: dict) -> list[str]:
    """Where a manifest entry disagrees with its (open, conforming) shard."""
    problems = entry_problems(shard, entry)
    a = shard.attrs
    psnr = float(a["nerf_psnr_heldout"])
    for where, want in (("the manifest's", manifest["config_hash"]),
                        ("its manifest entry's", entry.get("config_hash", a["config_hash"]))):
        if a["config_hash"] != want:
            problems.append(f"built with configuration {str(a['config_hash'])[:12]}..., "
                            f"{where} is {str(want)[:12]}...")
            break
    listed = entry.get("nerf_psnr_heldout", psnr)
    if not _same_psnr(listed, psnr):
        problems.append(f"manifest.json lists held-out PSNR {listed!r}, the shard's is "
                        f"{psnr:.4f} dB (the raw protocol's, which poor_fit is decided on)")
    aligned = entry.get("nerf_psnr_heldout_aligned")
    if aligned is not None and (isinstance(aligned, bool)
                                or not isinstance(aligned, (int, float))):
        problems.append(f"manifest.json: nerf_psnr_heldout_aligned {aligned!r} is not a number")
    min_psnr = manifest["config"].get("min_psnr")
    try:
        poor = min_psnr is not None and psnr < float(min_psnr)
    except (TypeError, ValueError):
        poor = None
    if poor is None:
        problems.append(f"manifest.json: config min_psnr {min_psnr!r} is not a number")
    elif bool(entry.get("poor_fit", False)) != poor:
        rule = "no min_psnr" if min_psnr is None else f"min_psnr {min_psnr}"
        problems.append(f"manifest.json says poor_fit {bool(entry.get('poor_fit', False))}, "
                        f"but the shard's held-out PSNR {psnr:.2f} dB with the configuration's "
                        f"{rule} makes it {poor}")
    return problems


def _same_psnr(listed, psnr: float) -> bool:
    """Whether a manifest's PSNR is the shard's (both NaN for a fit without held-out frames)."""
    if isinstance(listed, bool) or not isinstance(listed, (int, float)):
        return False
    if listed != listed or psnr != psnr:
        return listed != listed and psnr != psnr
    return abs(float(listed) - psnr) <= 1e-9 * max(1.0, abs(psnr))


def _shard_checks(path: Path, entry: dict, manifest: dict) -> tuple[list[str], list[str]]:
    """(value problems, entry problems) of the shard at ``path`` (inside the bench, a file),
    remembered in this process under the file's identity, the entry and the manifest's
    configuration."""
    real = path.resolve()
    st = os.stat(real)
    key = (str(real), tuple(_identity(st)),
           json.dumps(entry, sort_keys=True, default=str), manifest["config_hash"],
           json.dumps(manifest["config"].get("min_psnr")))
    if key in _CHECKED:
        return _CHECKED[key]
    try:
        shard = open_shard(real)
    except ShardError as exc:
        text = str(exc)
        prefix = f"{real}: "
        return ([text[len(prefix):] if text.startswith(prefix) else text], [])
    with shard:
        value_problems = shard_problems(shard)
        # the entry checks read attributes the schema guarantees: on a conforming shard only
        entry_problems = [] if value_problems else _entry_problems(shard, entry, manifest)
    result = (value_problems, entry_problems)
    if _settled(st):
        _CHECKED[key] = result
    return result


def _problems(bench_dir: str | os.PathLike, splits: Sequence[str] | None = None,
              values: bool = True, checksums: bool = True,
              manifest: dict | None = None) -> Iterator[str]:
    """Every problem of a benchmark, in the order of the module docstring's steps, lazily
    (the checksums of step 3 are only computed when asked for). ``manifest``: the benchmark's
    manifest when the caller has read it (:func:`~.manifest.load_manifest`), else read here."""
    layout = BenchLayout(bench_dir)
    man = layout.manifest
    if manifest is None:
        try:
            manifest = load_manifest(layout.root)[0]
        except NerfLocBenchError as exc:
            yield str(exc)
            return
    head = _manifest_problems(layout, manifest)
    if head:
        yield from head
        return
    entries = manifest["shards"]
    bad_entries, unsafe, missing = [], {}, set()
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("clip_id"), str):
            bad_entries.append(f"{man}: shard entry {i} is not an object with a clip_id")
            continue
        why = entry_path_problem(layout.root, entry.get("file"))
        if why is not None:
            unsafe[i] = why
        elif not layout.entry_path(entry).is_file():
            missing.add(i)
    usable = [i for i, e in enumerate(entries) if isinstance(e, dict)
              and isinstance(e.get("clip_id"), str) and i not in unsafe and i not in missing
              and _selected(e, splits)]
    checks = {}
    # 1. values
    for i in usable:
        path = layout.entry_path(entries[i])
        checks[i] = _shard_checks(path, entries[i], manifest)
        if values:
            yield from (f"{path}: {p}" for p in checks[i][0])
    # 2. manifest consistency
    yield from bad_entries
    yield from _consistency(layout, manifest, unsafe, missing)
    for i in usable:
        path = layout.entry_path(entries[i])
        yield from (f"{path}: {p}" for p in checks[i][1])
    # 3. checksums
    if not checksums:
        return
    disk, new = None, {}
    try:
        for i in usable:
            entry, path = entries[i], layout.entry_path(entries[i])
            size = path.stat().st_size
            if size != entry.get("bytes"):
                yield (f"{path}: size {size} bytes, the manifest's is {entry.get('bytes')}: "
                       f"the shard changed after the build; rebuild it {_HINT}")
                continue
            if disk is None:
                disk = _load_cache()
            if _cached_sha256(path, disk, new) != entry.get("sha256"):
                yield (f"{path}: checksum differs from the manifest's: the shard changed "
                       f"after the build; rebuild it {_HINT}")
    finally:
        if new:
            _save_cache(new)


def _consistency(layout: BenchLayout, manifest: dict, unsafe: dict, missing: set
                 ) -> Iterator[str]:
    """Step 2 without the shards' contents: each clip and file once, entries' splits those
    of the split lists, files inside the benchmark and present."""
    man = layout.manifest
    entries, splits = manifest["shards"], manifest["splits"]
    listed: dict[str, list[str]] = {}
    for split in MANIFEST_SPLITS:
        for cid in splits.get(split, []):
            listed.setdefault(cid, []).append(split)
    for cid, where in listed.items():
        if len(where) > 1:
            yield (f"{man}: clip {cid!r} is listed {len(where)} times in the split lists "
                   f"({', '.join(where)}); each clip is in one split, once")
    seen_clips: dict[str, int] = {}
    seen_files: dict[str, str] = {}
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("clip_id"), str):
            continue
        cid, file, split = entry["clip_id"], entry.get("file"), entry.get("split")
        seen_clips[cid] = seen_clips.get(cid, 0) + 1
        if seen_clips[cid] == 2:
            yield (f"{man}: clip {cid!r} has more than one shard entry (each clip is listed "
                   f"once)")
        if isinstance(file, str):
            if file in seen_files:
                yield (f"{man}: {file} is the shard of both {seen_files[file]!r} and {cid!r}")
            seen_files.setdefault(file, cid)
        if i in unsafe:
            yield _outside_message(man, entry, unsafe[i])
        elif i in missing:
            yield f"{layout.root / file}: missing (listed in {man} for clip {cid!r})"
        views = entry.get("views")
        if not isinstance(views, int) or isinstance(views, bool) or views < 0:
            yield f"{man}: clip {cid!r} has views {views!r}, not a count"
        if split not in MANIFEST_SPLITS:
            yield (f"{man}: clip {cid!r} has split {split!r}; a clip's split is one of "
                   f"{', '.join(MANIFEST_SPLITS)}")
        elif cid not in listed:
            yield f"{man}: clip {cid!r} ({split}) is in none of the split lists"
        elif len(listed[cid]) == 1 and listed[cid][0] != split:
            yield (f"{man}: clip {cid!r}: its entry says split {split!r}, the split lists say "
                   f"{listed[cid][0]!r}")
    for cid, where in listed.items():
        if cid not in seen_clips:
            yield (f"{man}: the split lists name clip {cid!r} ({where[0]}), which has no "
                   f"shard entry")
    poor = manifest.get("poor_fits")
    if poor is not None:
        marked = [e["clip_id"] for e in entries if isinstance(e, dict)
                  and isinstance(e.get("clip_id"), str) and e.get("poor_fit")]
        if not isinstance(poor, list) or sorted(map(str, poor)) != sorted(marked):
            yield (f"{man}: poor_fits {poor!r} is not the list of entries marked poor_fit "
                   f"({marked})")


# --------------------------------------------------------------------------------------------
# the two ways of asking
# --------------------------------------------------------------------------------------------
def bench_problems(bench_dir: str | os.PathLike, splits: Iterable[str] | None = None,
                   values: bool = True, checksums: bool = True) -> list[str]:
    """Every problem of a built benchmark (``nerflocbench validate``), as one-line messages
    naming the file, in the order of the module docstring's steps; empty when all is well.

    Args:
        splits: check the shards with views in these splits only (None: every shard); the
            manifest's consistency is always checked whole.
        values: run step 1 (the shards' schema and values); False: the manifest, the
            entries against their shards, and the checksums only.
        checksums: run step 3.
    """
    return list(_problems(bench_dir, None if splits is None else list(splits), values,
                          checksums))


def validate_bench(bench_dir: str | os.PathLike, check_shards: bool = True) -> list[str]:
    """Every problem of a built benchmark (``nerflocbench validate``), empty when all is well:
    :func:`bench_problems` (the shards' values when ``check_shards``, the manifest's
    consistency, the checksums)."""
    return bench_problems(bench_dir, values=check_shards)


def verify_bench(bench_dir: str | os.PathLike, splits: Iterable[str] | None = None, *,
                 checksums: bool = True, manifest: dict | None = None) -> dict:
    """Check a benchmark before it is read (``score``, ``train-model``, ``ablate``, ``track``,
    the demo); return its manifest.

    The checks of :func:`bench_problems`, stopping at the first problem: the manifest, then
    every shard with views in ``splits`` (None: every shard): its values, its entry, and
    (``checksums``) its size and sha256, hashed once per file (remembered in the user's cache,
    :func:`cache_dir`). The library's readers (``load_ground_truth``, ``predict_split``) pass
    ``checksums=False``: the commands that call them have verified the checksums already,
    and a caller of the library that edits shards on purpose need not re-sign them to read
    them; their values and entries are checked all the same. ``manifest``: the benchmark's
    manifest when the caller has read it (:class:`~.bench.Bench`), so that the file is read
    once; else it is read here (:func:`~.manifest.load_manifest`).

    Raises:
        ShardError: one line naming the file and the problem, the first found.
    """
    if manifest is None:
        try:
            manifest = load_manifest(bench_dir)[0]
        except NerfLocBenchError as exc:
            raise ShardError(str(exc)) from None
    for problem in _problems(bench_dir, None if splits is None else list(splits), True,
                             checksums, manifest):
        raise ShardError(problem)
    return manifest
