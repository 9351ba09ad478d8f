"""How a fit is scored on its held-out frames: the ``raw`` and the ``aligned`` protocol.

Held-out frames are fixed (:func:`~nerflocbench.nerf.fit.heldout_split`: frames 0, 8, 16, ...
of the clip, whatever the capture; a fit reports them in ``metrics["heldout_frames"]``), and
so are the pixels scored (:func:`heldout_pixels`: a seeded subset,
drawn among the frame's valid pixels where the clip marks some invalid, e.g. the black border
of an undistorted frame).

- ``raw``: each held-out frame rendered at its own pose in the field's colours (with
  per-frame appearance on: the mean transform of the training frames), PSNR over the subset.
  On a synthetic clip (exact poses, constant exposure) that is the field's quality; on a real
  capture it also charges the field with the frame's own pose error and exposure.
- ``aligned`` (NeRF-W's split of a held-out frame, with BARF's test-time pose fit): the field
  frozen, a frame's pose correction (:class:`~nerflocbench.nerf.pose_refine.PoseCorrections`
  of one frame) is fitted by Adam, ``align_steps`` steps on ``align_rays`` fixed pixels of the
  frame's LEFT half (cols < W / 2), each step with the affine colour transform that fits those
  pixels best (:func:`~nerflocbench.nerf.appearance.fit_affine`, closed form); PSNR on the
  subset's pixels of the RIGHT half, which no fit saw. It measures what a real capture's
  held-out frame can tell about the field, not the frame's own calibration.

Every variant of ``benchmarks/real_capture.py`` is scored under both, whatever it trained with.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .appearance import apply_affine, fit_affine
from .pose_refine import PoseCorrections
from .render import render_image, view_rays

#: Seed of the left-half pixels an ``aligned`` frame is fitted on (beside the frame index).
ALIGN_SEED = 16
#: Adam's learning rate of a held-out frame's pose correction (radians; camera distances).
ALIGN_LR = 2e-3
#: Seed of a held-out frame's fixed pixel subset (beside the frame index).
HELDOUT_SEED = 15


def heldout_pixels(frame: int, height: int, width: int, count: int | None,
                   valid: np.ndarray | None = None) -> np.ndarray | None:
    """The fixed pixel subset of a held-out frame: ``count`` distinct flat indices into the
    H x W image, sorted, drawn with a generator seeded by the frame index alone (the same
    pixels on every run, machine and thread count); None (all pixels) when ``count`` is None
    or covers the image.

    ``valid`` (H, W) bool: draw among the valid pixels only (then never None: every valid
    pixel when ``count`` covers them); None: every pixel is valid (the draw above)."""
    if valid is not None:
        cand = np.flatnonzero(valid)
        if count is None or count >= len(cand):
            return cand
        rng = np.random.default_rng([HELDOUT_SEED, int(frame)])
        return np.sort(rng.choice(cand, int(count), replace=False))
    if count is None or count >= height * width:
        return None
    rng = np.random.default_rng([HELDOUT_SEED, int(frame)])
    return np.sort(rng.choice(height * width, int(count), replace=False))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two images in [0, 1]."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def half_pixels(valid: np.ndarray, side: str) -> np.ndarray:
    """(H, W) bool: the ``valid`` pixels of the ``"left"`` (cols < W // 2) or ``"right"`` half."""
    out = np.zeros_like(valid, dtype=bool)
    w = valid.shape[1]
    if side == "left":
        out[:, :w // 2] = valid[:, :w // 2]
    else:
        out[:, w // 2:] = valid[:, w // 2:]
    return out


def fit_pixels(frame: int, valid: np.ndarray, count: int) -> np.ndarray:
    """Sorted flat indices (P,) of ``count`` pixels (all when fewer) of the left half of an
    (H, W) valid mask, drawn with a generator seeded by the frame index alone."""
    cand = np.flatnonzero(half_pixels(valid, "left"))
    if count >= len(cand):
        return cand
    rng = np.random.default_rng([ALIGN_SEED, int(frame)])
    return np.sort(rng.choice(cand, int(count), replace=False))


def _frozen(field):
    """Context: the field's parameters stop requiring gradients (restored after)."""
    class _Ctx:
        def __enter__(self):
            self.flags = [(p, p.requires_grad) for p in field.parameters()]
            for p, _ in self.flags:
                p.requires_grad_(False)

        def __exit__(self, *exc):
            for p, flag in self.flags:
                p.requires_grad_(flag)
    return _Ctx()


def align_frame(field, k, c2w, image: np.ndarray, valid: np.ndarray, frame: int, *,
                steps: int, rays: int, scale: float, lr: float = ALIGN_LR,
                pose: bool = True, device=None) -> dict:
    """Fit one held-out frame's pose correction and colour on its left half (module docstring).

    Args:
        field: a :class:`~nerflocbench.nerf.field.RadianceField` (left unchanged).
        k: (3, 3) intrinsics of the ``image`` (H, W, 3) float in [0, 1]; ``c2w`` (4, 4) its
            OpenCV camera -> world pose; ``valid`` (H, W) bool.
        steps, rays: Adam steps, and left-half pixels they are fitted on.
        scale: metres of one unit of translation correction (the capture's camera distance).
        pose: fit the pose (else only the colour).

    Returns:
        ``{"c2w": (4, 4) corrected pose, "transform": (3, 4) [A | b] colour, "rotation_deg",
        "translation" (metres)}``.
    """
    device = device or next(field.parameters()).device
    h, w = image.shape[:2]
    pix = fit_pixels(frame, valid, rays)
    o, d, _ = view_rays(k, c2w, h, w)
    o = torch.from_numpy(o[pix]).to(device)
    d = torch.from_numpy(d[pix]).to(device)
    gt = torch.from_numpy(image.reshape(-1, 3)[pix].astype(np.float32)).to(device)
    corr = PoseCorrections(1, scale).to(device)
    frames = torch.zeros(len(pix), dtype=torch.long, device=device)
    with _frozen(field):
        if pose and steps > 0:
            opt = torch.optim.Adam(corr.parameters(), lr=lr)
            for step in range(steps):
                oc, dc = corr(o, d, frames)
                col = field.render_rays(oc, dc)["color"]
                m = fit_affine(col.detach(), gt)
                loss = torch.mean((apply_affine(m, col) - gt) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                for g in opt.param_groups:   # cosine decay to 0: the last steps settle
                    g["lr"] = lr * 0.5 * (1 + np.cos(np.pi * (step + 1) / steps))
        with torch.no_grad():
            oc, dc = corr(o, d, frames)
            col = field.render_rays(oc, dc)["color"]
            m = fit_affine(col, gt)
    new = corr.corrected(np.asarray(c2w, np.float64)[None])[0]
    delta = corr.delta.detach().double().cpu().numpy()[0]
    return {"c2w": new, "transform": m.detach().cpu().numpy().astype(np.float64),
            "rotation_deg": float(np.degrees(np.linalg.norm(delta[:3]))),
            "translation": float(scale * np.linalg.norm(delta[3:]))}


def evaluate_aligned(field, images, ks, cam_to_world, indices, height: int, width: int, *,
                     masks=None, pixels: int | None, steps: int, rays: int, scale: float,
                     pose: bool = True, device=None) -> dict:
    """The ``aligned`` protocol over held-out ``indices``: ``{"psnr": mean dB, "per_frame":
    [dB, ...], "rotation_deg": [...], "translation": [...]}``.

    ``images`` (N, H, W, 3) float in [0, 1], ``ks`` (N, 3, 3), ``cam_to_world`` (N, 4, 4),
    ``masks`` (N, H, W) bool or None; ``pixels``: the held-out subset's size
    (:func:`heldout_pixels`), of which the right half is scored.
    """
    out = {"psnr": float("nan"), "per_frame": [], "rotation_deg": [], "translation": []}
    for i in indices:
        valid = np.ones((height, width), bool) if masks is None else masks[i]
        fit = align_frame(field, ks[i], cam_to_world[i], images[i], valid, i, steps=steps,
                          rays=rays, scale=scale, pose=pose, device=device)
        sub = heldout_pixels(i, height, width, pixels, valid=None if masks is None else valid)
        if sub is None:
            sub = np.flatnonzero(valid)
        sub = sub[half_pixels(valid, "right").reshape(-1)[sub]]
        ren = render_image(field, ks[i], fit["c2w"], height, width, device=device, pixels=sub)
        col = apply_affine(torch.from_numpy(fit["transform"]).float(),
                           torch.from_numpy(ren["color"])).clamp(0, 1).numpy()
        out["per_frame"].append(psnr(col, images[i].reshape(-1, 3)[sub]))
        out["rotation_deg"].append(fit["rotation_deg"])
        out["translation"].append(fit["translation"])
    if out["per_frame"]:
        out["psnr"] = float(np.mean(out["per_frame"]))
    return out
