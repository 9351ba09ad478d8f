"""Tracking: run a trained model along a clip's trajectory through its fitted NeRF.

For every ``every``-th frame of a clip, the frame's pose is turned into the per-view inputs the
builder writes, through the public functions the builder uses (:mod:`nerflocbench.dataset.views`
and :mod:`nerflocbench.dataset.rendering`: fine camera = the frame's intrinsics resized to the
model's H x W, coarse camera = focal / ``coarse_focal_divisor``, N camera depths equally spaced
in [near, far), samples / colour / depth / opacity rendered with
:func:`~nerflocbench.nerf.render_view`, stored the way :func:`write_shard` stores them:
float16 samples with sigma clamped to ``SIGMA_MAX``, colour quantised to 8 bits). The views are
collated like :func:`~nerflocbench.dataset.torch_dataset.collate_views`, run through the
network and decoded with :func:`~nerflocbench.training.detections.decode`.

``near``/``far`` are taken over all frames of the clip (as the builder takes them over a clip's
views), so a frame's boxes do not depend on which other frames are tracked; the scene bounds come from the field (a :class:`GridField`'s inner box is the clip's
:func:`scene_bounds`) or from the clip.

Output (:func:`write_track`)::

    {"clip": clip id, "every": K, "size": [H, W], "near": m, "far": m,
     "objects": [{"category", "corners_world": 8 x 3}],          # ground truth, world
     "frames": [{"frame": i, "cam_to_world": 4 x 4,
                 "boxes": [{"corners": 8 x 3 camera frame (fitted true box), "corners_world":
                            8 x 3, "raw_corners": 8 x 3 camera frame, "category", "score"}]}]}

and an overlay animation (:func:`write_overlay`): ground truth red, predictions blue, drawn on
the real frame (or on the fine render when the clip has no frames).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from ..atomic import write_json_atomic
from ..errors import NerfLocBenchError

__all__ = ["track_clip", "write_track", "write_overlay", "frame_inputs", "resolve_field",
           "draw_boxes"]

#: BGR-free RGB colours of the overlay.
GT_COLOR = (230, 30, 30)
PRED_COLOR = (40, 90, 255)


def _build_preset_for(info: dict, downsample: int):
    """The builder preset whose view size matches a checkpoint (else one made to measure)."""
    from ..dataset.build_config import PRESETS, BuildPreset
    h, w, n = info["height"] * downsample, info["width"] * downsample, info["num_samples"]
    for p in PRESETS.values():
        if (p.height, p.width, p.num_samples) == (h, w, n):
            return p
    return BuildPreset("track", h, w, n, 1, "tiny")


def frame_inputs(field, clip, frame: int, preset, t: np.ndarray, far: float,
                 streams=("fine", "coarse"), modality=("X", "C", "D"), downsample: int = 1
                 ) -> dict:
    """One dataset item (the keys of ``NeRFLocDataset.__getitem__``) for a clip frame's pose.

    Args:
        field: the clip's radiance field (world frame, metres).
        clip: the :class:`~nerflocbench.io.clip.Clip`.
        frame: frame index.
        preset: a :class:`~nerflocbench.dataset.build_config.BuildPreset` (H, W, N, coarse
            divisor).
        t: (N,) camera depths, metres; ``far``: where the last segment ends, metres (the
            frame's range, :func:`~nerflocbench.dataset.views.view_ranges`).
        downsample: average-pool factor on H, W (K divided by it), as the dataset does.

    Returns:
        dict of tensors: ``{s}_K`` (3, 3); with X ``{s}_samples`` (H, W, N, 4) float16; with C
        ``{s}_rgb`` (H, W, 3) in [0, 1]; with D ``{s}_depth``, ``{s}_opacity`` (H, W) metres;
        ``t`` (N,); ``up`` (3,) camera frame; ``gt_corners`` (O, 9, 3) camera frame, metres; ``gt_category_id`` (O,);
        ``gt_visibility`` (O,); ``shard`` (clip id); ``view`` (the frame index).
    """
    from ..dataset.rendering import render_streams
    from ..dataset.views import clip_classes, view_ground_truth, view_intrinsics, view_up
    from ..dataset.torch_dataset import pool_hw
    pose = np.asarray(clip.cam_to_world[frame], np.float64)
    kf, kc = view_intrinsics(clip.intrinsics[frame], clip.width, clip.height, preset.width,
                             preset.height, preset.coarse_focal_divisor)
    item: dict = {"shard": clip.clip_id, "view": int(frame)}
    rendered = render_streams(field, pose, kf, kc, preset, t, far, streams=streams,
                              render_color="C" in modality)
    for s, r in rendered.items():
        kd = (kf if s == "fine" else kc).copy()
        kd[:2] /= downsample
        item[f"{s}_K"] = torch.from_numpy(kd)
        if "X" in modality:
            sm = r["samples"]
            if downsample > 1:
                sm = pool_hw(sm.astype(np.float32), downsample).astype(np.float16)
            item[f"{s}_samples"] = torch.from_numpy(np.ascontiguousarray(sm))
        if "C" in modality:
            rgb = r["rgb"].astype(np.float32) / 255.0
            item[f"{s}_rgb"] = torch.from_numpy(np.ascontiguousarray(pool_hw(rgb, downsample)))
        if "D" in modality:
            for name in ("depth", "opacity"):
                item[f"{s}_{name}"] = torch.from_numpy(np.ascontiguousarray(
                    pool_hw(r[name], downsample)))
    item["t"] = torch.from_numpy(np.asarray(t, np.float32))
    item["up"] = torch.from_numpy(view_up(clip, pose).astype(np.float32))
    cam, vis = view_ground_truth(clip, pose, kf, preset)
    _, ids = clip_classes(clip)
    item["gt_corners"] = torch.from_numpy(np.asarray(cam, np.float32))
    item["gt_category_id"] = torch.as_tensor(ids, dtype=torch.int64)
    item["gt_visibility"] = torch.from_numpy(np.asarray(vis, np.float32))
    return item


def resolve_field(clip, field_path=None, bench_dir=None, seed: int = 0, log=None):
    """The clip's field: ``field_path``, else ``BENCH/fields/<shard stem>/field.pt``, else a
    tiny fit made now (with a warning). ``bench_dir``: the bench folder, or an open
    :class:`~nerflocbench.dataset.bench.Bench` (its manifest not read again)."""
    from ..dataset.bench import Bench
    from ..dataset.layout import BenchLayout
    from ..nerf import fit_clip, load_field
    if field_path is not None:
        return load_field(field_path)
    if bench_dir is not None:
        if BenchLayout(bench_dir).is_bench():  # the one verification: its manifest (no
            Bench.of(bench_dir, [])            # shard is read, only the clip's field)
        p = BenchLayout(bench_dir).clip_field_path(clip.clip_id)
        if not p.is_file():
            raise NerfLocBenchError(f"clip {clip.clip_id}: no fitted field at {p}")
        return load_field(p)
    msg = (f"clip {clip.clip_id}: no --field or --bench given; fitting a NeRF now with the "
           f"tiny preset (weaker than the benchmark's fields)")
    warnings.warn(msg, stacklevel=2)
    if log is not None:
        log(f"warning: {msg}")
    return fit_clip(clip, "tiny", seed=seed, device="cpu", progress=False).field


def _bounds(field, clip):
    b = getattr(field, "bounds", None)
    if b is not None:
        lo, hi = b
        return (np.asarray(lo.detach().cpu() if torch.is_tensor(lo) else lo, np.float64),
                np.asarray(hi.detach().cpu() if torch.is_tensor(hi) else hi, np.float64))
    from ..nerf import scene_bounds
    return scene_bounds(clip)


@torch.no_grad()
def track_clip(model, checkpoint: dict, field, clip, *, every: int = 1, frames=None,
               batch_size: int = 4, device="cpu", top_k: int | None = None,
               progress: bool = False) -> dict:
    """Per-frame predictions of ``model`` along ``clip`` (see the module docstring).

    Args:
        model: the network (``load_model(checkpoint)[0]``).
        checkpoint: the checkpoint dict (``config``, ``info``).
        field: the clip's radiance field.
        clip: the :class:`~nerflocbench.io.clip.Clip` (frames optional).
        every: track every K-th frame (0, K, 2K, ...); ``frames`` overrides with a list.

    Returns:
        the track document (JSON-able dict) with ``frames`` in order.
    """
    from ..dataset.torch_dataset import STREAM_CHOICES, STREAMS, collate_views
    from ..progress import Progress
    from ..training.detections import decode, model_inputs, to_device
    config, info = checkpoint["config"], checkpoint["info"]
    mo, tr = config["model"], config["train"]
    streams = STREAM_CHOICES.get(mo.get("streams", "both"), STREAMS)
    modality = tuple(mo.get("modality", "X+C+D").split("+"))
    ds = int(tr.get("downsample", 1))
    preset = _build_preset_for(info, ds)
    top_k = int(config.get("top_k", 10) if top_k is None else top_k)
    idx = list(range(0, clip.num_frames, max(1, int(every)))) if frames is None else list(frames)
    if not idx:
        raise NerfLocBenchError(f"clip {clip.clip_id}: no frames to track")
    from ..dataset.views import sample_depths, view_intrinsics, view_ranges
    bounds = _bounds(field, clip)
    # over all frames (the ``scene`` rule pools them): a frame's boxes never depend on ``every``
    ks = [view_intrinsics(clip.intrinsics[i], clip.width, clip.height, preset.width,
                          preset.height, preset.coarse_focal_divisor)
          for i in range(clip.num_frames)]
    nf = view_ranges(clip, bounds, list(clip.cam_to_world), ks, preset)
    near, far = float(nf[:, 0].min()), float(nf[:, 1].max())
    model = model.to(device).eval()
    out_frames = []
    with Progress(f"track {clip.clip_id}", total=len(idx), enabled=progress) as bar:
        for s in range(0, len(idx), batch_size):
            chunk = idx[s:s + batch_size]
            items = [frame_inputs(field, clip, i, preset,
                                  sample_depths(nf[i, 0], nf[i, 1], preset.num_samples),
                                  float(nf[i, 1]), streams, modality, ds) for i in chunk]
            batch = to_device(collate_views(items), device)
            views = decode(model(model_inputs(batch)), batch["t"], top_k)
            for i, boxes in zip(chunk, views):
                pose = np.asarray(clip.cam_to_world[i], np.float64)
                recs = []
                for b in boxes:
                    cam = np.asarray(b["fitted_corners"], np.float64)
                    world = cam @ pose[:3, :3].T + pose[:3, 3]
                    recs.append({"corners": cam.tolist(), "corners_world": world.tolist(),
                                 "raw_corners": b["corners"], "category": b["category"],
                                 "score": float(b["score"])})
                out_frames.append({"frame": int(i), "cam_to_world": pose.tolist(),
                                   "boxes": recs})
            bar.advance(len(chunk))
    objects = [{"category": o.category, "corners_world": o.keypoints_world()[1:].tolist()}
               for o in clip.objects]
    return {"clip": clip.clip_id, "every": int(every), "size": [preset.height, preset.width],
            "near": near, "far": far, "objects": objects, "frames": out_frames}


def write_track(path, doc: dict) -> Path:
    """Write the track document as JSON, atomically (:func:`nerflocbench.atomic.write_json_atomic`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json_atomic(path, doc)


def draw_boxes(image: np.ndarray, corners_cam: np.ndarray, k: np.ndarray, color,
               thickness: int = 2) -> np.ndarray:
    """Draw boxes (B, 8, 3) camera-frame corners (metres) with intrinsics K (3, 3) of the image
    (H, W, 3) uint8 RGB; edges with an end behind the camera (z < 1 cm) are skipped."""
    import cv2
    from ..geometry.boxes import BOX_EDGES
    img = np.ascontiguousarray(image.copy())
    for c in np.asarray(corners_cam, np.float64).reshape(-1, 8, 3):
        z = c[:, 2]
        uv = (c @ np.asarray(k, np.float64).T)[:, :2] / np.where(z > 1e-2, z, 1.0)[:, None]
        for a, b in BOX_EDGES - 1:
            if z[a] > 1e-2 and z[b] > 1e-2 and np.isfinite(uv[[a, b]]).all() \
                    and np.abs(uv[[a, b]]).max() < 1e5:
                cv2.line(img, tuple(int(round(x)) for x in uv[a]),
                         tuple(int(round(x)) for x in uv[b]), color, thickness, cv2.LINE_AA)
    return img


def write_overlay(path, doc: dict, clip, field=None, *, min_score: float = 0.5,
                  max_boxes: int = 3, fps: float = 6.0, max_side: int = 480) -> Path:
    """Overlay animation of a track: ground truth red, predictions blue.

    Drawn on the real frames when the clip has them (resized so the longer side is at most
    ``max_side`` pixels), else on a render of ``field`` at the track's size. Predictions with a
    score >= ``min_score`` (at most ``max_boxes``; the best one when none reaches it) are drawn.
    ``.gif`` is written with PIL, ``.mp4`` / ``.avi`` with ``cv2.VideoWriter``.
    """
    import cv2
    from ..geometry.cameras import scale_intrinsics, world_to_camera
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    gt_world = np.asarray([o["corners_world"] for o in doc["objects"]], np.float64).reshape(-1, 8, 3)
    images = []
    for fr in doc["frames"]:
        i = fr["frame"]
        pose = np.asarray(fr["cam_to_world"], np.float64)
        if clip.has_video:
            img = np.asarray(clip.frame(i))
            sc = min(1.0, max_side / max(img.shape[:2]))
            h, w = int(round(img.shape[0] * sc)), int(round(img.shape[1] * sc))
            if sc < 1:
                img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
            k = scale_intrinsics(np.asarray(clip.intrinsics[i], np.float64), w / clip.width,
                                 h / clip.height)
        else:
            if field is None:
                raise NerfLocBenchError("the clip has no frames: pass its field to render them")
            from ..nerf.render import render_image
            h, w = doc["size"]
            k = scale_intrinsics(np.asarray(clip.intrinsics[i], np.float64), w / clip.width,
                                 h / clip.height)
            img = (np.clip(render_image(field, k, pose, h, w)["color"], 0, 1) * 255
                   + 0.5).astype(np.uint8)
        if len(gt_world):
            img = draw_boxes(img, world_to_camera(gt_world, pose), k, GT_COLOR)
        boxes = sorted(fr["boxes"], key=lambda b: -b["score"])
        shown = [b for b in boxes if b["score"] >= min_score][:max_boxes] or boxes[:1]
        if shown:
            img = draw_boxes(img, np.asarray([b["corners"] for b in shown]), k, PRED_COLOR)
        cv2.putText(img, f"frame {i}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255),
                    1, cv2.LINE_AA)
        images.append(img)
    if not images:
        raise NerfLocBenchError("no frames to draw")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image
        frames = [Image.fromarray(im) for im in images]
        frames[0].save(path, save_all=True, append_images=frames[1:],
                       duration=int(round(1000 / fps)), loop=0)
    elif suffix in (".mp4", ".avi"):
        h, w = images[0].shape[:2]
        fourcc = cv2.VideoWriter_fourcc(*("mp4v" if suffix == ".mp4" else "MJPG"))
        vw = cv2.VideoWriter(str(path), fourcc, float(fps), (w, h))
        if not vw.isOpened():
            raise NerfLocBenchError(f"{path}: cv2 cannot open a video writer for {suffix}")
        for im in images:
            vw.write(cv2.cvtColor(cv2.resize(im, (w, h)), cv2.COLOR_RGB2BGR))
        vw.release()
    else:
        raise NerfLocBenchError(f"{path}: overlay must be .gif, .mp4 or .avi")
    return path
