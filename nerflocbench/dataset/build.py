"""The NeRFLocBench dataset builder: clips in, one HDF5 shard per clip out, plus the manifest.

This module is the build's orchestration; each part lives in a module of one concept:

- :mod:`.build_config` - the size presets, the build configuration and its hash, ``--like``;
- :mod:`.views` - each view's pose, cameras, sample depths, up direction and ground truth;
- :mod:`.rendering` - a clip's views rendered from its fitted field into a shard's datasets;
- :mod:`.executors` - where the clips' jobs run (this process, local processes, Ray);
- here: the inputs turned into one job per clip (:func:`collect_jobs`); one clip's shard
  (:func:`build_one`: read the clip, fit its NeRF (saved beside the shard), render its views,
  write the shard atomically) and its manifest entry (:func:`manifest_entry`); and
  :func:`build`, which runs every job and writes the manifest, listing every shard with its
  split, size and checksum.
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from contextlib import closing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Sequence

from ..atomic import remove_temporaries, write_json_atomic
from ..errors import NerfLocBenchError
from ..hashing import file_sha256
from ..jsonsafe import to_jsonable
from ..locking import holds_folder_lock
from .build_config import PRESETS, BuildConfig, config_like
from .executors import EXECUTORS, run_jobs
from .layout import BenchLayout
from .manifest import merge_into_manifest, write_manifest
from .reader import open_shard
from .rendering import build_clip_arrays
from .writer import write_shard
from .splits import split_of_clip

__all__ = ["ClipJob", "job_clip_id", "clip_shard_path", "check_shard_config", "build_one",
           "raw_psnr", "aligned_psnr", "manifest_entry", "collect_jobs", "build"]


# --------------------------------------------------------------------------- one clip
@dataclass
class ClipJob:
    """What a worker needs to build one clip: how to read it, and where to write."""

    source: str
    clip_id: str | None
    input_format: str
    out_dir: str
    config: BuildConfig


def _read_job_clip(job: ClipJob):
    from ..io import read_clip
    if job.input_format == "nerfstudio":
        from ..io import read_nerfstudio
        return read_nerfstudio(job.source)
    return read_clip(job.source, clip_id=job.clip_id)


def job_clip_id(job: ClipJob) -> str:
    return job.clip_id or Path(job.source).name


def clip_shard_path(out_dir: str | os.PathLike, clip_id: str) -> Path:
    """The shard of ``clip_id`` under ``out_dir/shards``: :func:`clip_shard_name`, or the
    name of toolkits before it (:func:`~nerflocbench.names.shard_filename`) when
    that file exists and holds exactly this clip (benches built before stay reusable)."""
    from ..names import shard_filename
    layout = BenchLayout(out_dir)
    path = layout.shard_path(clip_id)
    legacy = layout.shards_dir / shard_filename(clip_id)
    if legacy != path and not path.exists() and legacy.is_file():
        try:
            with open_shard(legacy) as shard:
                if shard.attrs.get("clip_id") == clip_id:
                    return legacy
        except Exception:  # noqa: BLE001 - unreadable: not this clip's
            pass
    return path


def check_shard_config(shard_path: Path, cfg: BuildConfig) -> None:
    """Refuse (one line) to reuse a finished shard built with another configuration."""
    with open_shard(shard_path) as shard:
        have = shard.attrs.get("config_hash")
        views = shard.num_views
    if have != cfg.hash():
        raise NerfLocBenchError(
            f"{shard_path} was built with another configuration (config hash "
            f"{str(have)[:12]}, {views} views) than the one asked ({cfg.hash()[:12]}, "
            f"{cfg.preset.num_views} views); build into another --out, or rebuild after "
            f"removing the shard")


def build_one(job: ClipJob) -> dict:
    """Build one clip's shard, or reuse it when already built with the same configuration
    hash (another one is refused: :func:`check_shard_config`). Returns its manifest entry."""
    out = Path(job.out_dir)
    cid = job_clip_id(job)
    shard_path = clip_shard_path(out, cid)
    if shard_path.exists():
        check_shard_config(shard_path, job.config)
        return manifest_entry(shard_path, job.config, aligned_psnr(out, shard_path))
    cfg = job.config
    if cfg.threads:
        import torch
        torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    clip = _read_job_clip(job)
    from ..nerf import fit_clip, save_field
    result = fit_clip(clip, cfg.preset.nerf_preset, seed=cfg.seed, device=cfg.device,
                      threads=cfg.threads, progress=False, time_budget=cfg.time_budget)
    field_dir = BenchLayout(out).field_dir(shard_path)
    save_field(result, field_dir)
    write_json_atomic(field_dir / "metrics.json", to_jsonable(result.metrics), indent=2)
    t_fit = time.perf_counter() - t0
    arrays, attrs = build_clip_arrays(clip, result.field, result.bounds, cfg.preset, seed=cfg.seed)
    write_shard(shard_path, arrays, {
        **attrs, "clip_id": clip.clip_id if job.clip_id is None else job.clip_id,
        "nerf_psnr_heldout": raw_psnr(result.metrics),
        "fit_iterations": int(result.metrics["iterations"]),
        "config_hash": cfg.hash(), "coarse_focal_divisor": cfg.preset.coarse_focal_divisor,
    })
    entry = manifest_entry(shard_path, cfg, aligned_psnr(out, shard_path))
    entry["seconds"] = {"fit": round(t_fit, 2), "total": round(time.perf_counter() - t0, 2)}
    return entry


def raw_psnr(metrics: dict) -> float:
    """The held-out PSNR (dB) a shard records as ``nerf_psnr_heldout`` and ``poor_fit`` is
    decided on: the raw protocol's (held-out frames rendered at their recorded poses with the
    mean appearance, :mod:`~nerflocbench.nerf.heldout`), which every fit has, whatever its
    ``heldout`` protocol. It is what the shard's samples are: renders at the clip's recorded
    poses, never aligned. (``psnr_heldout`` is the aligned one where the fit used that
    protocol; it goes to the manifest entry as ``nerf_psnr_heldout_aligned``.)"""
    return float(metrics.get("psnr_heldout_raw", metrics["psnr_heldout"]))


def aligned_psnr(out_dir, shard_path: Path) -> float | None:
    """The aligned-protocol held-out PSNR (dB) of a shard's fit, from its field folder's
    ``metrics.json``; None where the fit scored only the raw protocol (or its metrics are
    gone)."""
    try:
        m = json.loads((BenchLayout(out_dir).field_dir(shard_path) / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("heldout_protocol") != "aligned":
        return None
    return float(m["psnr_heldout"])


def manifest_entry(shard_path: Path, cfg: BuildConfig, aligned: float | None = None) -> dict:
    """The manifest entry of a finished shard in a bench's ``shards/`` (read from the shard
    itself: clip, split by ``cfg.fractions``, sizes, categories, fit quality, checksum;
    ``poor_fit`` by ``cfg.min_psnr`` against the shard's raw held-out PSNR,
    :func:`raw_psnr`); ``aligned``: the fit's aligned-protocol PSNR, recorded as
    ``nerf_psnr_heldout_aligned`` (never flagged on) where there is one."""
    with open_shard(shard_path) as shard:
        clip_id = shard.attrs["clip_id"]
        psnr = float(shard.attrs["nerf_psnr_heldout"])
        entry = {
            "clip_id": clip_id,
            "file": BenchLayout.shard_file(shard_path),
            "split": split_of_clip(clip_id, cfg.fractions),
            "views": shard.num_views,
            "objects": shard.num_objects,
            "categories": shard.categories(),
            "nerf_psnr_heldout": psnr,
            "config_hash": shard.attrs["config_hash"],
            "sample_spacing": float(shard.attrs["sample_spacing"]),
            "fit_iterations": int(shard.attrs["fit_iterations"]),
        }
    entry["bytes"] = shard_path.stat().st_size
    entry["sha256"] = file_sha256(shard_path)
    if aligned is not None:
        entry["nerf_psnr_heldout_aligned"] = aligned
    entry["poor_fit"] = bool(cfg.min_psnr is not None and psnr < cfg.min_psnr)
    return entry


# --------------------------------------------------------------------------- many clips
def collect_jobs(inputs: Sequence[str], out_dir: Path, config: BuildConfig,
                 input_format: str = "auto", clip_ids: Iterable[str] | None = None,
                 index_file: str | None = None) -> list[ClipJob]:
    """Turn the command's inputs into jobs.

    ``inputs`` are clip folders (Objectron or nerfstudio) or, with ``clip_ids``/``index_file``,
    one public-layout root. An input that is ``out_dir`` or inside it (``build in/* --out
    in/bench`` picks ``in/bench`` on a rerun) is skipped with one warning line on stderr.
    """
    ids = list(clip_ids or [])
    if index_file:
        for line in Path(index_file).read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                ids.append(line)
    jobs = []
    if ids:
        if len(inputs) != 1:
            raise NerfLocBenchError("with clip ids, give exactly one root folder of the public "
                                    "Objectron layout")
        for cid in ids:
            jobs.append(ClipJob(str(inputs[0]), cid, "objectron", str(out_dir), config))
        return jobs
    out_real = Path(out_dir).resolve()
    for src in inputs:
        p = Path(src)
        real = p.resolve()
        if real == out_real or out_real in real.parents:
            print(f"warning: skipping {p}: it is the output folder {out_dir}"
                  f"{'' if real == out_real else ' (inside it)'}, not a clip", file=sys.stderr)
            continue
        fmt = input_format
        if fmt == "auto":
            fmt = "nerfstudio" if (p / "transforms.json").exists() else "objectron"
        jobs.append(ClipJob(str(p), None, fmt, str(out_dir), config))
    names = [job_clip_id(j) for j in jobs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise NerfLocBenchError(f"several inputs share the clip id(s) {sorted(dup)}; "
                                "rename the folders")
    return jobs


@holds_folder_lock(lambda a: a["out_dir"], "build")
def build(inputs: Sequence[str], out_dir: str | os.PathLike, *, preset: str = "default",
          workers: int = 1, keep_going: bool = False, input_format: str = "auto",
          clip_ids: Iterable[str] | None = None, index_file: str | None = None, seed: int = 0,
          fractions: tuple[float, float, float] = (0.7, 0.1, 0.2),
          min_psnr: float | None = None, device: str = "auto", threads: int | None = None,
          executor: str = "local", progress: bool = True, views: int | None = None,
          nerf_preset: str | None = None, novel_views: int | None = None,
          time_budget: float | None = None, like: str | os.PathLike | None = None) -> dict:
    """Build a dataset. Returns ``{"manifest": path, "built": n, "failed": {clip: reason}}``.

    ``views`` overrides the preset's number of observation views per clip, ``nerf_preset``
    its NeRF fit preset (``tiny``, ``default``: e.g. tiny shards sampled from default-preset
    fields, sharper for ``score --refine``), ``novel_views`` the number of novel poses per
    clip (:func:`~nerflocbench.dataset.views.novel_poses`); ``time_budget`` caps each NeRF fit at that many training
    seconds (default: none, the fit preset's fixed iteration count, so that a shard never
    depends on the machine's speed). All are part of the config hash, so a bench built
    otherwise is rebuilt, not mixed. ``like`` (a built benchmark) takes its whole
    configuration instead (:func:`~nerflocbench.dataset.build_config.config_like`; the sizing options must then be left unset),
    so that a model trained there can be scored on the new shards.

    Finished shards are reused only when built with the same configuration hash (their
    ``config_hash`` attribute), so a rerun after a crash completes the rest. A rerun into an
    existing bench with another configuration (``views``, preset, seed, splits, ...) is
    refused with one line before anything is written, whether the manifest or a shard tells
    it: a bench never lists shards of two configurations; build into another ``out_dir``, or
    add clips with ``like=out_dir``. Building some clips into an existing bench merges its
    manifest (:func:`~nerflocbench.dataset.manifest.merge_into_manifest`): the other clips stay
    listed with their splits. Without ``keep_going`` the first failure raises
    :class:`NerfLocBenchError` with its one-line reason.

    One build at a time per ``out_dir``: it holds ``out_dir``'s lock
    (:mod:`nerflocbench.locking`), a second writer is refused with the holder's pid, the lock
    of a dead build is taken over. An input that is ``out_dir`` itself is skipped with a
    warning (:func:`collect_jobs`).

    ``executor="local"`` runs ``workers`` local processes (1: in this process);
    ``executor="ray"`` sends one task per clip to a Ray cluster (the one ``RAY_ADDRESS`` names,
    else a local instance with ``workers`` CPUs); ``out_dir`` must then be shared storage.
    """
    from ..progress import Progress
    if preset not in PRESETS:
        raise NerfLocBenchError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    out = Path(out_dir)
    if like is not None:
        given = [name for name, v in (("views", views), ("nerf_preset", nerf_preset),
                                      ("novel_views", novel_views),
                                      ("time_budget", time_budget)) if v is not None]
        if given:
            raise NerfLocBenchError(f"--like takes the whole configuration of {like}; leave "
                                    f"out {', '.join(given)}")
        like_cfg = config_like(like)
    layout = BenchLayout(out)
    layout.shards_dir.mkdir(parents=True, exist_ok=True)
    # what writers killed mid-write left (their temporaries are unique, never reused); no one
    # else writes here while this build holds the folder's lock
    remove_temporaries(layout.shards_dir, "*.h5")
    for name in (layout.MANIFEST_NAME, layout.FAILURES_NAME):
        remove_temporaries(layout.root, name)
    if views is not None and views < 1:
        raise NerfLocBenchError(f"views must be >= 1, got {views}")
    chosen = PRESETS.get(preset)
    if views is not None:
        chosen = PRESETS.with_overrides(chosen, num_views=int(views))
    if novel_views is not None:
        if novel_views < 0:
            raise NerfLocBenchError(f"novel views must be >= 0, got {novel_views}")
        chosen = PRESETS.with_overrides(chosen, novel_views=int(novel_views))
    if time_budget is not None and not time_budget > 0:
        raise NerfLocBenchError(f"time budget must be > 0 seconds, got {time_budget}")
    if nerf_preset is not None:
        from ..nerf.presets import PRESETS as FIT_PRESETS
        if nerf_preset not in FIT_PRESETS:
            raise NerfLocBenchError(f"unknown NeRF preset {nerf_preset!r}; choose from "
                                    f"{', '.join(FIT_PRESETS)}")
        chosen = PRESETS.with_overrides(chosen, nerf_preset=nerf_preset)
    config = BuildConfig(chosen, seed=seed, fractions=tuple(fractions),
                         min_psnr=min_psnr, device=device, threads=threads,
                         time_budget=time_budget)
    if like is not None:
        config = replace(like_cfg, device=device, threads=threads)
    jobs = collect_jobs(inputs, out, config, input_format, clip_ids, index_file)
    if not jobs:
        raise NerfLocBenchError("no clips to build")
    from ..names import check_clip_names  # ids whose file names cannot be written: refused now
    check_clip_names([(index_file or j.source, job_clip_id(j)) for j in jobs], out)
    _check_bench_config(out, config)
    for job in jobs:  # finished shards of another configuration: refused before any work
        shard_path = clip_shard_path(out, job_clip_id(job))
        if shard_path.exists():
            check_shard_config(shard_path, config)
    if workers > 1 and threads is None:
        config.threads = max(1, (os.cpu_count() or 1) // workers)
        jobs = [replace(j, config=config) for j in jobs]
    entries, failures = [], {}

    def record(job, fut_or_fn):
        try:
            entries.append(fut_or_fn())
        except Exception as exc:  # noqa: BLE001 - every failure becomes one reported line
            reason = _one_line(exc)
            failures[job_clip_id(job)] = reason
            if not keep_going:
                write_manifest(out, *_merged(out, entries, config, failures))
                prefix = f"clip {job_clip_id(job)}"
                raise NerfLocBenchError(reason if reason.startswith(prefix)
                                        else f"{prefix}: {reason}") from None

    if executor not in EXECUTORS:
        raise NerfLocBenchError(f"unknown executor {executor!r}; choose local or ray")
    with Progress("building shards", total=len(jobs), enabled=progress) as bar, \
            closing(run_jobs(build_one, jobs, executor, workers)) as results:
        for job, result in results:
            record(job, result)
            bar.advance(info=job_clip_id(job))
    write_manifest(out, *_merged(out, entries, config, failures))
    failures_path = layout.failures
    if failures:
        write_json_atomic(failures_path, failures, indent=2)
    elif failures_path.exists():
        failures_path.unlink()
    return {"manifest": str(layout.manifest), "built": len(entries), "failed": failures}


def _merged(out: Path, entries: list[dict], config: BuildConfig, failures: dict):
    """``write_manifest``'s (entries, config, failures), merged with ``out``'s manifest."""
    all_entries, all_failures = merge_into_manifest(out, entries, failures, config.hash())
    return all_entries, config, all_failures


def _check_bench_config(out: Path, config: BuildConfig) -> None:
    """Refuse (one line) to build into a bench whose manifest lists shards of another
    configuration hash, naming the settings that differ."""
    path = BenchLayout(out).manifest
    try:
        doc = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, json.JSONDecodeError):
        return  # unreadable: each shard's own hash decides (check_shard_config)
    if not isinstance(doc, dict) or not doc.get("shards") or \
            doc.get("config_hash") == config.hash():
        return

    def flat(d, prefix=""):
        items = {}
        for k, v in (d or {}).items():
            if isinstance(v, dict):
                items.update(flat(v, f"{prefix}{k}."))
            else:
                items[f"{prefix}{k}"] = json.loads(json.dumps(v))
        return items

    there, asked = flat(doc.get("config")), flat(config.to_json())
    differ = [k for k in sorted(set(there) | set(asked)) if there.get(k) != asked.get(k)]
    shown = ", ".join(f"{k.removeprefix('preset.')} {there.get(k)!r} there, "
                      f"{asked.get(k)!r} asked" for k in differ[:3]) or "schema version"
    raise NerfLocBenchError(f"{out} holds {len(doc['shards'])} shard(s) built with another "
                            f"configuration ({shown}); build into another --out, or add clips "
                            f"to it with --like {out}")


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    if not isinstance(exc, NerfLocBenchError):
        frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" at {Path(frame.filename).name}:{frame.lineno}" if frame else ""
        msg = f"{type(exc).__name__}: {msg}{where}"
    return msg
