"""Rendering a clip's views from its fitted field into the datasets of its shard.

- :func:`build_clip_arrays`: every dataset of one shard: the views of :mod:`.views` (poses,
  cameras, sample depths, up, ground truth) with both streams rendered;
- :func:`render_streams`: the fine and coarse streams of one view (samples, colour, depth,
  opacity), as a shard stores them;
- :func:`stored_samples`: float32 samples in the bytes a shard stores.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .views import (choose_views, clip_classes, novel_poses, sample_depths, view_ground_truth,
                    view_intrinsics, view_ranges, view_up)

if TYPE_CHECKING:
    from .build_config import BuildPreset

__all__ = ["build_clip_arrays", "render_streams", "stored_samples"]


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
    ts = np.stack([sample_depths(a, b, preset.num_samples) for a, b in nf])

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
    arrays.update({
        "views/frame_index": np.asarray(frame_index, np.int32),
        "views/cam_to_world": np.stack(poses).astype(np.float64),
        "views/is_novel": np.asarray(novel, np.uint8),
        "views/up": np.stack([view_up(clip, p) for p in poses]).astype(np.float32),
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
