"""Seconds per stage of a `nerflocbench build` of synthetic clips, and against today's paths.

    python benchmarks/build.py [--preset default] [--clips 1] [--frames 90] [--size 360x480]
                               [--threads 1] [--views N] [--compare] [--field DIR] [--keep DIR]

Writes synthetic clips (``nerflocbench.io.synth.generate_clips``, seed 100 + i) to a temp
folder and builds each the way ``build_one`` does, timing every stage: reading the clip,
decoding and resizing its frames, the NeRF's training iterations, the held-out evaluation,
each view's sampling and rendering (fine + coarse streams), and writing the shard (HDF5 and
its sha256). Per view it prints seconds and points per second (stored samples, 2 x H x W x N,
per second). Wall seconds and this process's CPU seconds are both printed: on a shared machine
the CPU seconds are the steadier measure.

``--compare`` also runs, on the same field and in the same process, the paths the toolkit had
before issue 15: ``render_view_reference`` (the plain query of every sample, colour gathers
recomputed, and ``field.render_rays`` in 4096-ray chunks) with numpy's ``store_samples``, and
the held-out evaluation on every pixel with ``field.render_rays`` in 16384-ray chunks. It
prints each one's seconds beside the new one's, the largest difference of every shard array
(float16 ulps for the samples, levels for the uint8 colours), and the held-out PSNR of both.

``--field DIR`` samples a saved field (``field.pt``) instead of fitting one (the fit stages are
then not timed; the held-out evaluations are, unless ``--skip-eval``). ``--keep DIR`` keeps the
clips and shards there.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


class Clock:
    """Wall and CPU seconds since the last call."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def lap(self) -> tuple[float, float]:
        wall, cpu = time.perf_counter(), time.process_time()
        out = (wall - self.wall, cpu - self.cpu)
        self.wall, self.cpu = wall, cpu
        return out


def reference_evaluate(field, clip, images, ks, indices, height, width):
    """The held-out evaluation before issue 15: every pixel, ``field.render_rays`` in
    16384-ray chunks. Returns the mean PSNR (dB)."""
    import torch
    from nerflocbench.nerf.heldout import psnr
    from nerflocbench.nerf.render import view_rays
    scores = []
    with torch.no_grad():
        for i in indices:
            o, d, _ = view_rays(ks[i], clip.cam_to_world[i], height, width)
            o, d = torch.from_numpy(o), torch.from_numpy(d)
            col = torch.cat([field.render_rays(o[s:s + 16384], d[s:s + 16384])["color"]
                             for s in range(0, o.shape[0], 16384)])
            scores.append(psnr(col.clamp(0, 1).numpy().reshape(height, width, 3), images[i]))
    return float(np.mean(scores))


def reference_streams(field, pose, kf, kc, preset, t, far) -> dict:
    """``render_streams`` as it was before issue 15 (the reference renderer, numpy storage)."""
    from nerflocbench.dataset.writer import store_samples
    from nerflocbench.nerf.render import render_view_reference
    out = {}
    for stream, k in (("fine", kf), ("coarse", kc)):
        r = render_view_reference(field, k, pose, preset.height, preset.width, t, far)
        rgb = np.clip(np.asarray(r["color"], np.float32), 0, 1)
        out[stream] = {"samples": store_samples(r["samples"]),
                       "rgb": np.round(rgb * 255).astype(np.uint8),
                       "depth": np.asarray(r["depth"], np.float32),
                       "opacity": np.asarray(r["opacity"], np.float32)}
    return out


def array_differences(new: dict, old: dict) -> dict:
    """Largest difference per array kind of two ``render_streams`` results."""
    out = {"samples_ulp": 0, "samples_changed": 0.0, "rgb_levels": 0, "depth_rel": 0.0,
           "opacity_abs": 0.0}
    for stream in new:
        a, b = new[stream], old[stream]
        ia = a["samples"].view(np.int16).astype(np.int32)
        ib = b["samples"].view(np.int16).astype(np.int32)
        out["samples_ulp"] = max(out["samples_ulp"], int(np.abs(ia - ib).max()))
        out["samples_changed"] = max(out["samples_changed"], float((ia != ib).mean()))
        out["rgb_levels"] = max(out["rgb_levels"], int(np.abs(a["rgb"].astype(int) -
                                                               b["rgb"]).max()))
        rel = np.abs(a["depth"] - b["depth"]) / np.maximum(np.abs(b["depth"]), 1e-6)
        out["depth_rel"] = max(out["depth_rel"], float(rel.max()))
        out["opacity_abs"] = max(out["opacity_abs"],
                                 float(np.abs(a["opacity"] - b["opacity"]).max()))
    return out


def bench_clip(clip_dir: Path, out: Path, preset, args) -> dict:
    from nerflocbench.dataset.build import clip_shard_path, manifest_entry
    from nerflocbench.dataset.build_config import BuildConfig
    from nerflocbench.dataset.rendering import build_clip_arrays
    from nerflocbench.dataset.writer import write_shard
    from nerflocbench.io import read_clip
    from nerflocbench.nerf import fit_clip, load_field, save_field, scene_bounds
    from nerflocbench.nerf.fit import evaluate, heldout_split, load_views
    from nerflocbench.nerf.presets import get_preset

    stages = {}
    clock = Clock()
    clip = read_clip(clip_dir)
    stages["read"] = clock.lap()
    psnr = {}
    if args.field is None:
        result = fit_clip(clip, preset.nerf_preset, seed=0, device="cpu", threads=args.threads,
                          progress=False)
        wall, cpu = clock.lap()
        m = result.metrics
        field, bounds = result.field, result.bounds
        # fit_clip's own stage clocks (wall); CPU seconds split in the same proportions
        for name, key in (("decode", "load_seconds"), ("train", "train_seconds"),
                          ("eval", "eval_seconds")):
            stages[name] = (m[key], cpu * m[key] / max(wall, 1e-9))
        stages["fit other"] = (wall - sum(stages[k][0] for k in ("decode", "train", "eval")),
                               cpu - sum(stages[k][1] for k in ("decode", "train", "eval")))
        psnr["new"] = m["psnr_heldout"]
        save_field(result, out / "fields" / clip_dir.name)
        iterations = m["iterations"]
    else:
        field = load_field(args.field)
        bounds = scene_bounds(clip)
        iterations = None
    if (args.compare or args.field is not None) and not args.skip_eval:
        p = get_preset(preset.nerf_preset)
        images, ks = load_views(clip, p.width, p.height)
        held = heldout_split(clip.num_frames)[1]
        clock.lap()
        if args.field is not None:
            from nerflocbench.nerf.fit import HELDOUT_PIXELS
            psnr["new"] = evaluate(field, clip, images, ks, held, p.height, p.width,
                                   pixels=HELDOUT_PIXELS)[0]
            stages["eval"] = clock.lap()
        psnr["new, every pixel"] = evaluate(field, clip, images, ks, held, p.height, p.width)[0]
        stages["eval, every pixel (new renderer)"] = clock.lap()
        if args.compare:
            psnr["before issue 15"] = reference_evaluate(field, clip, images, ks, held,
                                                         p.height, p.width)
            stages["eval before issue 15"] = clock.lap()
        del images

    clock.lap()
    views, ref_views, diffs = [], [], []
    arrays, attrs = build_clip_arrays(clip, field, bounds, preset, seed=0,
                                      progress=lambda: views.append(clock.lap()))
    stages["views + ground truth"] = (sum(v[0] for v in views) + clock.lap()[0], None)
    if args.compare:
        # the same views again, by the paths before issue 15, against what the shard holds
        from nerflocbench.dataset.views import choose_views, view_intrinsics, view_ranges
        frames = choose_views(clip.num_frames, preset.num_views)
        poses = [clip.cam_to_world[i] for i in frames]
        ks = [view_intrinsics(clip.intrinsics[i], clip.width, clip.height, preset.width,
                              preset.height, preset.coarse_focal_divisor) for i in frames]
        nf = view_ranges(clip, bounds, poses, ks, preset)
        ts = np.stack([np.linspace(a, b, preset.num_samples, endpoint=False) for a, b in nf])
        for i, (pose, (kf, kc), t, (_, far)) in enumerate(zip(poses, ks, ts, nf)):
            clock.lap()
            old = reference_streams(field, pose, kf, kc, preset, t, far)
            ref_views.append(clock.lap())
            new = {stream: {name: arrays[f"views/{stream}/{name}"][i]
                            for name in ("samples", "rgb", "depth", "opacity")}
                   for stream in ("fine", "coarse")}
            diffs.append(array_differences(new, old))
    shard_path = clip_shard_path(out, clip.clip_id)
    cfg = BuildConfig(preset, threads=args.threads)
    clock.lap()
    write_shard(shard_path, arrays, {
        **attrs, "clip_id": clip.clip_id, "nerf_psnr_heldout": float(psnr.get("new", "nan")),
        "fit_iterations": int(iterations or 0), "config_hash": cfg.hash(),
        "coarse_focal_divisor": preset.coarse_focal_divisor})
    entry = manifest_entry(shard_path, cfg)
    stages["write"] = clock.lap()
    import resource
    max_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"clip": clip.clip_id, "stages": stages, "max_rss_mib": max_rss, "views": views,
            "ref_views": ref_views,
            "diffs": diffs, "psnr": psnr, "bytes": entry["bytes"], "sha256": entry["sha256"],
            "points_per_view": 2 * preset.height * preset.width * preset.num_samples}


def report(res: dict, threads: int) -> None:
    print(f"\n== {res['clip']} ({threads} thread(s)): seconds, wall / CPU of this process ==")
    fmt = lambda x: "-" if x is None else f"{x:8.2f}"  # noqa: E731
    for name, (wall, cpu) in res["stages"].items():
        print(f"  {name:34s} {fmt(wall)} {fmt(cpu)}")
    pts = res["points_per_view"]
    views = res["views"]
    if views:
        print(f"  {'views (sampling + rendering)':34s} {fmt(sum(v[0] for v in views))} "
              f"{fmt(sum(v[1] for v in views))}   ({len(views)} views)")
        for i, (wall, cpu) in enumerate(views):
            line = f"    view {i:2d}: {wall:6.2f} {cpu:6.2f} s, {pts / wall / 1e6:5.2f} M points/s"
            if res["ref_views"]:
                rw, rc = res["ref_views"][i]
                d = res["diffs"][i]
                line += (f" | before issue 15 {rw:6.2f} {rc:6.2f} s: {rw / wall:4.2f}x wall, "
                         f"{rc / cpu:4.2f}x CPU | samples {d['samples_ulp']} f16 ulp "
                         f"({d['samples_changed']:.1e} of values), rgb {d['rgb_levels']} levels,"
                         f" depth {d['depth_rel']:.1e} rel, opacity {d['opacity_abs']:.1e}")
            print(line)
        if res["ref_views"]:
            rw = sum(v[0] for v in res["ref_views"])
            rc = sum(v[1] for v in res["ref_views"])
            nw = sum(v[0] for v in views)
            nc = sum(v[1] for v in views)
            print(f"  views before issue 15              {rw:8.2f} {rc:8.2f}   "
                  f"-> {rw / nw:.2f}x wall, {rc / nc:.2f}x CPU")
    for name, value in res["psnr"].items():
        print(f"  held-out PSNR, {name:24s} {value:.4f} dB")
    print(f"  shard {res['bytes'] / 2 ** 20:.1f} MiB, sha256 {res['sha256'][:16]}; peak RSS of "
          f"this process so far {res['max_rss_mib']:.0f} MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", type=int, default=1)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--size", default="360x480")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--views", type=int, default=None, help="views per clip (default: preset's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--compare", action="store_true",
                    help="also time the paths before issue 15 on the same field")
    ap.add_argument("--skip-eval", action="store_true",
                    help="with --field or --compare: no held-out evaluations (views only)")
    ap.add_argument("--field", type=Path, default=None,
                    help="sample this saved field instead of fitting one (one clip)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="build under this folder and keep it (default: a temp folder)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    import torch
    torch.set_num_threads(args.threads)
    from nerflocbench.dataset.build_config import PRESETS
    from nerflocbench.io.synth import generate_clips
    preset = PRESETS[args.preset]
    if args.views is not None:
        preset = replace(preset, num_views=args.views)
    w, h = (int(x) for x in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        clock = Clock()
        clips = generate_clips(root / "clips", num_clips=args.clips, seed=100,
                               num_frames=args.frames, width=w, height=h, progress=False)
        print(f"synthetic clips: {clock.lap()[0]:.1f} s; preset {preset.name}: "
              f"{preset.height} x {preset.width} rays x {preset.num_samples} samples, "
              f"{preset.num_views} views, fit preset {preset.nerf_preset}; "
              f"{args.threads} thread(s)")
        results = []
        for c in clips:
            res = bench_clip(Path(c), root / f"bench_{preset.name}", preset, args)
            report(res, args.threads)
            results.append(res)
        if args.json:
            args.json.write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
