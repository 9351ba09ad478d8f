"""The benchmark manifest: ``manifest.json`` beside ``shards/``, listing every shard (the
folder's layout: :class:`~nerflocbench.dataset.layout.BenchLayout`). :func:`read_manifest` is
the one reader of the file (:class:`~nerflocbench.dataset.bench.Bench` reads it through it,
once per opened benchmark).

Keys: ``format`` ("nerflocbench-manifest"), ``schema_version``, ``toolkit_version``,
``config`` (the build configuration) and ``config_hash``, ``splits`` (train / val /
test-scenes: clip ids), ``test_views`` (the rule), ``shards`` (one entry per clip: clip_id, file,
split, views, objects, categories, nerf_psnr_heldout, config_hash, bytes, sha256, poor_fit),
``poor_fits`` and ``failures`` (clip id -> one-line reason).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from .. import __version__
from ..atomic import write_json_atomic
from ..errors import NerfLocBenchError
from ..hashing import file_sha256
from .layout import BenchLayout
from .schema import load_schema
from .splits import CLIP_SPLITS


#: The names of :class:`BenchLayout`, for callers that join them themselves.
MANIFEST_NAME = BenchLayout.MANIFEST_NAME
FAILURES_NAME = BenchLayout.FAILURES_NAME


def load_manifest(bench_dir: str | os.PathLike) -> tuple[dict, bytes]:
    """The manifest of the benchmark at ``bench_dir`` as a dict, with the file's bytes (whose
    sha256 older checkpoints and metrics recorded, :func:`is_manifest_hash`): the one read of
    ``manifest.json``.

    ``bench_dir`` may be an open :class:`~nerflocbench.dataset.bench.Bench`: then its manifest,
    read when it was opened, is returned without reading the file again.

    Raises:
        NerfLocBenchError: one line, when it is missing, not valid JSON or not a JSON object.
    """
    opened = getattr(bench_dir, "opened_manifest", None)
    if opened is not None:
        return opened
    layout = BenchLayout(bench_dir)
    path = layout.manifest
    if not path.is_file():
        raise NerfLocBenchError(f"{layout.root}: no {MANIFEST_NAME}; build the benchmark first")
    try:
        raw = path.read_bytes()
        doc = json.loads(raw)
    except (OSError, ValueError, RecursionError) as exc:  # (RecursionError: nested deeply)
        raise NerfLocBenchError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise NerfLocBenchError(f"{path}: not a benchmark manifest (not a JSON object)")
    return doc, raw


def read_manifest(bench_dir: str | os.PathLike) -> dict:
    """The manifest as a dict (:func:`load_manifest` without the bytes)."""
    return load_manifest(bench_dir)[0]


def write_manifest(out_dir: Path, entries: list[dict], config,
                   failures: dict[str, str]) -> Path:
    """Write ``manifest.json`` (atomically) listing shards, splits, sizes and checksums."""
    entries = sorted(entries, key=lambda e: e["clip_id"])
    splits = {s: [e["clip_id"] for e in entries if e["split"] == s]
              for s in CLIP_SPLITS}
    manifest = {
        "format": "nerflocbench-manifest",
        "schema_version": load_schema().version,
        "toolkit_version": __version__,
        "config": config.to_json(),
        "config_hash": config.hash(),
        "splits": splits,
        "test_views": "every 5th observation view (index % 5 == 4) of the train clips",
        "shards": entries,
        "poor_fits": [e["clip_id"] for e in entries if e.get("poor_fit")],
        "failures": failures,
    }
    return write_json_atomic(BenchLayout(out_dir).manifest, manifest, indent=2)


def merge_into_manifest(out_dir: str | os.PathLike, entries: list[dict],
                        failures: dict[str, str], config_hash: str
                        ) -> tuple[list[dict], dict[str, str]]:
    """The shard entries and failures of a build of some clips into ``out_dir``, merged with
    the manifest already there: a clip of this build replaces its old entry (and its old
    failure), every other listed clip stays listed (with its split) while its shard file is
    still there, and other clips' failures stay recorded. An existing manifest of another
    ``config_hash`` must have been refused before (:func:`~nerflocbench.dataset.build.build`);
    its entries are never merged."""
    layout = BenchLayout(out_dir)
    try:
        old = read_manifest(out_dir) if layout.is_bench() else {}
    except NerfLocBenchError:
        old = {}
    if old.get("config_hash") != config_hash:
        return list(entries), dict(failures)
    new_ids = {e["clip_id"] for e in entries} | set(failures)
    kept = [e for e in old.get("shards", [])
            if isinstance(e, dict) and e.get("clip_id") not in new_ids
            and layout.entry_path(e).is_file()]
    built = {e["clip_id"] for e in entries}
    old_failures = {c: r for c, r in (old.get("failures") or {}).items()
                    if c not in built and c not in failures}
    return kept + list(entries), {**old_failures, **failures}


#: Manifest entries that record how long the build took, not what it built: left out of
#: :func:`manifest_hash`.
TIMING_KEYS = ("seconds",)


def manifest_hash(bench_dir: str | os.PathLike) -> str:
    """sha256 of what a dataset's manifest says about its content (recorded by training and
    scoring; the leaderboard's ``manifest_hash``): :func:`manifest_doc_hash` of the manifest
    read from ``bench_dir`` (an open :class:`~nerflocbench.dataset.bench.Bench` has it as
    ``manifest_hash``, without reading the file again)."""
    layout = BenchLayout(bench_dir)
    if not layout.is_bench():
        raise NerfLocBenchError(f"{bench_dir}: no {MANIFEST_NAME}; build the benchmark first")
    return manifest_doc_hash(read_manifest(bench_dir))


def manifest_doc_hash(doc: dict) -> str:
    """sha256 (hex) of a manifest's content: its canonical JSON (sorted keys, no spaces)
    without the shards' build timings (:data:`TIMING_KEYS`), so that the same build on a fast
    and on a slow or busy machine has the same hash, and a changed shard (its sha256), split
    or configuration another."""
    if isinstance(doc.get("shards"), list):
        doc = {**doc, "shards": [{k: v for k, v in e.items() if k not in TIMING_KEYS}
                                 if isinstance(e, dict) else e for e in doc["shards"]]}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def is_manifest_hash(recorded: str | None, bench_dir, current: str | None = None,
                     file_hash: str | None = None) -> bool:
    """Whether a hash recorded by a checkpoint or a metrics.json names this dataset: its
    :func:`manifest_hash` (``current``, when the caller has it), or the sha256 of the
    manifest file's bytes that the toolkit recorded before (checkpoints and metrics
    format_version 1; ``file_hash``, when the caller has it), so that their runs resume and
    are reused as before. ``bench_dir``: the benchmark's folder, or an open
    :class:`~nerflocbench.dataset.bench.Bench` (which has both hashes)."""
    if not recorded:
        return False
    if hasattr(bench_dir, "manifest_file_hash"):   # an open Bench: no file read again
        current = bench_dir.manifest_hash if current is None else current
        file_hash = bench_dir.manifest_file_hash if file_hash is None else file_hash
        bench_dir = bench_dir.root
    if recorded == (manifest_hash(bench_dir) if current is None else current):
        return True
    return recorded == (file_sha256(BenchLayout(bench_dir).manifest) if file_hash is None
                        else file_hash)
