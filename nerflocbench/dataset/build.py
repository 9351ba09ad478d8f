"""The NeRFLocBench dataset builder: clips in, one HDF5 shard per clip out.

For each clip: read it, fit its NeRF (saved beside the shard), choose observation views, sample
and render the fine and coarse streams, put every object's ground truth into each view's
camera frame, and write the shard atomically. A manifest lists every shard with its split, size
and checksum.

Per view (see ``data_specs/shard_schema.yaml``):

- the view's pose is a clip frame's pose (every k-th frame, about ``num_views`` per clip), or
  a jittered copy of one (``novel_views``);
- the fine camera is the frame's intrinsics rescaled to H x W (focal f), the coarse camera the
  same pose with focal f / delta and the same principal point (a wider view), delta = 1.5;
- both streams sample N camera depths t_1..t_N equally spaced in [near, far] along rays through
  the pixel centres with unit camera-z direction; the range is the view's own
  (:func:`sample_range`): centred on the camera depth of the point the capture looks at (the
  least-squares convergence of its optical axes), half-width ``focus_halfwidth`` x the median
  camera distance to it, clipped to the fine frustum's range inside the fitted scene bounds;
  poses and capture points only, never the annotations;
- ``views/up``: the capture's up direction (gravity, ``Clip.world_up``) in the view's camera;
- ground truth: the 9 keypoints of every object of the clip in the view's camera frame;
  visibility = fraction of the 8 corners in front of the camera and inside the fine image
  (:func:`~nerflocbench.geometry.cameras.corner_visibility`). Objects out of view stay, with
  visibility 0.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..atomic import remove_temporaries, write_json_atomic
from ..errors import NerfLocBenchError
from ..locking import holds_folder_lock
from ..geometry.cameras import corner_visibility
from ..hashing import file_sha256
from .layout import BenchLayout
from .manifest import MANIFEST_NAME, merge_into_manifest, write_manifest
from .reader import open_shard
from .schema import OBJECTRON_CLASSES, load_schema
from .writer import write_shard
from .splits import split_of_clip

@dataclass(frozen=True)
class BuildPreset:
    """Sizes of a build. ``height`` x ``width`` rays (portrait), ``num_samples`` per ray."""

    name: str
    height: int
    width: int
    num_samples: int
    num_views: int
    nerf_preset: str
    coarse_focal_divisor: float = 1.5
    novel_views: int = 0
    novel_jitter_m: float = 0.05
    novel_jitter_deg: float = 5.0
    sample_range: str = "focus"        # focus (per view, see sample_range) | scene (v1 rule)
    focus_halfwidth: float = 0.5       # x the median camera distance to the focus point


PRESETS = {
    # The paper's: 240 x 180 rays, 64 samples, about 20 views per clip.
    "default": BuildPreset("default", 240, 180, 64, 20, "default"),
    # Tests and the demo: the whole field of view at a lower resolution, few views; 32 samples
    # over the focus range (about 4-5 cm apart on demo clips).
    "tiny": BuildPreset("tiny", 48, 36, 32, 6, "tiny"),
}


@dataclass
class BuildConfig:
    preset: BuildPreset
    seed: int = 0
    fractions: tuple[float, float, float] = (0.7, 0.1, 0.2)
    min_psnr: float | None = None
    device: str = "auto"
    threads: int | None = None
    #: NeRF training seconds (None: the fit preset's fixed iteration count only). A budget
    #: makes shards depend on the machine's speed; it is recorded in the config and manifest.
    time_budget: float | None = None

    def to_json(self) -> dict:
        """The configuration as the manifest records it and :meth:`hash` hashes it; ``fit``:
        the NeRF fit preset's settings that differ from what its name stood for before the
        fit recipe options (:func:`~nerflocbench.nerf.presets.hash_fields`), left out when
        none does (the tiny preset), so that such builds keep their hash."""
        d = asdict(self)
        d.pop("device")
        d.pop("threads")
        from ..nerf.presets import PRESETS as FIT_PRESETS, hash_fields
        if self.preset.nerf_preset in FIT_PRESETS:
            fit = hash_fields(self.preset.nerf_preset)
            if fit:
                d["fit"] = fit
        return d

    def hash(self) -> str:
        """sha256 of the canonical JSON of everything that changes a shard's content."""
        text = json.dumps({"config": self.to_json(), "schema": load_schema().version},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def config_like(bench_dir: str | os.PathLike) -> "BuildConfig":
    """The build configuration of an existing benchmark (its ``manifest.json``): preset
    (sizes, views, sampling rule, NeRF preset), seed, split fractions, PSNR threshold and
    time budget, so that new clips are built exactly as its shards were."""
    path = BenchLayout(bench_dir).manifest
    if not path.is_file():
        raise NerfLocBenchError(f"--like {bench_dir}: no {MANIFEST_NAME}; not a built benchmark")
    try:
        doc = json.loads(path.read_text())["config"]
        known = {f.name for f in fields(BuildPreset)}
        unknown = sorted(set(doc["preset"]) - known)
        if unknown:
            raise NerfLocBenchError(f"--like {bench_dir}: its preset has fields this toolkit "
                                    f"does not know ({', '.join(unknown)}); upgrade nerflocbench")
        cfg = BuildConfig(BuildPreset(**doc["preset"]), seed=int(doc["seed"]),
                          fractions=tuple(doc["fractions"]), min_psnr=doc.get("min_psnr"),
                          time_budget=doc.get("time_budget"))
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise NerfLocBenchError(f"--like {bench_dir}: its manifest holds no readable build "
                                f"configuration ({type(exc).__name__}: {exc})") from None
    return cfg


def choose_views(num_frames: int, num_views: int) -> np.ndarray:
    """Indices of about ``num_views`` frames, every k-th with k = max(1, num_frames // num_views)."""
    k = max(1, num_frames // max(1, num_views))
    return np.arange(0, num_frames, k)[:num_views]


def view_intrinsics(k_frame: np.ndarray, frame_w: int, frame_h: int, width: int, height: int,
                    divisor: float) -> tuple[np.ndarray, np.ndarray]:
    """Fine and coarse (3, 3) intrinsics for an H x W view of a frame with intrinsics ``k_frame``.

    Fine: the frame's camera resized to W x H (exact scaling of continuous pixel coordinates).
    Coarse: the fine camera with both focal lengths divided by ``divisor`` (same centre).
    """
    from ..geometry.cameras import scale_intrinsics
    fine = scale_intrinsics(np.asarray(k_frame, np.float64), width / frame_w, height / frame_h)
    coarse = fine.copy()
    coarse[0, 0] /= divisor
    coarse[1, 1] /= divisor
    return fine, coarse


def _jitter_pose(pose: np.ndarray, rng: np.random.Generator, metres: float, degrees: float):
    from scipy.spatial.transform import Rotation
    out = pose.copy()
    rot = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(degrees) / np.sqrt(3)).as_matrix()
    out[:3, :3] = pose[:3, :3] @ rot
    out[:3, 3] = pose[:3, 3] + rng.normal(size=3) * metres / np.sqrt(3)
    return out


def novel_poses(cam_to_world: np.ndarray, count: int, rng: np.random.Generator,
                metres: float, degrees: float) -> tuple[list[np.ndarray], list[int]]:
    """``count`` novel observation poses inside the region the capture's cameras covered.

    Each: a random frame i and a frame j at most a quarter of the clip away, a pose
    interpolated between them at a uniform fraction (centres linearly, rotations by slerp),
    then jittered (``metres``, ``degrees`` rms). Returns the (4, 4) OpenCV poses and, per pose,
    the nearer source frame (whose intrinsics it uses). Deterministic for a given ``rng``.
    """
    from scipy.spatial.transform import Rotation, Slerp
    n = len(cam_to_world)
    reach = max(1, n // 4)
    poses, sources = [], []
    for _ in range(count):
        i = int(rng.integers(0, n))
        j = int(np.clip(i + rng.integers(-reach, reach + 1), 0, n - 1))
        s = float(rng.uniform())
        a, b = np.asarray(cam_to_world[i]), np.asarray(cam_to_world[j])
        pose = np.eye(4)
        rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
        pose[:3, :3] = Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
        pose[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
        poses.append(_jitter_pose(pose, rng, metres, degrees))
        sources.append(i if s < 0.5 else j)
    return poses, sources


def sample_range(bounds, focus, radius: float, pose: np.ndarray, k_fine: np.ndarray,
                 height: int, width: int, halfwidth: float, min_near: float = 0.05
                 ) -> tuple[float, float]:
    """(near, far) camera depths (metres) of one view's samples.

    ``[z* - h, z* + h]`` with z* the camera depth of ``focus`` (the capture's convergence
    point, :func:`~nerflocbench.nerf.capture_focus`) and ``h = halfwidth * radius`` (the
    median camera distance to it), intersected with the fine frustum's depth range inside
    ``bounds`` (:func:`~nerflocbench.nerf.near_far_for_view`); near >= ``min_near``. A view
    that does not face the focus point (or whose intersection is under a quarter of h) keeps
    the frustum range. Camera poses and capture points only: moving an annotation changes
    nothing.
    """
    from ..geometry.cameras import invert_pose
    from ..nerf import near_far_for_view
    lo_b, hi_b = near_far_for_view(bounds, pose, k_fine, height, width, min_near)
    w2c = invert_pose(np.asarray(pose, np.float64))
    z = float(w2c[2, :3] @ np.asarray(focus, np.float64) + w2c[2, 3])
    h = halfwidth * float(radius)
    near, far = max(z - h, lo_b, min_near), min(z + h, hi_b)
    if z <= min_near or far - near < 0.25 * h:
        return lo_b, hi_b
    return near, far


def view_ranges(clip, bounds, poses, ks, preset: BuildPreset) -> np.ndarray:
    """(V, 2) sample ranges (near, far), metres of camera depth, of views of ``clip`` with
    (4, 4) ``poses`` and (fine, coarse) intrinsics ``ks``, by ``preset.sample_range``:
    ``focus`` (per view, :func:`sample_range`) or ``scene`` (schema v1's rule: one range
    for every view, the union of the coarse frustums inside ``bounds``). Views i get
    ``t = linspace(near_i, far_i, N, endpoint=False)``."""
    from ..nerf import capture_focus, near_far_for_view
    if preset.sample_range == "focus":
        focus, radius = capture_focus(clip.cam_to_world)
        return np.array([sample_range(bounds, focus, radius, p, kf, preset.height,
                                      preset.width, preset.focus_halfwidth)
                         for p, (kf, _) in zip(poses, ks)]).reshape(-1, 2)
    if preset.sample_range == "scene":
        nf = np.array([near_far_for_view(bounds, p, kc, preset.height, preset.width)
                       for p, (_, kc) in zip(poses, ks)]).reshape(-1, 2)
        nf[:] = nf[:, 0].min(), nf[:, 1].max()
        return nf
    raise NerfLocBenchError(f"unknown sample_range rule {preset.sample_range!r}; choose focus "
                            f"or scene")


def build_clip_arrays(clip, field, bounds, preset: BuildPreset, seed: int = 0,
                      progress=None) -> tuple[dict, dict]:
    """All datasets of one shard (numpy) and the per-clip attributes (``near``/``far``: the
    extremes of the views' sample ranges, ``sample_spacing``: their mean spacing, metres).

    ``field`` is any radiance field (``query(xyz, dirs)``); ``bounds`` the scene bounds
    (lo (3,), hi (3,)) from :func:`nerflocbench.nerf.scene_bounds`.
    """
    frames = choose_views(clip.num_frames, preset.num_views)
    poses = [clip.cam_to_world[i] for i in frames]
    frame_index = list(frames)
    rng = np.random.default_rng(seed)
    extra, sources = novel_poses(np.asarray(clip.cam_to_world), preset.novel_views, rng,
                                 preset.novel_jitter_m, preset.novel_jitter_deg)
    novel = [0] * len(poses) + [1] * len(extra)
    poses += extra
    frame_index += sources

    ks = [view_intrinsics(clip.intrinsics[i], clip.width, clip.height, preset.width,
                          preset.height, preset.coarse_focal_divisor) for i in frame_index]
    nf = view_ranges(clip, bounds, poses, ks, preset)
    ts = np.stack([np.linspace(a, b, preset.num_samples, endpoint=False) for a, b in nf])

    arrays: dict = {}
    v, h, w, n = len(poses), preset.height, preset.width, preset.num_samples
    for stream in ("fine", "coarse"):
        arrays[f"views/{stream}/K"] = np.stack([kf if stream == "fine" else kc for kf, kc in ks])
        # filled view by view (no per-view copies kept, no stacking copy)
        arrays[f"views/{stream}/samples"] = np.empty((v, h, w, n, 4), np.float16)
        arrays[f"views/{stream}/rgb"] = np.empty((v, h, w, 3), np.uint8)
        arrays[f"views/{stream}/depth"] = np.empty((v, h, w), np.float32)
        arrays[f"views/{stream}/opacity"] = np.empty((v, h, w), np.float32)
        arrays[f"views/{stream}/t"] = ts.astype(np.float32)
    for i, (pose, (kf, kc), t, (_, far)) in enumerate(zip(poses, ks, ts, nf)):
        out = {stream: {name: arrays[f"views/{stream}/{name}"][i]
                        for name in ("samples", "rgb", "depth", "opacity")}
               for stream in ("fine", "coarse")}
        render_streams(field, pose, kf, kc, preset, t, far, out=out)
        if progress is not None:
            progress()

    gt_vis = [view_ground_truth(clip, pose, kf, preset) for pose, (kf, _) in zip(poses, ks)]
    classes, category_ids = clip_classes(clip)
    o = len(clip.objects)
    up = clip.world_up()
    arrays.update({
        "views/frame_index": np.asarray(frame_index, np.int32),
        "views/cam_to_world": np.stack(poses).astype(np.float64),
        "views/is_novel": np.asarray(novel, np.uint8),
        "views/up": np.stack([np.asarray(p)[:3, :3].T @ up for p in poses]).astype(np.float32),
        "views/gt_corners": np.stack([g for g, _ in gt_vis]).astype(np.float32),
        "views/gt_visibility": np.stack([v for _, v in gt_vis]).astype(np.float32),
        "objects/category": [obj.category for obj in clip.objects],
        "objects/category_id": np.asarray(category_ids, np.int32),
        "objects/instance_id": np.asarray([obj.object_id for obj in clip.objects], np.int32),
        "objects/scale": np.asarray([obj.scale for obj in clip.objects], np.float32).reshape(o, 3),
    })
    spacing = float(np.mean((nf[:, 1] - nf[:, 0]) / preset.num_samples))
    return arrays, {"near": float(nf[:, 0].min()), "far": float(nf[:, 1].max()),
                    "sample_spacing": spacing, "classes": classes}


def render_streams(field, pose: np.ndarray, k_fine: np.ndarray, k_coarse: np.ndarray,
                   preset: BuildPreset, t: np.ndarray, far: float,
                   streams=("fine", "coarse"), render_color: bool = True, out=None) -> dict:
    """Both streams of one view, as a shard stores them.

    Returns ``{stream: {"samples": (H, W, N, 4) float16 (see ``store_samples``),
    "rgb": (H, W, 3) uint8, "depth": (H, W) float32 metres, "opacity": (H, W) float32}}``.
    With ``out`` (the same dict of arrays of these shapes and dtypes, e.g. views of the
    shard's stacked datasets), the results are written there and ``out`` is returned.

    Each stream is one :func:`~nerflocbench.nerf.render_view` (the fast path for the default
    grid field); both share the field's query tables, built once per field state.
    """
    from ..nerf import render_view
    result = {} if out is None else out
    for stream in streams:
        k = k_fine if stream == "fine" else k_coarse
        r = render_view(field, k, pose, preset.height, preset.width, t, far,
                        render_color=render_color)
        rgb = np.clip(np.asarray(r["color"], np.float32), 0, 1)
        arrs = {"samples": stored_samples(r["samples"]),
                "rgb": np.round(rgb * 255).astype(np.uint8),
                "depth": np.asarray(r["depth"], np.float32),
                "opacity": np.asarray(r["opacity"], np.float32)}
        if out is None:
            result[stream] = arrs
        else:
            for name, value in arrs.items():
                out[stream][name][...] = value
    return result


def stored_samples(samples: np.ndarray) -> np.ndarray:
    """:func:`~nerflocbench.dataset.writer.store_samples` of float32 samples (..., 4), the same
    bytes (NaN -> 0, +inf -> SIGMA_MAX, rgb clipped to [0, 1], sigma to [0, SIGMA_MAX],
    float16 round-to-nearest-even), computed in torch (faster than numpy on a view's
    samples: ``benchmarks/build.py`` times a build's stages)."""
    import torch
    from .schema import SIGMA_MAX
    s = torch.nan_to_num(torch.as_tensor(np.asarray(samples, dtype=np.float32)), nan=0.0,
                         posinf=SIGMA_MAX, neginf=0.0)
    s[..., :3].clamp_(0.0, 1.0)
    s[..., 3].clamp_(0.0, SIGMA_MAX)
    return s.to(torch.float16).numpy()


def view_ground_truth(clip, pose: np.ndarray, k_fine: np.ndarray,
                      preset: BuildPreset) -> tuple[np.ndarray, np.ndarray]:
    """Every object's (O, 9, 3) keypoints in the camera of ``pose`` (metres, Objectron order)
    and (O,) visibility in the fine H x W image."""
    from ..geometry.cameras import world_to_camera
    if not clip.objects:
        return np.zeros((0, 9, 3)), np.zeros(0)
    cam = world_to_camera(np.stack([obj.keypoints_world() for obj in clip.objects]), pose)
    return cam, corner_visibility(cam, k_fine, preset.height, preset.width)


def clip_classes(clip) -> tuple[list[str], list[int]]:
    """The shard's class list (the nine Objectron classes, then any other category of the
    clip in order of appearance) and each object's index into it."""
    classes = list(OBJECTRON_CLASSES)
    for obj in clip.objects:
        if obj.category not in classes:
            classes.append(obj.category)
    return classes, [classes.index(obj.category) for obj in clip.objects]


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
    write_json_atomic(field_dir / "metrics.json", _jsonable(result.metrics), indent=2)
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


def _jsonable(d):
    if isinstance(d, dict):
        return {k: _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, np.generic):
        return d.item()
    if isinstance(d, np.ndarray):
        return d.tolist()
    return d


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
    clip (:func:`novel_poses`); ``time_budget`` caps each NeRF fit at that many training
    seconds (default: none, the fit preset's fixed iteration count, so that a shard never
    depends on the machine's speed). All are part of the config hash, so a bench built
    otherwise is rebuilt, not mixed. ``like`` (a built benchmark) takes its whole
    configuration instead (:func:`config_like`; the sizing options must then be left unset),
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
    chosen = PRESETS[preset] if views is None else replace(PRESETS[preset], num_views=int(views))
    if novel_views is not None:
        if novel_views < 0:
            raise NerfLocBenchError(f"novel views must be >= 0, got {novel_views}")
        chosen = replace(chosen, novel_views=int(novel_views))
    if time_budget is not None and not time_budget > 0:
        raise NerfLocBenchError(f"time budget must be > 0 seconds, got {time_budget}")
    if nerf_preset is not None:
        from ..nerf.presets import PRESETS as FIT_PRESETS
        if nerf_preset not in FIT_PRESETS:
            raise NerfLocBenchError(f"unknown NeRF preset {nerf_preset!r}; choose from "
                                    f"{', '.join(FIT_PRESETS)}")
        chosen = replace(chosen, nerf_preset=nerf_preset)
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

    if executor not in ("local", "ray"):
        raise NerfLocBenchError(f"unknown executor {executor!r}; choose local or ray")
    with Progress("building shards", total=len(jobs), enabled=progress) as bar:
        if executor == "ray":
            for job, result in _run_on_ray(jobs, workers):
                record(job, result)
                bar.advance(info=job_clip_id(job))
        elif workers <= 1:
            for job in jobs:
                record(job, lambda job=job: build_one(job))
                bar.advance(info=job_clip_id(job))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = {pool.submit(build_one, job): job for job in jobs}
                for fut in as_completed(futures):
                    record(futures[fut], fut.result)
                    bar.advance(info=job_clip_id(futures[fut]))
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


def _run_on_ray(jobs: list[ClipJob], workers: int):
    """Yield (job, result-thunk) as Ray tasks finish (one task per clip)."""
    try:
        import ray
    except ImportError:
        raise NerfLocBenchError("--executor ray needs Ray: pip install 'nerflocbench[ray]'") from None
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else max(1, workers),
                 include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(build_one)
        pending = {remote.remote(job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            job = pending.pop(ref)

            def result(ref=ref):
                try:
                    return ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise exc.as_instanceof_cause() from None
            yield job, result
    finally:
        if started:
            ray.shutdown()


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    if not isinstance(exc, NerfLocBenchError):
        frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" at {Path(frame.filename).name}:{frame.lineno}" if frame else ""
        msg = f"{type(exc).__name__}: {msg}{where}"
    return msg
