"""A tiny analytic scene for tests and benchmarks (no dependency on the synthetic generator).

Textured ground plane y = 0 (world +y up, metres), two textured spheres on it, a textured
background sphere of radius 4 m around the origin, cameras on an arc looking at the spheres,
feature points sampled on the surfaces. Rendered exactly per pixel centre (no anti-aliasing).
"""

from __future__ import annotations

import numpy as np

from ..geometry.cameras import camera_rays, look_at
from ..io.clip import Clip, frames_from_arrays


def _ground_tex(p):
    x, z = p[..., 0], p[..., 2]
    chk = ((np.floor(x / 0.2) + np.floor(z / 0.2)) % 2)[..., None]
    base = np.stack([0.5 + 0.2 * np.sin(3 * x), 0.45 + 0.2 * np.cos(2 * z), 0.35 + 0 * x], -1)
    return np.clip(base * (0.7 + 0.3 * chk), 0, 1)


def _bg_tex(d):
    az = np.arctan2(d[..., 2], d[..., 0])
    el = d[..., 1]
    return np.clip(np.stack([0.4 + 0.3 * np.sin(3 * az) * (1 - el), 0.5 + 0.3 * el,
                             0.6 + 0.2 * np.cos(5 * az)], -1), 0, 1)


SPHERES = [  # centre, radius, colour a, colour b
    (np.array([-0.18, 0.15, 0.0]), 0.15, np.array([0.9, 0.2, 0.1]), np.array([0.9, 0.9, 0.2])),
    (np.array([0.22, 0.1, 0.1]), 0.10, np.array([0.1, 0.3, 0.9]), np.array([0.2, 0.9, 0.5])),
]


def render_toy(k, height, width, c2w):
    """(H, W, 3) float RGB in [0, 1] and (H, W) camera depth (metres) of the toy scene."""
    o, d = camera_rays(k, height, width, c2w)
    best = np.full(d.shape[:2], np.inf)
    col = np.zeros(d.shape)
    # background sphere radius 4 (camera inside): a t^2 + b t + c = 0
    a = (d * d).sum(-1)
    b = 2 * (o * d).sum(-1)
    c = (o * o).sum(-1) - 16.0
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    best = t
    col = _bg_tex((o + t[..., None] * d) / 4.0)
    # ground
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -o[..., 1] / d[..., 1]
    pg = o + tg[..., None] * d
    okg = (d[..., 1] < 0) & (tg > 0) & (tg < best) & ((pg ** 2).sum(-1) < 16)
    best = np.where(okg, tg, best)
    col = np.where(okg[..., None], _ground_tex(pg), col)
    for cen, rad, ca, cb in SPHERES:
        oc = o - cen
        b = 2 * (oc * d).sum(-1)
        c = (oc * oc).sum(-1) - rad * rad
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            ts = (-b - np.sqrt(disc)) / (2 * a)
        ok = (disc > 0) & (ts > 0) & (ts < best)
        pn = (o + ts[..., None] * d - cen) / rad
        stripe = (0.5 + 0.5 * np.sin(12 * pn[..., 1] + 6 * pn[..., 0]))[..., None]
        sc = ca * stripe + cb * (1 - stripe)
        best = np.where(ok, ts, best)
        col = np.where(ok[..., None], sc, col)
    return col, best


def make_toy_clip(seed: int = 0, num_frames: int = 24, width: int = 90, height: int = 120
                  ) -> Clip:
    """An in-memory :class:`Clip` of the toy scene with frames, feature points, no objects."""
    rng = np.random.default_rng(seed)
    f = 1.1 * width
    k = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    a0 = rng.uniform(0, 2 * np.pi)
    poses, frames, depths = [], [], []
    for i in range(num_frames):
        ang = a0 + np.deg2rad(120) * i / max(1, num_frames - 1)
        eye = np.array([1.1 * np.cos(ang), 0.7 + 0.1 * np.sin(3 * ang), 1.1 * np.sin(ang)])
        tgt = np.array([0.0, 0.1, 0.0]) + rng.normal(0, 0.03, 3)
        c2w = look_at(eye, tgt)
        img, dep = render_toy(k, height, width, c2w)
        poses.append(c2w)
        frames.append((img * 255 + 0.5).astype(np.uint8))
        depths.append(dep)
    pts = [np.c_[rng.uniform(-1.2, 1.2, 300), np.zeros(300), rng.uniform(-1.2, 1.2, 300)]]
    for cen, rad, _, _ in SPHERES:
        v = rng.normal(size=(100, 3))
        pts.append(cen + rad * v / np.linalg.norm(v, axis=1, keepdims=True))
    v = rng.normal(size=(50, 3))
    v[:, 1] = np.abs(v[:, 1])
    pts.append(4.0 * v / np.linalg.norm(v, axis=1, keepdims=True))
    clip = Clip(clip_id=f"toy-{seed}", width=width, height=height,
                intrinsics=np.repeat(k[None], num_frames, 0), cam_to_world=np.stack(poses),
                timestamps=np.arange(num_frames) / 30.0, objects=[],
                annotations=[{} for _ in range(num_frames)],
                points_world=np.concatenate(pts), plane_transforms=np.eye(4)[None],
                frame_reader=frames_from_arrays(frames))
    clip.depth_maps = np.stack(depths)  # ground-truth camera depth (H, W) per frame, metres
    return clip
