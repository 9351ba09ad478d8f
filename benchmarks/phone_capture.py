"""Benchmark: ``fit`` on a phone-sized nerfstudio scene (issue 13 part 2's "done when").

The issue asks that ``nerflocbench fit`` on a real phone capture of about 50 frames at
1080 x 1920 (a nerfstudio scene without an ``objects.json``) runs at the default preset and
reports held-out PSNR. No real capture is available offline, so this builds the closest
stand-in and measures that:

1. one clip from the project's generator (``nerflocbench.io.synth.generate_clips``), 50 frames
   of 1080 wide x 1920 high by default (portrait, as a phone records);
2. written as ``ns-process-data`` writes a scene: ``images/frame_00001.jpg`` ... (JPEG quality
   95), ``transforms.json`` with ``camera_model: "OPENCV"``, ``fl_x fl_y cx cy w h`` and a mild
   distortion ``k1 k2 p1 p2``, poses in OpenGL camera axes, no ``objects.json`` and no point
   cloud (scene bounds from the cameras alone). The frames are DISTORTED with those
   coefficients (each distorted pixel samples the clean frame at its undistorted position,
   ``cv2.undistortPoints`` iterated to convergence), so that the reader's undistortion has to
   recover them; the round trip (distort, JPEG, read + undistort) is checked against the clean
   frames and the poses and intrinsics against the generator's;
3. read back with ``nerflocbench.io.nerfstudio.read_nerfstudio`` (what ``nerflocbench fit
   SCENE`` does through ``read_clip``), timing one decode + undistortion of every frame;
4. fitted with ``fit_clip(clip, "default", device="cpu")`` (600 iterations, 240 x 180 training
   frames, frames 0, 8, 16, ... held out), reporting training seconds, iterations, held-out PSNR,
   total wall seconds and peak resident memory of the read + fit.

Synthesis and scene writing run in a child process, so that the printed peak RSS is that of
reading and fitting alone (the child's peak is printed apart). Timings depend on the machine
and on its load: the load average and thread count are printed with them.

Usage::

    python benchmarks/phone_capture.py [--out phone_capture_out] [--frames 50]
        [--size 1080x1920] [--seed 0] [--threads N] [--keep]

``--keep`` reuses a scene already written under ``OUT/scene`` (it must match ``--frames`` and
``--size``). The same scene can be fitted from the command line with
``nerflocbench fit OUT/scene --out OUT/fit --device cpu``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import resource
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

#: The mild OPENCV distortion written to transforms.json (and applied to the frames).
DISTORTION = {"k1": -0.05, "k2": 0.01, "p1": 0.001, "p2": 0.001}
JPEG_QUALITY = 95
SCENE_DIR = "scene"
SYNTH_DIR = "synth"
CHECK_FILE = "scene_check.json"
#: Frames whose round trip (distort, JPEG, read + undistort) is compared with the clean frame.
CHECK_FRAMES = 3
#: OpenCV (x right, y down, z forward) <-> OpenGL (x right, y up, z backward) camera axes.
AXES_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


def parse_size(text: str) -> tuple[int, int]:
    """``"1080x1920"`` -> (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1080x1920")
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size {text!r}: at least 8x8 pixels")
    return w, h


def _opencv_k(k: np.ndarray) -> np.ndarray:
    """K with pixel centres at +0.5 (the toolkit's and nerfstudio's convention) -> K with pixel
    centres at integers (OpenCV's), as the reader shifts it."""
    shift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    return shift @ np.asarray(k, dtype=np.float64)


def distortion_maps(k: np.ndarray, dist: np.ndarray, size: tuple[int, int]):
    """Remap tables that DISTORT a clean (pinhole, intrinsics ``k``) frame of ``size`` (w, h):
    for each pixel of the distorted image, its position in the undistorted one (float32 x, y
    maps, OpenCV pixel coordinates), and the largest re-distortion error of those positions
    (pixels; how far the inverse is from exact)."""
    import cv2
    w, h = size
    kc = _opencv_k(k)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    und = cv2.undistortPoints(pts, kc, dist, None, kc, criteria=criteria).reshape(-1, 2)
    # re-distort the undistorted positions: they must land back on the pixel grid
    rays = np.concatenate([(und - kc[:2, 2]) / np.diag(kc)[:2], np.ones((len(und), 1))], 1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), kc, dist)
    err = float(np.abs(back.reshape(-1, 2) - pts.reshape(-1, 2)).max())
    map_x = und[:, 0].reshape(h, w).astype(np.float32)
    map_y = und[:, 1].reshape(h, w).astype(np.float32)
    return map_x, map_y, err


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def make_scene(out: str, frames: int, width: int, height: int, seed: int) -> dict:
    """Child process: synthesise the clip, write the nerfstudio scene under ``out/scene``,
    check it reads back. Returns (and writes to ``out/scene_check.json``) what it measured."""
    import cv2
    from nerflocbench.io import read_clip
    from nerflocbench.io.nerfstudio import read_nerfstudio
    from nerflocbench.io.synth import generate_clips

    out = Path(out)
    t0 = time.perf_counter()
    (folder,) = generate_clips(out / SYNTH_DIR, num_clips=1, seed=seed, num_frames=frames,
                               width=width, height=height, progress=False)
    t_synth = time.perf_counter() - t0

    t0 = time.perf_counter()
    clip = read_clip(folder)
    if (clip.width, clip.height) != (width, height) or clip.num_frames != frames:
        raise RuntimeError(f"the generator wrote {clip.num_frames} frames of {clip.width}x"
                         f"{clip.height}, asked for {frames} of {width}x{height}")
    scene = out / SCENE_DIR
    (scene / "images").mkdir(parents=True)
    dist = np.array([DISTORTION[k] for k in ("k1", "k2", "p1", "p2")])
    k0 = np.asarray(clip.intrinsics[0], dtype=np.float64)
    camera = {"camera_model": "OPENCV", "fl_x": float(k0[0, 0]), "fl_y": float(k0[1, 1]),
              "cx": float(k0[0, 2]), "cy": float(k0[1, 2]), "w": int(width), "h": int(height),
              **DISTORTION}
    maps: dict = {}
    inverse_err = 0.0
    check_idx = sorted({round(j * (frames - 1) / max(1, CHECK_FRAMES - 1))
                        for j in range(CHECK_FRAMES)})
    clean_check: dict[int, np.ndarray] = {}
    entries = []
    for i in range(frames):
        k = np.asarray(clip.intrinsics[i], dtype=np.float64)
        key = tuple(np.round(k.ravel(), 9))
        if key not in maps:
            mx, my, err = distortion_maps(k, dist, (width, height))
            maps[key] = (mx, my)
            inverse_err = max(inverse_err, err)
        mx, my = maps[key]
        rgb = np.asarray(clip.frame(i))
        if i in check_idx:
            clean_check[i] = rgb.copy()
        # pixels whose undistorted position falls off the clean frame (the distorted image's
        # far corners) repeat its border: the reader's undistortion never samples them
        distorted = cv2.remap(rgb, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        name = f"images/frame_{i + 1:05d}.jpg"
        if not cv2.imwrite(str(scene / name), distorted[:, :, ::-1],
                           [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
            raise RuntimeError(f"cannot write {scene / name}")
        entry = {"file_path": name,
                 "transform_matrix": (np.asarray(clip.cam_to_world[i]) @ AXES_FLIP).tolist(),
                 "colmap_im_id": i + 1}
        if not np.allclose(k, k0, rtol=0, atol=1e-9):  # a frame's own camera wins, key by key
            entry.update({"fl_x": float(k[0, 0]), "fl_y": float(k[1, 1]),
                          "cx": float(k[0, 2]), "cy": float(k[1, 2])})
        entries.append(entry)
    # as ns-process-data (COLMAP) writes it: the camera at the top level, then the frames;
    # applied_transform is reported by the reader and never applied (identity here);
    # poses_exact (the toolkit's key): the generator's cameras, so fits leave them alone
    transforms = {**camera, "frames": entries, "poses_exact": True,
                  "applied_transform": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0],
                                        [0.0, 0.0, 1.0, 0.0]]}
    (scene / "transforms.json").write_text(json.dumps(transforms, indent=2) + "\n")
    t_write = time.perf_counter() - t0

    # round trip: what the reader returns against the generator's clean frames and cameras
    back = read_nerfstudio(scene)
    psnr, black = [], []
    for i, clean in clean_check.items():
        got = np.asarray(back.frame(i))
        psnr.append(_psnr(got, clean))
        black.append(float(np.mean(np.all(got == 0, axis=2))))
    check = {
        "frames": frames, "width": width, "height": height, "seed": seed,
        "synth_clip": str(folder), "synth_seconds": round(t_synth, 2),
        "write_seconds": round(t_write, 2),
        "jpeg_bytes": int(sum(p.stat().st_size for p in (scene / "images").iterdir())),
        "distortion": DISTORTION, "distortion_inverse_max_px": inverse_err,
        "roundtrip_frames": list(clean_check), "roundtrip_psnr_db": psnr,
        "roundtrip_black_fraction": max(black),
        "pose_max_abs_diff": float(np.abs(back.cam_to_world - clip.cam_to_world).max()),
        "intrinsics_max_abs_diff": float(np.abs(back.intrinsics - clip.intrinsics).max()),
        "objects_json": (scene / "objects.json").exists(),
        "child_peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    (out / CHECK_FILE).write_text(json.dumps(check, indent=2) + "\n")
    return check


def _scene_matches(out: Path, frames: int, width: int, height: int) -> str | None:
    """Why the scene under ``out`` cannot be kept (None: it can)."""
    tj = out / SCENE_DIR / "transforms.json"
    if not tj.is_file():
        return f"{tj} does not exist"
    meta = json.loads(tj.read_text())
    if (meta.get("w"), meta.get("h"), len(meta.get("frames", []))) != (width, height, frames):
        return (f"{tj} has {len(meta.get('frames', []))} frames of {meta.get('w')}x"
                f"{meta.get('h')}, asked for {frames} of {width}x{height}")
    return None


def main() -> int:
    from nerflocbench.threads import resolve_threads

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("phone_capture_out"),
                    help="working folder: OUT/synth (the generated clip), OUT/scene (the "
                         "nerfstudio scene), OUT/scene_check.json (default: %(default)s)")
    ap.add_argument("--frames", type=int, default=50, help="frames (default: %(default)s)")
    ap.add_argument("--size", type=parse_size, default=(1080, 1920),
                    help="WIDTHxHEIGHT of the frames, portrait (default: 1080x1920)")
    ap.add_argument("--seed", type=int, default=0,
                    help="generator and fit seed (default: %(default)s)")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads of the fit (default: OMP_NUM_THREADS, else "
                         "nerflocbench.threads' default)")
    ap.add_argument("--keep", action="store_true",
                    help="reuse the scene already under OUT/scene")
    args = ap.parse_args()
    if args.frames < 2:
        ap.error("--frames must be at least 2 (one training and one held-out frame)")
    width, height = args.size
    threads, threads_from = resolve_threads(args.threads)
    out = args.out
    t_start = time.perf_counter()

    print(f"phone_capture: {args.frames} frames, {width}x{height} (w x h), seed {args.seed}, "
          f"threads {threads} ({threads_from}), {os.cpu_count()} CPUs, "
          f"load {' '.join(f'{v:.2f}' for v in os.getloadavg())}, "
          f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC, "
          f"python {platform.python_version()}")
    print("synthetic stand-in for a phone capture (no real capture is available offline)")

    # 1-2. the scene (in a child process: its memory is not counted in the read + fit peak)
    why = _scene_matches(out, args.frames, width, height) if args.keep else "not --keep"
    t_make = 0.0
    if why is None and (out / CHECK_FILE).is_file():
        check = json.loads((out / CHECK_FILE).read_text())
        print(f"scene: kept {out / SCENE_DIR}")
    else:
        if args.keep:
            print(f"scene: cannot keep ({why}): writing it")
        for sub in (SCENE_DIR, SYNTH_DIR):
            if (out / sub).exists():
                shutil.rmtree(out / sub)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        # a child that dies (killed for memory, say) raises BrokenProcessPool, never hangs
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            check = pool.submit(make_scene, str(out), args.frames, width, height,
                                args.seed).result()
        t_make = time.perf_counter() - t0
        print(f"scene: wrote {out / SCENE_DIR} in {t_make:.1f} s (synthesis "
              f"{check['synth_seconds']:.1f} s, distort + JPEG {check['write_seconds']:.1f} s, "
              f"child peak RSS {check['child_peak_rss_mib']:.0f} MiB)")
    print(f"  {check['frames']} JPEGs (quality {JPEG_QUALITY}), "
          f"{check['jpeg_bytes'] / 2 ** 20:.1f} MiB; objects.json: "
          f"{'yes' if check['objects_json'] else 'no'}; distortion "
          + " ".join(f"{k}={v}" for k, v in check["distortion"].items())
          + f" (inverse exact to {check['distortion_inverse_max_px']:.1e} px)")
    print(f"  round trip (distort, JPEG, read + undistort) vs clean frames "
          f"{check['roundtrip_frames']}: PSNR "
          + ", ".join(f"{p:.2f}" for p in check["roundtrip_psnr_db"])
          + f" dB, black (no source) pixels {100 * check['roundtrip_black_fraction']:.3f} %; "
          f"pose max |diff| {check['pose_max_abs_diff']:.1e}, intrinsics max |diff| "
          f"{check['intrinsics_max_abs_diff']:.1e}")

    # 3. read it as `nerflocbench fit SCENE` does
    import torch
    from nerflocbench.io.nerfstudio import read_nerfstudio
    from nerflocbench.nerf.fit import fit_clip
    from nerflocbench.nerf.presets import get_preset

    t_read_fit = time.perf_counter()
    t0 = time.perf_counter()
    clip = read_nerfstudio(out / SCENE_DIR)
    t_open = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_read = 0
    for fr in clip.iter_frames():
        if fr.shape != (clip.height, clip.width, 3) or fr.dtype != np.uint8:
            raise SystemExit(f"frame {n_read} is {fr.dtype} {fr.shape}")
        n_read += 1
    t_decode = time.perf_counter() - t0
    info = getattr(clip, "source_info", None) or {}
    k = clip.intrinsics[0]
    same_k = bool(np.allclose(clip.intrinsics, k[None], rtol=0, atol=1e-9))
    print(f"read: {clip.clip_id}, {clip.num_frames} frames, {clip.width}x{clip.height}, "
          f"objects {len(clip.objects)}, opened in {t_open:.2f} s, decode + undistort of all "
          f"{n_read} frames {t_decode:.1f} s ({t_decode / max(1, n_read):.3f} s/frame)")
    print(f"  undistorted intrinsics{' (all frames)' if same_k else ' (frame 0)'}: "
          f"fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f}")
    for key, val in info.items():
        print(f"  source_info {key}: {val}")

    # 4. fit at the default preset
    preset = get_preset("default")
    t0 = time.perf_counter()
    result = fit_clip(clip, "default", seed=args.seed, device="cpu", threads=threads,
                      progress=False)
    t_fit = time.perf_counter() - t0
    m = result.metrics
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t_total = time.perf_counter() - t_start
    t_read_fit = time.perf_counter() - t_read_fit
    done = m["iterations"] >= preset.iterations
    budget = ("none (runs exactly its iterations)" if preset.time_budget is None
              else f"{preset.time_budget:g} s")
    print(f"fit: preset {m['preset']} ({preset.iterations} iterations, time budget {budget}), "
          f"training size {m['train_size'][1]}x{m['train_size'][0]}, "
          f"{m['num_train_frames']} train / {m['num_heldout_frames']} held-out frames, "
          f"device {m['device']}, torch threads {m['threads']} (torch {torch.__version__})")
    print(f"  {m['iterations']} iterations ({'all' if done else 'STOPPED EARLY'}), "
          f"{m['train_seconds']:.1f} s training, {t_fit:.1f} s fit_clip wall (with loading and "
          f"evaluation), grid {m['grid_res']}, occupied {100 * m['occupied_fraction']:.1f} %, "
          f"held-out PSNR {m['psnr_heldout']:.2f} dB")

    rows = [
        ("frames, size (w x h)", f"{clip.num_frames}, {clip.width}x{clip.height}"),
        ("camera models", ", ".join(info.get("camera_models", [])) or "?"),
        ("undistorted frames", str(info.get("undistorted_frames", "?"))),
        ("objects.json", "yes" if check["objects_json"] else "no"),
        ("scene write (s)", f"{t_make:.1f}" if t_make else "kept"),
        ("read + undistort, all frames (s)", f"{t_decode:.1f}"),
        ("fit preset, threads", f"{m['preset']}, {m['threads']}"),
        ("iterations", f"{m['iterations']} / {preset.iterations}"),
        ("fit train seconds", f"{m['train_seconds']:.1f}"),
        ("fit_clip wall (s)", f"{t_fit:.1f}"),
        ("held-out PSNR (dB)", f"{m['psnr_heldout']:.2f}"),
        ("read + fit wall (s)", f"{t_read_fit:.1f}"),
        ("total wall, with scene write (s)", f"{t_total:.1f}"),
        ("peak RSS read + fit (MiB)", f"{rss:.0f}"),
    ]
    wk = max(len(r[0]) for r in rows)
    wv = max(len(r[1]) for r in rows)
    print()
    print(f"{'measure':<{wk}}  {'value':>{wv}}")
    print(f"{'-' * wk}  {'-' * wv}")
    for key, val in rows:
        print(f"{key:<{wk}}  {val:>{wv}}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
