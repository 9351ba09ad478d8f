"""A small fabricated benchmark whose samples really contain its objects (tests, demos).

Each clip holds 1-2 oriented boxes (yaw about the camera's y axis) of a few classes, each class
with its own colour; every view's NeRF samples are the exact occupancy of the boxes along the
view's rays (sigma = ``density`` inside a box, 0 outside; rgb = the class colour, slightly
noisy), the rendered colour / depth / opacity follow by volume rendering (background 0.9 grey),
and ``gt_corners`` are the boxes in the view's camera frame. The coarse stream has the same ray
grid with focal length f / 1.5 (a wider view). Shards go through ``write_shard`` and the
manifest through ``write_manifest``, exactly like a built benchmark.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..dataset.shards import OBJECTRON_CLASSES, write_shard
from ..geometry.rotations import rot_y

#: (category id into OBJECTRON_CLASSES, rgb colour) of the fabricated classes.
FAKE_CLASSES = ((6, (0.9, 0.15, 0.1)),   # cup: red
                (5, (0.1, 0.8, 0.2)),    # chair: green
                (1, (0.15, 0.2, 0.9)))   # book: blue


def _render_view(boxes, kmat, h, w, t, density, colours, rng):
    """Samples (H, W, N, 4), rgb (H, W, 3) uint8, depth, opacity (H, W) of boxes in the camera
    frame: ``boxes`` = list of (R (3, 3) local->camera, centre (3,), size (3,))."""
    n = len(t)
    u = np.arange(w) + 0.5
    v = np.arange(h) + 0.5
    dx = (u - kmat[0, 2]) / kmat[0, 0]
    dy = (v - kmat[1, 2]) / kmat[1, 1]
    dirs = np.stack(np.broadcast_arrays(dx[None, :], dy[:, None], np.ones((h, w))), -1)
    pts = dirs[:, :, None, :] * t[None, None, :, None]          # (H, W, N, 3)
    sigma = np.zeros((h, w, n))
    rgb = np.zeros((h, w, n, 3))
    for (rot, centre, size), col in zip(boxes, colours):
        q = (pts - centre) @ rot                                 # local coordinates
        inside = np.all(np.abs(q) <= size / 2, axis=-1)
        sigma[inside] = density
        rgb[inside] = col
    rgb = np.clip(rgb + rng.normal(0, 0.03, rgb.shape) * (sigma[..., None] > 0), 0, 1)
    dt = t[1] - t[0]
    alpha = 1 - np.exp(-sigma * dt)
    trans = np.cumprod(np.concatenate([np.ones((h, w, 1)), 1 - alpha[..., :-1]], -1), -1)
    wts = trans * alpha
    opacity = wts.sum(-1)
    colour = (wts[..., None] * rgb).sum(-2) + (1 - opacity[..., None]) * 0.9
    depth = (wts * t).sum(-1)
    samples = np.concatenate([rgb, sigma[..., None]], -1).astype(np.float32)
    return samples, (np.clip(colour, 0, 1) * 255).round().astype(np.uint8), depth, opacity


def make_fake_bench(out_dir: str | os.PathLike, clips: int = 4, views: int = 5,
                    height: int = 24, width: int = 18, samples: int = 16,
                    splits: Sequence[str] | None = None, seed: int = 0,
                    density: float = 40.0, near: float = 0.5, far: float = 3.5) -> Path:
    """Write ``clips`` shards and a manifest under ``out_dir``; return ``out_dir``.

    ``splits``: the split of each clip (default all ``train``). Views of a clip look at the
    same boxes from slightly different poses (yaw +-0.2 rad, shifts of a few cm).
    """
    from ..dataset.build import PRESETS, BuildConfig, _manifest_entry
    from ..dataset.manifest import write_manifest
    out = Path(out_dir)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    splits = list(splits) if splits is not None else ["train"] * clips
    rng = np.random.default_rng(seed)
    t = np.linspace(near, far, samples, endpoint=False).astype(np.float32)
    f = 0.9 * width
    k_fine = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    k_coarse = k_fine.copy()
    k_coarse[0, 0] /= 1.5
    k_coarse[1, 1] /= 1.5
    cfg = BuildConfig(PRESETS["tiny"], seed=seed)
    entries = []
    for c in range(clips):
        num_obj = int(rng.integers(1, 3))
        cls = rng.choice(len(FAKE_CLASSES), size=num_obj, replace=False)
        world = []  # boxes in the frame of view 0's camera
        for i in range(num_obj):
            z = rng.uniform(1.4, 2.4)
            centre = np.array([rng.uniform(-0.2, 0.2) * z + (i - 0.5) * 0.5 * (num_obj - 1),
                               rng.uniform(-0.25, 0.25) * z, z])
            world.append((rot_y(rng.uniform(-0.6, 0.6)), centre, rng.uniform(0.35, 0.7, 3)))
        arrays: dict[str, list] = {k: [] for k in ("gt", "vis", "c2w")}
        streams = {s: {"samples": [], "rgb": [], "depth": [], "opacity": []}
                   for s in ("fine", "coarse")}
        colours = [FAKE_CLASSES[k][1] for k in cls]
        for v in range(views):
            r_cw = rot_y(rng.uniform(-0.2, 0.2))                  # camera -> world rotation
            t_cw = rng.normal(0, 0.05, 3)
            cam_boxes = [(r_cw.T @ rot, r_cw.T @ (centre - t_cw), size)
                         for rot, centre, size in world]
            gt, vis = [], []
            for rot, centre, size in cam_boxes:
                from ..geometry.boxes import corners_from_box
                kp = np.asarray(corners_from_box(rot, centre, size))
                gt.append(kp)
                z = kp[1:, 2]
                zs = np.where(z > 0, z, 1)
                u = k_fine[0, 0] * kp[1:, 0] / zs + k_fine[0, 2]
                vv = k_fine[1, 1] * kp[1:, 1] / zs + k_fine[1, 2]
                vis.append(np.mean((z > 0) & (u >= 0) & (u <= width) & (vv >= 0) & (vv <= height)))
            arrays["gt"].append(gt)
            arrays["vis"].append(vis)
            c2w = np.eye(4)
            c2w[:3, :3], c2w[:3, 3] = r_cw, t_cw
            arrays["c2w"].append(c2w)
            for s, kmat in (("fine", k_fine), ("coarse", k_coarse)):
                sm, rgb, dep, op = _render_view(cam_boxes, kmat, height, width, t, density,
                                                colours, rng)
                for key, val in zip(("samples", "rgb", "depth", "opacity"), (sm, rgb, dep, op)):
                    streams[s][key].append(val)
        data = {
            "views/frame_index": np.arange(views) * 3,
            "views/cam_to_world": np.stack(arrays["c2w"]),
            "views/is_novel": np.zeros(views, np.uint8),
            "views/up": np.stack([c[:3, :3].T @ np.array([0.0, -1.0, 0.0])
                                  for c in arrays["c2w"]]),
            "views/gt_corners": np.asarray(arrays["gt"], np.float32),
            "views/gt_visibility": np.asarray(arrays["vis"], np.float32),
            "objects/category": [OBJECTRON_CLASSES[FAKE_CLASSES[k][0]] for k in cls],
            "objects/category_id": np.array([FAKE_CLASSES[k][0] for k in cls]),
            "objects/instance_id": np.arange(num_obj),
            "objects/scale": np.stack([b[2] for b in world]).astype(np.float32),
        }
        for s, kmat in (("fine", k_fine), ("coarse", k_coarse)):
            for key, vals in streams[s].items():
                data[f"views/{s}/{key}"] = np.stack(vals)
            data[f"views/{s}/K"] = np.tile(kmat, (views, 1, 1))
            data[f"views/{s}/t"] = np.tile(t, (views, 1))
        clip_id = f"fake/batch-{seed}/{c}"
        attrs = {"clip_id": clip_id, "nerf_psnr_heldout": 30.0, "config_hash": cfg.hash(),
                 "near": near, "far": far, "classes": list(OBJECTRON_CLASSES),
                 "coarse_focal_divisor": 1.5, "sample_spacing": float(t[1] - t[0]),
                 "fit_iterations": 0}
        path = write_shard(out / "shards" / f"fake_{seed}_{c}.h5", data, attrs)
        entry = _manifest_entry(path, cfg)
        entry["split"] = splits[c]
        entries.append(entry)
    write_manifest(out, entries, cfg, {})
    return out
