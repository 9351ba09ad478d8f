"""Benchmark: raw held-out PSNR of a real-like scene with held-out colours from other frames.

How much a held-out frame's colour could add to the raw held-out PSNR of a real-capture-like
scene (issue 28's raw goal).

The ``raw`` protocol (``nerflocbench.nerf.heldout``) renders a held-out frame at its file pose
in the field's own colours: with per-frame appearance on, the MEAN of the training frames'
affine transforms. A phone's exposure drifts smoothly along a capture, so the frames next to
a held-out one might predict its colour better. This program fits the scene of
``benchmarks/real_capture.py`` (the same ``make_scene``; ``--kind synth``: a 90-frame
``nerflocbench synth`` clip) once at the default preset and scores its held-out frames, on the
same pixels as the fit's raw protocol, with

- ``mean``: the field's colours (the raw protocol as it is);
- ``nb1``: the mean transform of the nearest training frame on each side (clip order; one
  side at the clip's ends);
- ``nb2``: the mean of the two nearest on each side;
- ``colour_only_aligned``: an affine colour fitted on the frame's own left half and scored on
  its right half, the pose left as it is (the ``aligned`` protocol without its pose fit): what
  the best colour of each frame could give, not a prediction.

It prints one JSON line: the fit's raw and aligned PSNR, each score (dB, mean and per frame),
the learned transforms' gain range (mean of the diagonal of A) and, for the real-like scene,
the gain's correlation with the frames' true exposure (stops).

Usage::

    python benchmarks/heldout_colour.py --out OUT [--seed S] [--kind real|synth]

``OUT`` holds the scene (kept and reused when its ``truth.json`` is there: the same folder as
``benchmarks/real_capture.py --out OUT`` writes).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_capture as rc  # noqa: E402


def neighbour_transform(res, frame: int, k: int) -> np.ndarray:
    """(3, 4) mean affine transform of the ``k`` nearest training frames on each side of
    clip frame ``frame``."""
    tr = res.appearance.transforms().detach().double().cpu().numpy()
    train = np.asarray(res.train_indices)
    before = [j for j in range(len(train)) if train[j] < frame][-k:]
    after = [j for j in range(len(train)) if train[j] > frame][:k]
    return tr[before + after].mean(axis=0)


def scores(res, clip) -> dict:
    from nerflocbench.nerf.appearance import apply_affine
    from nerflocbench.nerf.fit import (HELDOUT_PIXELS, heldout_pixels, load_masks, load_views,
                                       psnr, render_image)
    from nerflocbench.nerf.heldout import evaluate_aligned
    h, w = res.metrics["train_size"]
    images, ks = load_views(clip, w, h)
    masks = load_masks(clip, w, h)
    out = {"mean": [], "nb1": [], "nb2": []}
    for i in res.heldout_indices:
        sub = heldout_pixels(i, h, w, HELDOUT_PIXELS, valid=None if masks is None else masks[i])
        gt = images[i].reshape(-1, 3) if sub is None else images[i].reshape(-1, 3)[sub]
        col = render_image(res.field, ks[i], clip.cam_to_world[i], h, w, pixels=sub)["color"]
        out["mean"].append(psnr(col, gt))
        for k in (1, 2):
            if res.appearance is None:
                out[f"nb{k}"].append(out["mean"][-1])
                continue
            t = torch.from_numpy(neighbour_transform(res, i, k)).float()
            c = apply_affine(t, torch.from_numpy(np.asarray(col, np.float32))).clamp(0, 1)
            out[f"nb{k}"].append(psnr(c.numpy(), gt))
    col_only = evaluate_aligned(res.field, images, ks, clip.cam_to_world, res.heldout_indices,
                                h, w, masks=masks, pixels=HELDOUT_PIXELS, steps=0, rays=1024,
                                scale=1.0, pose=False)
    out["colour_only_aligned"] = col_only["per_frame"]
    return {k: [round(float(np.mean(v)), 3), [round(x, 2) for x in v]] for k, v in out.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("real_capture_out"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kind", choices=("real", "synth"), default="real")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    from nerflocbench.nerf.fit import fit_clip
    out, t0 = args.out, time.time()
    if args.kind == "real":
        if not (out / rc.TRUTH_FILE).is_file():
            out.mkdir(parents=True, exist_ok=True)
            with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
                pool.submit(rc.make_scene, str(out), args.seed, 67, 50, 1080, 1920).result()
        from nerflocbench.io.nerfstudio import read_nerfstudio
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # the listed frames without an image
            clip = read_nerfstudio(out / rc.SCENE_DIR)
        kw, fit_seed = {"heldout": "aligned"}, args.seed       # as real_capture.py fits it
    else:
        from nerflocbench.io import read_clip
        from nerflocbench.io.synth import generate_clips
        folder = out / f"synth_{args.seed:05d}"
        if not (folder / "video.MOV").is_file():
            generate_clips(out, num_clips=1, seed=args.seed, num_frames=90, progress=False)
        clip = read_clip(folder)
        kw, fit_seed = {}, 0
    t1 = time.time()
    res = fit_clip(clip, "default", seed=fit_seed, device="cpu", threads=args.threads,
                   progress=False, **kw)
    m = res.metrics
    row = {"kind": args.kind, "seed": args.seed, "prep_s": round(t1 - t0, 1),
           "train_s": m["train_seconds"], "cpu_s": m["train_cpu_seconds"],
           "psnr_heldout": m["psnr_heldout"], "raw": m.get("psnr_heldout_raw", m["psnr_heldout"]),
           "protocol": m["heldout_protocol"], **scores(res, clip)}
    if res.appearance is not None:
        tr = res.appearance.transforms().detach().double().cpu().numpy()
        gain = np.trace(tr[:, :, :3], axis1=1, axis2=2) / 3
        row["gain_range"] = [round(float(gain.min()), 4), round(float(gain.max()), 4)]
        if args.kind == "real":
            truth = json.loads((out / rc.TRUTH_FILE).read_text())
            stops = np.asarray(truth["stops"])[np.asarray(res.train_indices)]
            row["gain_vs_stops_corr"] = round(float(np.corrcoef(gain, stops)[0, 1]), 3)
    print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
