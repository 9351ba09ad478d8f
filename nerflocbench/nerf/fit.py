"""Fit the default radiance field to a clip, and score and report a fit (saving and loading a
field: :mod:`.storage`).

World frame of the clip, metres. Training frames are resized to the preset's portrait size
with ``cv2.INTER_AREA`` and their intrinsics scaled exactly with
:func:`~nerflocbench.geometry.cameras.scale_intrinsics`.

The real-capture recipe (issue 28), each part a :class:`~nerflocbench.nerf.presets.FitPreset`
option (which presets turn each on: :data:`~nerflocbench.nerf.presets.PRESETS`; what each
one is worth: ``benchmarks/real_capture.py``):

- ``valid_mask``: pixels a clip marks invalid (``clip.valid_mask(i)``: a nerfstudio scene's
  undistortion border) are never trained on; they are never scored whatever the option.
- ``appearance``: a per-frame affine colour transform of the renders
  (:mod:`~nerflocbench.nerf.appearance`): exposure and white balance changing frame to frame.
- ``pose_refine``: per-frame SE(3) corrections of the training cameras
  (:mod:`~nerflocbench.nerf.pose_refine`), regularised towards zero, from ``pose_start`` on;
  ``"auto"``: except for clips whose poses are exact by construction
  (:func:`~nerflocbench.nerf.pose_refine.poses_known_exact`: the toolkit's synthetic clips).
- the contracted background: the grid field's outer shell (always there: ``inner_fraction``
  of the grid for the inner box, the rest for everything beyond; ``far_from_aabb`` samples it
  only as far as instant-ngp's ``aabb_scale`` box, :func:`~.bounds.aabb_far`).
- ``heldout``: the protocol of ``psnr_heldout`` (:mod:`~nerflocbench.nerf.heldout`: ``raw``,
  ``aligned``, or ``"auto"``: raw where the poses are exact, else aligned); the held-out
  frames are fixed (:func:`heldout_split`) and reported (``metrics["heldout_frames"]``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import cv2
import numpy as np
import torch

from ..allocator import keep_freed_memory
from ..atomic import write_json_atomic
from ..devices import resolve_device
from ..errors import NerfLocBenchError
from ..geometry.cameras import scale_intrinsics
from ..progress import Progress
from .appearance import AffineAppearance
from .bounds import aabb_far, capture_focus, check_poses, scene_bounds
from .field import GridField, RadianceField
from .heldout import evaluate_aligned, heldout_pixels, psnr
from .pose_refine import PoseCorrections, pose_errors, poses_known_exact, refines_poses
from .presets import FitPreset, get_preset
from .render import render_image, view_rays

HOLDOUT_EVERY = 8
#: Pixels of each held-out frame that :func:`fit_clip`'s reported PSNR is measured on (a fixed,
#: seeded subset, :func:`heldout_pixels`; every pixel of smaller frames): a fifth of the
#: rendering of a default-preset frame (240 x 180 = 43200 pixels), enough pixels that the
#: subset's PSNR stays close to that of every pixel (how close: docs/MEASUREMENTS.md, "What a
#: default-preset build costs").
HELDOUT_PIXELS = 8192


@dataclass
class FitResult:
    """What :func:`fit_clip` returns.

    Attributes:
        field: the fitted :class:`RadianceField` (an ``nn.Module``; ``state_dict()`` works).
        metrics: ``psnr_heldout`` (dB), ``train_seconds``, ``preset``, ``num_train_frames``,
            ``num_heldout_frames``, ``depth_error`` (metres or None), ``iterations``,
            ``trace`` (list of (seconds, iteration, held-out PSNR) when requested),
            ``heldout_pixels`` (pixels of each held-out frame evaluated), ``eval_seconds``
            (the final held-out evaluation), ``load_seconds`` (decoding and resizing the
            frames), ...
        bounds: (lo (3,), hi (3,)) the inner scene box, world metres.
    """

    field: RadianceField
    metrics: dict
    bounds: tuple
    heldout_indices: list = dc_field(default_factory=list)
    #: the training frames' :class:`~nerflocbench.nerf.appearance.AffineAppearance` and
    #: :class:`~nerflocbench.nerf.pose_refine.PoseCorrections` (None where the preset has
    #: them off), indexed by position in ``train_indices``
    appearance: object = None
    poses: object = None
    train_indices: list = dc_field(default_factory=list)


def heldout_split(num_frames: int) -> tuple[list[int], list[int]]:
    """(train, held-out) frame indices: frames 0, 8, 16, ... are held out."""
    held = [i for i in range(num_frames) if i % HOLDOUT_EVERY == 0]
    train = [i for i in range(num_frames) if i % HOLDOUT_EVERY != 0]
    return train, held


def load_views(clip, width: int, height: int):
    """All frames resized to (height, width) float32 RGB in [0, 1] and their scaled K.

    Returns images (N, H, W, 3) float32, intrinsics (N, 3, 3) float64.
    """
    if not clip.has_video:
        raise NerfLocBenchError(f"clip {clip.clip_id}: fitting needs the frames (read it with video)")
    imgs = []
    for i, fr in enumerate(clip.iter_frames()):
        fr = np.asarray(fr)
        if fr.shape[:2] != (clip.height, clip.width):
            raise NerfLocBenchError(f"clip {clip.clip_id}: frame {i} is {fr.shape[1]}x{fr.shape[0]}"
                                    f", expected {clip.width}x{clip.height}")
        if (fr.shape[1], fr.shape[0]) != (width, height):
            fr = cv2.resize(fr, (width, height), interpolation=cv2.INTER_AREA)
        imgs.append(fr.astype(np.float32) / 255.0)
    if len(imgs) != clip.num_frames:
        raise NerfLocBenchError(f"clip {clip.clip_id}: {len(imgs)} frames decoded, "
                                f"{clip.num_frames} poses")
    k = scale_intrinsics(np.asarray(clip.intrinsics, dtype=np.float64),
                         width / clip.width, height / clip.height)
    return np.stack(imgs), k


def load_masks(clip, width: int, height: int) -> np.ndarray | None:
    """(N, H, W) bool valid-pixel masks at the training size, or None when the clip marks
    every pixel valid (it has no ``valid_mask``, or it returns None for every frame).

    A clip's ``valid_mask(i)`` is (clip.height, clip.width) bool (a nerfstudio scene's
    undistorted frames: False where the undistortion had no source, the black border). A
    training pixel is valid when every source pixel under it is (``cv2.INTER_AREA`` of the
    mask is 1): a pixel blended with the border is never trained on or scored."""
    fn = getattr(clip, "valid_mask", None)
    if not callable(fn):
        return None
    masks, any_invalid = [], False
    for i in range(clip.num_frames):
        m = fn(i)
        if m is None:
            masks.append(np.ones((height, width), bool))
            continue
        m = np.asarray(m, dtype=bool)
        if m.shape != (height, width):
            m = cv2.resize(m.astype(np.float32), (width, height),
                           interpolation=cv2.INTER_AREA) >= 1.0 - 1e-6
        any_invalid |= not m.all()
        masks.append(m)
    return np.stack(masks) if any_invalid else None


def _gt_depth(clip, i, width, height):
    maps = getattr(clip, "depth_maps", None)
    if maps is None:
        fn = getattr(clip, "depth", None)
        if not callable(fn):
            return None
        dm = fn(i)
    else:
        dm = maps[i]
    if dm is None:
        return None
    dm = np.asarray(dm, dtype=np.float32)
    if dm.shape != (height, width):
        dm = cv2.resize(dm, (width, height), interpolation=cv2.INTER_NEAREST)
    return dm


def evaluate(field, clip, images, ks, indices, height, width, stride: int = 1, device=None,
             pixels: int | None = None, masks: np.ndarray | None = None, per_frame=None):
    """Mean held-out PSNR (dB) and mean absolute depth error (metres or None) over ``indices``.

    ``stride`` > 1 evaluates every stride-th pixel row and column only (a cheap trace).
    ``pixels``: evaluate that many pixels of each frame (the fixed subset of
    :func:`heldout_pixels`; None: all). Each frame's PSNR is that of its (subset) MSE; the
    depth error is averaged over the same pixels. ``masks`` (N, H, W) bool: only valid pixels
    are scored (the subset is drawn among them). ``per_frame``: a list that gets each frame's
    PSNR appended."""
    psnrs, derrs = [], []
    for i in indices:
        k = np.array(ks[i])
        sub = None
        if stride > 1:
            k = scale_intrinsics(k, 1.0 / stride)
            h, w = height // stride, width // stride
            gt = images[i][stride // 2::stride, stride // 2::stride][:h, :w]
            if masks is not None:
                sub = np.flatnonzero(masks[i][stride // 2::stride, stride // 2::stride][:h, :w])
                gt = gt.reshape(-1, 3)[sub]
        else:
            h, w, gt = height, width, images[i]
            sub = heldout_pixels(i, h, w, pixels, valid=None if masks is None else masks[i])
            if sub is not None:
                gt = gt.reshape(-1, 3)[sub]
        out = render_image(field, k, clip.cam_to_world[i], h, w, device=device, pixels=sub)
        psnrs.append(psnr(out["color"], gt))
        if per_frame is not None:
            per_frame.append(psnrs[-1])
        if stride == 1:
            gd = _gt_depth(clip, i, width, height)
            if gd is not None:
                if sub is not None:
                    gd = gd.reshape(-1)[sub]
                ok = np.isfinite(gd) & (gd > 0) & (gd < 50)
                if ok.any():
                    derrs.append(float(np.abs(out["depth"][ok] - gd[ok]).mean()))
    return (float(np.mean(psnrs)) if psnrs else float("nan"),
            float(np.mean(derrs)) if derrs else None)


def _make_optimizer(field: GridField, p: FitPreset, lr_scale: float):
    groups = [{"params": [field.grid], "lr": p.lr_grid * lr_scale,
               "base_lr": p.lr_grid},
              {"params": [field.bg_map], "lr": p.lr_background * lr_scale,
               "base_lr": p.lr_background}]
    try:
        return torch.optim.Adam(groups, betas=(0.9, 0.99), fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(groups, betas=(0.9, 0.99))


def fit_clip(clip, preset="default", *, seed: int = 0, device: str = "auto",
             threads: int | None = None, time_budget: float | None = None, progress=True,
             trace_times=None, trace_stride: int = 2, iterations: int | None = None,
             **overrides) -> FitResult:
    """Fit the default grid field (:class:`~nerflocbench.nerf.field.GridField`) to a clip.

    Frames 0, 8, 16, ... (every 8th, starting at 0) are held out; the field is trained on the
    others, resized to the preset's size (``default``: 240 x 180 portrait, ``tiny``: 120 x 90)
    with ``cv2.INTER_AREA`` and K scaled exactly. Held-out PSNR is the mean over held-out frames
    of the per-frame PSNR of the render (at the training size, images in [0, 1]), on the fixed
    subset of :data:`HELDOUT_PIXELS` pixels of each frame (:func:`heldout_pixels`; among its
    valid pixels), under the preset's protocol (``heldout``: ``raw``, ``aligned`` or
    ``auto``, :mod:`~nerflocbench.nerf.heldout`; with ``aligned``, ``psnr_heldout_raw`` is
    reported beside it, and ``heldout_protocol`` names the one used). The real-capture
    options are the module docstring's.

    Args:
        clip: a :class:`~nerflocbench.io.clip.Clip` with frames.
        preset: ``"tiny"``, ``"default"`` or a :class:`FitPreset`.
        seed: same seed, same device, same threads -> identical weights on CPU.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        threads: torch intra-op threads while fitting (restored after); None keeps torch's.
        time_budget: training seconds (None: the preset's); the run stops at the first of
            budget and ``iterations``. Evaluation time is not counted.
        progress: show a :class:`~nerflocbench.progress.Progress` bar.
        trace_times: training seconds at which to record held-out PSNR in
            ``metrics["trace"]`` (evaluated on every ``trace_stride``-th pixel row/column).
        iterations, overrides: override preset fields.

    Returns:
        :class:`FitResult` (``metrics`` adds ``heldout_frames``, the clip indices held out,
        ``psnr_heldout_frames`` per frame, ``heldout_protocol``, ``train_cpu_seconds`` beside
        ``train_seconds``, ``samples_per_ray`` (samples evaluated per training ray, the
        step's cost independent of the machine), ``pose_refine``, and where the options are
        on ``psnr_heldout_raw``, ``valid_pixel_fraction``, ``pose_correction_deg`` / ``_m``
        (median, max)). Raises :class:`NerfLocBenchError` on broken poses (naming the frame).
    """
    if iterations is not None:
        overrides["iterations"] = iterations
    p = get_preset(preset, **overrides)
    budget = p.time_budget if time_budget is None else time_budget
    check_poses(clip)
    keep_freed_memory()   # freed tensors reused, not zero-filled anew (no number changes)
    dev = resolve_device(device)
    old_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        return _fit(clip, p, seed, dev, budget, progress, trace_times, trace_stride)
    finally:
        if threads is not None:
            torch.set_num_threads(old_threads)


def _fit(clip, p: FitPreset, seed, dev, budget, progress, trace_times, trace_stride):
    torch.manual_seed(seed)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    lo, hi = scene_bounds(clip)
    t_load = time.perf_counter()
    images, ks = load_views(clip, p.width, p.height)
    masks = load_masks(clip, p.width, p.height)     # scored: always valid pixels only
    train_masks = masks if p.valid_mask else None
    load_seconds = time.perf_counter() - t_load
    train_idx, held_idx = heldout_split(clip.num_frames)
    if not train_idx:
        raise NerfLocBenchError(f"clip {clip.clip_id}: too few frames to fit ({clip.num_frames})")
    os_, ds_, cs_, fs_ = [], [], [], []
    for j, i in enumerate(train_idx):
        o, d, _ = view_rays(ks[i], clip.cam_to_world[i], p.height, p.width)
        c = images[i].reshape(-1, 3)
        if train_masks is not None:   # pixels undistortion left without a source: not trained
            keep = train_masks[i].reshape(-1)
            o, d, c = o[keep], d[keep], c[keep]
        os_.append(o)
        ds_.append(d)
        cs_.append(c)
        fs_.append(np.full(len(o), j, np.int64))
    rays_o = torch.from_numpy(np.concatenate(os_)).to(dev)
    rays_d = torch.from_numpy(np.concatenate(ds_)).to(dev)
    rays_c = torch.from_numpy(np.concatenate(cs_)).to(dev)
    rays_f = torch.from_numpy(np.concatenate(fs_)).to(dev)   # position in train_idx
    num_rays = rays_o.shape[0]
    _, capture_r = capture_focus(clip.cam_to_world)
    appearance = AffineAppearance(len(train_idx)).to(dev) if p.appearance else None
    poses = (PoseCorrections(len(train_idx), capture_r, zero_mean=True).to(dev)
             if refines_poses(p.pose_refine, clip) else None)
    extra_opt = _extra_optimizer(p, appearance, poses)

    schedule = sorted(p.res_schedule)
    shell = {}
    if p.far_from_aabb:
        far = aabb_far(getattr(clip, "source_info", None), (lo + hi) / 2, (hi - lo) / 2)
        if far is not None:
            shell["far"] = far
    field = GridField((lo + hi) / 2, (hi - lo) / 2, res=schedule[0][1], **shell,
                      inner_fraction=p.inner_fraction, bg_res=p.bg_res, init_sigma=p.init_sigma,
                      samples_per_voxel=p.samples_per_voxel, samples_front=p.samples_front,
                      occ_threshold=p.occ_threshold,
                      cull_transmittance=p.cull_transmittance).to(dev)
    opt = _make_optimizer(field, p, 1.0)
    trace_times = sorted(trace_times or [])
    trace = []
    train_seconds = 0.0
    cpu_seconds = 0.0
    kept_samples = 0          # samples evaluated in training (the step's cost, machine-free)
    it = 0
    total = p.iterations
    last_loss = float("nan")
    with Progress(f"fit {clip.clip_id}", total=total, enabled=bool(progress)) as bar:
        while it < total:
            if budget is not None and train_seconds >= budget:
                break
            t0 = time.perf_counter()
            c0 = time.process_time()
            for when, res in schedule[1:]:
                if when == it and res != field.res:
                    field.upsample(res)
                    opt = _make_optimizer(field, p, 0.1 ** (it / p.lr_decay_iters))
                    if it >= p.occ_warmup:
                        field.update_occupancy()
            if it >= p.occ_warmup and it % p.occ_every == 0:
                field.update_occupancy()
            sel = torch.randint(0, num_rays, (p.batch_rays,), generator=gen).to(dev)
            o, d = rays_o[sel], rays_d[sel]
            refine = poses is not None and it >= p.pose_start
            if refine:
                o, d = poses(o, d, rays_f[sel])
            out = field.render_rays(o, d, return_extras=True)
            kept_samples += out["num_samples"]
            color = out["color"]
            if appearance is not None:
                color = appearance(color, rays_f[sel])
            loss = torch.mean((color - rays_c[sel]) ** 2)
            if p.tv_weight > 0:
                loss = loss + p.tv_weight * field.total_variation()
            if appearance is not None:
                loss = loss + p.appearance_weight * appearance.regulariser()
            if refine:
                loss = loss + p.pose_weight * poses.regulariser()
            opt.zero_grad(set_to_none=True)
            if extra_opt is not None:
                extra_opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if extra_opt is not None:
                extra_opt.step()
            scale = 0.1 ** ((it + 1) / p.lr_decay_iters)
            for g in opt.param_groups:
                g["lr"] = g["base_lr"] * scale
            if extra_opt is not None:
                for g in extra_opt.param_groups:
                    g["lr"] = g["base_lr"] * scale
            it += 1
            if dev.type == "cuda":
                torch.cuda.synchronize()
            train_seconds += time.perf_counter() - t0
            cpu_seconds += time.process_time() - c0
            if it % 20 == 0:
                last_loss = float(loss.detach())
                bar.advance(20, info=f"mse {last_loss:.4f} res {field.res}")
            while trace_times and train_seconds >= trace_times[0]:
                trace_times.pop(0)
                ps, _ = evaluate(field, clip, images, ks, held_idx, p.height, p.width,
                                 stride=trace_stride, device=dev, masks=masks)
                trace.append((round(train_seconds, 2), it, round(ps, 3)))
        bar.advance(it - bar.done)
    t_eval = time.perf_counter()
    raw_frames: list = []
    if held_idx:
        ps, derr = evaluate(field, clip, images, ks, held_idx, p.height, p.width, device=dev,
                            pixels=HELDOUT_PIXELS, masks=masks, per_frame=raw_frames)
    else:
        ps, derr = float("nan"), None
    extra = {}
    protocol = p.heldout
    if protocol == "auto":
        protocol = "raw" if poses_known_exact(clip) else "aligned"
    if protocol == "aligned" and held_idx:
        al = evaluate_aligned(field, images, ks, clip.cam_to_world, held_idx, p.height, p.width,
                              masks=masks, pixels=HELDOUT_PIXELS, steps=p.align_steps,
                              rays=p.align_rays, scale=capture_r, device=dev)
        extra = {"psnr_heldout_raw": ps, "psnr_heldout_frames_raw": raw_frames,
                 "psnr_heldout_frames": al["per_frame"],
                 "heldout_align_rotation_deg": al["rotation_deg"],
                 "heldout_align_translation": al["translation"]}
        ps = al["psnr"]
    elif protocol != "raw":
        raise NerfLocBenchError(f"fit preset {p.name}: heldout {p.heldout!r} is not 'raw', "
                                f"'aligned' or 'auto'")
    else:
        extra = {"psnr_heldout_frames": raw_frames}
    if masks is not None:
        extra["valid_pixel_fraction"] = float(masks.mean())
    if poses is not None:
        moved = poses.corrected(np.asarray(clip.cam_to_world)[train_idx])
        rot, shift = pose_errors(moved, np.asarray(clip.cam_to_world)[train_idx])
        extra["pose_correction_deg"] = [float(np.median(rot)), float(rot.max())]
        extra["pose_correction_m"] = [float(np.median(shift)), float(shift.max())]
    eval_seconds = time.perf_counter() - t_eval
    metrics = {"psnr_heldout": ps, "train_seconds": round(train_seconds, 3), "preset": p.name,
               "train_cpu_seconds": round(cpu_seconds, 3), "heldout_protocol": protocol,
               "samples_per_ray": round(kept_samples / max(1, it * p.batch_rays), 2),
               "pose_refine": poses is not None,
               "heldout_frames": list(held_idx), **extra,
               "eval_seconds": round(eval_seconds, 3), "load_seconds": round(load_seconds, 3),
               "heldout_pixels": min(HELDOUT_PIXELS, p.height * p.width),
               "num_train_frames": len(train_idx), "num_heldout_frames": len(held_idx),
               "depth_error": derr, "iterations": it, "grid_res": field.res,
               "occupied_fraction": float(field.occupancy.float().mean()),
               "seed": seed, "device": str(dev), "threads": torch.get_num_threads(),
               "train_size": [p.height, p.width], "bounds": [lo.tolist(), hi.tolist()]}
    if trace:
        metrics["trace"] = trace
    return FitResult(field=field, metrics=metrics, bounds=(lo, hi), heldout_indices=held_idx,
                     appearance=appearance, poses=poses, train_indices=train_idx)


def _extra_optimizer(p: FitPreset, appearance, poses):
    """Adam over the appearance transforms and pose corrections (None when both are off);
    their learning rates decay with the field's. Kept apart from the field's optimizer, which
    is rebuilt whenever the grid grows."""
    groups = []
    if appearance is not None:
        groups.append({"params": [appearance.weight], "lr": p.lr_appearance,
                       "base_lr": p.lr_appearance})
    if poses is not None:
        groups.append({"params": [poses.delta], "lr": p.lr_pose, "base_lr": p.lr_pose})
    return torch.optim.Adam(groups, betas=(0.9, 0.99)) if groups else None


def write_fit_report(result: FitResult, clip, out_dir) -> None:
    """Write ``metrics.json`` and ``heldout.png`` (two held-out frames: truth | render) to
    ``out_dir``. A clip read from a nerfstudio scene adds what its reader reported
    (``source``: camera models and undistortion, skipped frames, the RGBA background,
    bounds source, ``aabb_scale``; see :mod:`nerflocbench.io.nerfstudio`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = dict(result.metrics)
    source = getattr(clip, "source_info", None)
    if source:
        m["source"] = source
    write_json_atomic(out / "metrics.json", m, indent=2, default=float)
    h, w = m["train_size"]
    held = result.heldout_indices[:2] or [0]
    rows = []
    for i in held:
        gt = np.asarray(clip.frame(i))
        gt = cv2.resize(gt, (w, h), interpolation=cv2.INTER_AREA)
        k = scale_intrinsics(np.asarray(clip.intrinsics[i], np.float64), w / clip.width,
                             h / clip.height)
        ren = render_image(result.field, k, clip.cam_to_world[i], h, w)["color"]
        ren = (ren * 255 + 0.5).astype(np.uint8)
        rows.append(np.concatenate([gt, ren], axis=1))
    img = np.concatenate(rows, axis=0)
    cv2.imwrite(str(out / "heldout.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
