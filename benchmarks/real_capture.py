"""Benchmark: a real-capture-like scene fitted with each part of the real-capture recipe on and off.

``benchmarks/phone_capture.py`` writes a clean synthetic scene as ``ns-process-data`` would.
A phone capture that went through instant-ngp's ``colmap2nerf.py`` differs from it in ways that
cost a NeRF fit (issue 28): exposure and white balance change from frame to frame, COLMAP's
poses are off by a fraction of a degree and a centimetre or two, the background lies far
beyond the object, some frames are motion blurred, undistortion leaves a black border, and the
file lists more frames than there are images. This program builds that stand-in and fits it
with the recipe's parts switched on and off, side by side, in one run:

1. A scene from the project's generator (``nerflocbench.io.synth.build_scene``: 1-3 objects in
   a textured room) whose room is enlarged so that its walls stand 7-12 m from the objects
   (the far background, 5-15x the capture's camera distance) and its ceiling 4.5-6 m up.
2. ``--listed`` (67) poses on a hand-held partial orbit (0.9-1.5 m from the objects, 15-40
   degrees above them), of which ``--images`` (50) are rendered at 1080 x 1920 (portrait) and
   written as JPEG (quality 92); the others stay listed in ``transforms.json`` without an
   image (the reader skips them with one warning).
3. Per frame, in linear light: an exposure gain (a smooth drift of +-0.35 stops plus 0.05
   stops of jitter) and white-balance gains on red and blue (+-5 % drift, 1 % jitter); about
   one frame in six is motion blurred (a straight blur of 12-40 px at 1080 wide, a random
   direction); then the OPENCV distortion ``k1 k2 p1 p2`` of :data:`DISTORTION` (pincushion:
   undistorting onto the same K leaves black corners).
4. COLMAP-sized pose error on every listed frame (train and held-out alike): a rotation of
   0.5-1 degree about a random axis and a translation of 1-2 cm in a random direction
   (camera frame), then the poses normalised as ``colmap2nerf.py`` does (the mean camera up
   turned to +z, the optical axes' convergence point at the origin, the mean camera distance
   scaled to 4 units), in OpenGL axes.
5. ``transforms.json`` as ``colmap2nerf.py`` writes it: ``camera_angle_x/y fl_x fl_y cx cy w h
   k1 k2 p1 p2`` without ``camera_model``, ``aabb_scale`` 4, each frame's ``file_path``
   (``./images/NNNN.jpg``), ``sharpness`` and ``transform_matrix``; no points, no boxes.

Then it reads the scene with ``read_nerfstudio`` and fits it (``fit_clip``) once per variant:
``before`` (the default preset as it was before issue 28, :data:`BEFORE`), ``default`` (the
default preset now), ``no-<part>`` (the default with one part of the recipe off,
:data:`PARTS`: ``mask``, ``appearance``, ``pose``, ``contraction``) and ``+<option>`` (the
default with an option tried and not kept, :data:`TRIED`: ``aabb``). Every fit is scored under
both protocols of ``nerflocbench.nerf.heldout``: ``raw`` (each held-out frame rendered at its
file pose, over the fixed subset of its valid pixels) and ``aligned`` (each held-out frame's
pose correction and affine colour fitted on its left half with the field frozen, PSNR on its
right half), and ``raw+border`` is raw over every pixel of the subset, the black border
included (as the toolkit scored before issue 28). ``--synthetic SEED...`` also fits 90-frame
clips of ``nerflocbench synth`` (written, then read back from their files) with ``before``
and ``default``: what the recipe costs clean synthetic clips.

Scene synthesis runs in a child process. Timings depend on the machine and its load: the load
average is printed with every fit, its CPU seconds beside its wall seconds, and the samples it
evaluated per training ray (its cost on any machine).

Usage::

    python benchmarks/real_capture.py [--out real_capture_out] [--seed 0] [--keep]
        [--variants before,default,no-mask,...] [--synthetic [SEED ...]] [--threads N]
        [--set FIELD=JSON ...] [--save DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from phone_capture import AXES_FLIP, distortion_maps  # noqa: E402

#: instant-ngp's colmap2nerf.py writes these without ``camera_model``; k1 > 0 (pincushion)
#: so that undistortion onto the same K leaves a black border.
DISTORTION = {"k1": 0.04, "k2": -0.01, "p1": 0.0008, "p2": -0.0005}
JPEG_QUALITY = 92
AABB_SCALE = 4
SCENE_DIR = "scene"
TRUTH_FILE = "truth.json"


def _smooth(rng: np.random.Generator, n: int, terms: int = 3, cycles: float = 2.0) -> np.ndarray:
    """(n,) a smooth random signal in about [-1, 1]: a few low-frequency sinusoids."""
    t = np.linspace(0.0, 1.0, n)
    amps = rng.uniform(0.3, 1.0, terms)
    out = sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in
              zip(amps, rng.uniform(0.3, cycles, terms), rng.uniform(0, 2 * np.pi, terms)))
    return out / amps.sum()


def _look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    from nerflocbench.geometry.cameras import look_at
    return look_at(eye, target, roll=roll)


def camera_orbit(rng: np.random.Generator, target: np.ndarray, n: int) -> np.ndarray:
    """(n, 4, 4) OpenCV camera -> scene poses of a hand-held partial orbit around ``target``
    (scene frame, +y up, metres): 0.9-1.5 m away, 15-40 degrees above it, 120-200 degrees of
    arc, a few mm of smooth shake and up to 2 degrees of roll."""
    r0, r1 = np.sort(rng.uniform(0.9, 1.5, 2))
    e0, e1 = np.sort(np.deg2rad(rng.uniform(15.0, 40.0, 2)))
    span = np.deg2rad(rng.uniform(120.0, 200.0)) * rng.choice([-1.0, 1.0])
    theta = rng.uniform(-np.pi, np.pi) + span * np.linspace(0.0, 1.0, n)
    radius = r0 + (r1 - r0) * (0.5 + 0.5 * _smooth(rng, n))
    elev = e0 + (e1 - e0) * (0.5 + 0.5 * _smooth(rng, n))
    eye = np.stack([target[0] + radius * np.cos(elev) * np.cos(theta),
                    target[1] + radius * np.sin(elev),
                    target[2] + radius * np.cos(elev) * np.sin(theta)], axis=1)
    eye += 0.004 * np.stack([_smooth(rng, n, 4, 8) for _ in range(3)], axis=1)
    look = target + 0.03 * np.stack([_smooth(rng, n, 3, 3) for _ in range(3)], axis=1)
    roll = np.deg2rad(2.0) * _smooth(rng, n, 3, 2)
    return np.stack([_look_at(eye[i], look[i], roll[i]) for i in range(n)])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    import cv2
    return cv2.Rodrigues((np.asarray(axis, np.float64) / np.linalg.norm(axis) * angle)
                         .reshape(3, 1))[0]


def pose_noise(rng: np.random.Generator, n: int, deg=(0.5, 1.0), metres=(0.01, 0.02)
               ) -> np.ndarray:
    """(n, 4, 4) camera-frame perturbations: a rotation of ``deg`` degrees (uniform in the
    range) about a random axis, a translation of ``metres`` in a random direction."""
    out = np.repeat(np.eye(4)[None], n, axis=0)
    for i in range(n):
        out[i, :3, :3] = _rotation(rng.normal(size=3), np.deg2rad(rng.uniform(*deg)))
        v = rng.normal(size=3)
        out[i, :3, 3] = v / np.linalg.norm(v) * rng.uniform(*metres)
    return out


def colmap2nerf_normalise(c2w: np.ndarray) -> tuple[np.ndarray, float]:
    """OpenCV camera -> world poses (N, 4, 4) normalised as instant-ngp's colmap2nerf.py does
    it (written here from its description): the mean camera up turned to +z, the point closest
    to every optical axis moved to the origin, the mean camera distance to it scaled to 4.
    Returns the similarity (4, 4) world -> normalised (rotation times scale, translation) and
    the scale (units per metre)."""
    from nerflocbench.nerf.bounds import convergence_point
    up = -c2w[:, :3, 1].mean(axis=0)
    up /= np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    s, c = np.linalg.norm(v), float(up @ z)
    rot = np.eye(3) if s < 1e-12 else _rotation(v, math.atan2(s, c))
    centres = c2w[:, :3, 3] @ rot.T
    turned = c2w.copy()
    turned[:, :3, :3] = rot @ c2w[:, :3, :3]
    turned[:, :3, 3] = centres
    focus = convergence_point(turned)
    scale = 4.0 / float(np.linalg.norm(centres - focus, axis=1).mean())
    sim = np.eye(4)
    sim[:3, :3] = scale * rot
    sim[:3, 3] = -scale * focus
    return sim, scale


def apply_similarity(sim: np.ndarray, scale: float, c2w: np.ndarray) -> np.ndarray:
    """Camera -> world poses (N, 4, 4) moved by a similarity (4, 4) of scale ``scale``."""
    out = sim @ c2w
    out[:, :3, :3] /= scale
    return out


def motion_blur(linear: np.ndarray, length: float, angle: float) -> np.ndarray:
    """A straight motion blur of ``length`` pixels at ``angle`` radians of an (H, W, 3) float
    image (a normalised line kernel, as a camera turning during the exposure)."""
    import cv2
    size = int(math.ceil(length)) | 1
    ker = np.zeros((size, size), np.float32)
    c = (size - 1) / 2
    for s in np.linspace(-length / 2, length / 2, 4 * size):
        x, y = c + s * math.cos(angle), c + s * math.sin(angle)
        ker[int(round(y)), int(round(x))] += 1.0
    ker /= ker.sum()
    return cv2.filter2D(linear, -1, ker, borderType=cv2.BORDER_REFLECT)


def make_scene(out: str, seed: int, listed: int, images: int, width: int, height: int) -> dict:
    """Child process: build, render and write the scene (module docstring); returns and writes
    ``out/truth.json`` (what was done to each frame: the exact poses, gains, blur)."""
    import cv2
    from nerflocbench.io.synth.render import render_view
    from nerflocbench.io.synth.scene import build_scene

    t0 = time.perf_counter()
    out = Path(out)
    scene_dir = out / SCENE_DIR
    (scene_dir / "images").mkdir(parents=True)
    r_scene, r_cam, r_photo, r_pose, r_pick = (np.random.default_rng(s) for s in
                                               np.random.SeedSequence(int(seed)).spawn(5))
    scene = build_scene(r_scene)
    room = scene.room
    centres = np.array([o.to_scene(o.box_center) for o in scene.objects])
    target = centres.mean(axis=0)
    half = r_scene.uniform(7.0, 12.0, 2)
    room.lo = np.array([target[0] - half[0], 0.0, target[2] - half[1]])
    room.hi = np.array([target[0] + half[0], r_scene.uniform(4.5, 6.0), target[2] + half[1]])
    poses = camera_orbit(r_cam, target, listed)
    fx = round(width * r_cam.uniform(0.95, 1.05) * 256) / 256
    k = np.array([[fx, 0.0, width / 2 + r_cam.uniform(-4, 4)],
                  [0.0, fx, height / 2 + r_cam.uniform(-4, 4)], [0.0, 0.0, 1.0]])
    keep = np.sort(r_pick.choice(listed, images, replace=False))
    stops = 0.35 * _smooth(r_photo, listed, 3, 2.5) + r_photo.normal(0, 0.05, listed)
    wb = np.ones((listed, 3))
    for c in (0, 2):
        wb[:, c] = np.exp(0.05 * _smooth(r_photo, listed, 3, 2.5)
                          + r_photo.normal(0, 0.01, listed))
    blurred = r_photo.random(listed) < 1 / 6
    blur_len = r_photo.uniform(12.0, 40.0, listed) * width / 1080
    blur_ang = r_photo.uniform(0, np.pi, listed)
    noisy = poses @ pose_noise(r_pose, listed)
    sim, scale = colmap2nerf_normalise(noisy)
    norm = apply_similarity(sim, scale, noisy)
    true_norm = apply_similarity(sim, scale, poses)
    dist = np.array([DISTORTION[key] for key in ("k1", "k2", "p1", "p2")])
    mx, my, inverse_err = distortion_maps(k, dist, (width, height))
    t_render = 0.0
    frames = []
    for j in range(listed):
        name = f"./images/{j + 1:04d}.jpg"
        entry = {"file_path": name, "sharpness": 0.0,
                 "transform_matrix": (norm[j] @ AXES_FLIP).tolist()}
        if j in keep:
            t1 = time.perf_counter()
            rgb = render_view(scene, k, poses[j], width, height, supersample=1).rgb
            t_render += time.perf_counter() - t1
            lin = (rgb.astype(np.float32) / 255.0) ** 2.2
            lin = lin * np.float32(2.0 ** stops[j]) * wb[j].astype(np.float32)
            if blurred[j]:
                lin = motion_blur(lin, blur_len[j], blur_ang[j])
            srgb = (np.clip(lin, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)
            srgb = cv2.remap(srgb, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
            bgr = np.ascontiguousarray(srgb[:, :, ::-1])
            entry["sharpness"] = float(cv2.Laplacian(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY),
                                                     cv2.CV_64F).var())
            if not cv2.imwrite(str(scene_dir / name), bgr, [cv2.IMWRITE_JPEG_QUALITY,
                                                            JPEG_QUALITY]):
                raise RuntimeError(f"cannot write {scene_dir / name}")
        frames.append(entry)
    angle_x = 2 * math.atan(width / (2 * k[0, 0]))
    angle_y = 2 * math.atan(height / (2 * k[1, 1]))
    transforms = {"camera_angle_x": angle_x, "camera_angle_y": angle_y,
                  "fl_x": k[0, 0], "fl_y": k[1, 1], **DISTORTION,
                  "cx": k[0, 2], "cy": k[1, 2], "w": width, "h": height,
                  "aabb_scale": AABB_SCALE, "frames": frames}
    (scene_dir / "transforms.json").write_text(json.dumps(transforms, indent=2) + "\n")
    truth = {"seed": seed, "listed": listed, "images": images, "width": width,
             "height": height, "kept": keep.tolist(), "stops": stops[keep].tolist(),
             "wb": wb[keep].tolist(), "blurred": np.nonzero(blurred[keep])[0].tolist(),
             "blur_px": blur_len[keep][blurred[keep]].tolist(),
             "units_per_metre": scale, "distortion": DISTORTION,
             "true_c2w": true_norm[keep].tolist(),
             "distortion_inverse_max_px": inverse_err,
             "room_half_m": half.tolist(), "ceiling_m": float(room.hi[1]),
             "camera_distance_m": float(np.linalg.norm(poses[:, :3, 3] - target, axis=1)
                                        .mean()),
             "render_seconds": round(t_render, 1),
             "seconds": round(time.perf_counter() - t0, 1)}
    (out / TRUTH_FILE).write_text(json.dumps(truth, indent=2) + "\n")
    return truth


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


#: The default fit preset as it was before issue 28 (the ``before`` variant): the values of
#: every field issue 28 changed or added.
BEFORE = {"valid_mask": False, "appearance": False, "pose_refine": False, "iterations": 600,
          "samples_per_voxel": 1.5, "cull_transmittance": 1e-3, "occ_threshold": 5e-3}
#: Each part of the recipe, and the preset fields that switch it off.
PARTS = {"mask": {"valid_mask": False}, "appearance": {"appearance": False},
         "pose": {"pose_refine": False},
         # the grid over the inner box alone (no contracted shell: beyond it the direction map)
         "contraction": {"inner_fraction": 1.0}}
#: Options tried on top of the default (``+<name>``), not parts of it.
TRIED = {"aabb": {"far_from_aabb": True}}


#: ``--set KEY=VALUE`` overrides of every variant but ``before`` (to try other settings)
EXTRA: dict = {}


def variant_overrides(name: str) -> dict:
    """``before``, ``default`` or ``no-<part>`` (the default with that part off); the
    ``--set`` overrides come first, the variant's own after them."""
    if name == "before":
        return dict(BEFORE)
    if name == "default":
        return dict(EXTRA)
    if name.startswith("no-") and name[3:] in PARTS:
        return {**EXTRA, **PARTS[name[3:]]}
    if name.startswith("+") and name[1:] in TRIED:
        return {**EXTRA, **TRIED[name[1:]]}
    raise SystemExit(f"unknown variant {name!r}: before, default, no-"
                     + "|no-".join(PARTS) + " or +" + "|+".join(TRIED))


def save_renders(res, clip, folder: Path) -> None:
    """``folder/field.pt`` and ``folder/heldout_<i>.png`` (frame | raw render | 4x |error|) of
    every held-out frame, at the training size."""
    import cv2
    from nerflocbench.nerf.fit import load_views
    from nerflocbench.nerf.render import render_image
    from nerflocbench.nerf.storage import save_field
    folder.mkdir(parents=True, exist_ok=True)
    save_field(res, folder)
    h, w = res.metrics["train_size"]
    images, ks = load_views(clip, w, h)
    for i in res.heldout_indices:
        ren = render_image(res.field, ks[i], clip.cam_to_world[i], h, w)["color"]
        err = np.clip(4 * np.abs(ren - images[i]), 0, 1)
        strip = (np.concatenate([images[i], ren, err], axis=1) * 255 + 0.5).astype(np.uint8)
        cv2.imwrite(str(folder / f"heldout_{i:03d}.png"), strip[:, :, ::-1])


def fit_variant(clip, name: str, seed: int, threads, truth: dict | None = None,
                save: Path | None = None) -> dict:
    """One fit of ``clip`` at the default preset with a variant's overrides, scored under both
    protocols (and raw with the undistortion border, as before issue 28); what it measured.
    ``save``: a folder for the field and held-out renders (:func:`save_renders`)."""
    from nerflocbench.nerf.fit import HELDOUT_PIXELS, evaluate, fit_clip, load_views
    from nerflocbench.nerf.pose_refine import pose_errors
    over = variant_overrides(name)
    load0 = _load()
    res = fit_clip(clip, "default", seed=seed, device="cpu", threads=threads, progress=False,
                   heldout="aligned", **over)
    m = res.metrics
    if save is not None:
        save_renders(res, clip, save / name)
    row = {"variant": name, "raw": m["psnr_heldout_raw"], "aligned": m["psnr_heldout"],
           "train_s": m["train_seconds"], "cpu_s": m["train_cpu_seconds"],
           "iterations": m["iterations"], "load": f"{load0} / {_load()}",
           "samples_per_ray": m["samples_per_ray"],
           "pose_correction_deg": m.get("pose_correction_deg"),
           "frames_raw": m["psnr_heldout_frames_raw"], "frames_aligned": m["psnr_heldout_frames"],
           "heldout": m["heldout_frames"]}
    if "valid_pixel_fraction" in m:    # raw as scored before issue 28: the border included
        h, w = m["train_size"]
        images, ks = load_views(clip, w, h)
        row["raw_with_border"], _ = evaluate(res.field, clip, images, ks, res.heldout_indices,
                                             h, w, pixels=HELDOUT_PIXELS)
    if truth is not None and res.poses is not None:
        true = np.asarray(truth["true_c2w"])[res.train_indices]
        given = np.asarray(clip.cam_to_world)[res.train_indices]
        moved = res.poses.corrected(given)
        row["pose_deg_before"] = float(np.median(pose_errors(given, true)[0]))
        row["pose_deg_after"] = float(np.median(pose_errors(moved, true)[0]))
    return row


def print_table(title: str, rows: list[dict]) -> None:
    print(f"\n{title}")
    head = (f"{'variant':<14} {'raw dB':>7} {'aligned dB':>10} {'raw+border':>10} "
            f"{'train s':>8} {'cpu s':>7} {'its':>5} {'smp/ray':>7}  pose err deg (median)  "
            f"load (1/5/15 min)")
    print(head)
    print("-" * len(head))
    for r in rows:
        border = f"{r['raw_with_border']:.2f}" if "raw_with_border" in r else "-"
        pose = (f"{r['pose_deg_before']:.2f} -> {r['pose_deg_after']:.2f}"
                if "pose_deg_after" in r else "-")
        if "pose_deg_after" not in r and r.get("pose_correction_deg"):
            pose = f"moved {r['pose_correction_deg'][0]:.3f}"     # no truth: how far they moved
        print(f"{r['variant']:<14} {r['raw']:>7.2f} {r['aligned']:>10.2f} {border:>10} "
              f"{r['train_s']:>8.1f} {r['cpu_s']:>7.1f} {r['iterations']:>5} "
              f"{r['samples_per_ray']:>7.1f}  {pose:<21}  {r['load']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("real_capture_out"))
    ap.add_argument("--seed", type=int, default=0, help="scene and fit seed")
    ap.add_argument("--listed", type=int, default=67, help="frames listed in transforms.json")
    ap.add_argument("--images", type=int, default=50, help="of which have an image")
    ap.add_argument("--size", default="1080x1920", help="WIDTHxHEIGHT (portrait)")
    ap.add_argument("--keep", action="store_true", help="reuse OUT/scene when it is there")
    ap.add_argument("--variants", default="before,default," + ",".join(f"no-{k}" for k in PARTS))
    ap.add_argument("--synthetic", type=int, nargs="*", default=None, metavar="SEED",
                    help="also fit 90-frame `nerflocbench synth` clips of these seeds (default "
                         "seed 0 when given bare) with before and default")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads of the fits (default: nerflocbench.threads' default)")
    ap.add_argument("--save", type=Path, default=None,
                    help="write each variant's field and held-out renders to SAVE/<variant>/")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a fit preset field for every variant but before (JSON value), e.g. "
                         "--set iterations=500; repeatable")
    args = ap.parse_args()
    for item in args.set:
        key, _, val = item.partition("=")
        EXTRA[key] = json.loads(val)
    from nerflocbench.threads import resolve_threads
    threads, _ = resolve_threads(args.threads)
    width, height = (int(v) for v in args.size.lower().split("x"))
    out = args.out
    print(f"real_capture: seed {args.seed}, {args.images} images of {args.listed} listed, "
          f"{width}x{height}, threads {threads}, {os.cpu_count()} CPUs, load {_load()}, "
          f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC"
          + (f", --set {json.dumps(EXTRA)}" if EXTRA else ""))
    if not (args.keep and (out / TRUTH_FILE).is_file()):
        if (out / SCENE_DIR).exists():
            shutil.rmtree(out / SCENE_DIR)
        out.mkdir(parents=True, exist_ok=True)
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            pool.submit(make_scene, str(out), args.seed, args.listed, args.images,
                        width, height).result()
    truth = json.loads((out / TRUTH_FILE).read_text())
    print(f"scene {out / SCENE_DIR}: walls {truth['room_half_m'][0]:.1f} / "
          f"{truth['room_half_m'][1]:.1f} m from the objects, cameras "
          f"{truth['camera_distance_m']:.2f} m away; exposure {min(truth['stops']):+.2f} .. "
          f"{max(truth['stops']):+.2f} stops; {len(truth['blurred'])} blurred frames (clip "
          f"indices {truth['blurred']}, {', '.join(f'{b:.0f}' for b in truth['blur_px'])} px); "
          f"{truth['units_per_metre']:.2f} units per metre; rendered in "
          f"{truth['seconds']:.0f} s")

    import warnings
    from nerflocbench.io.nerfstudio import read_nerfstudio
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip = read_nerfstudio(out / SCENE_DIR)
    for w in caught:
        print(f"  reader: {w.message}")
    info = clip.source_info
    print(f"  read: {clip.num_frames} frames of {info['frames_in_file']} listed, camera models "
          f"{info['camera_models']}, aabb_scale {info['aabb_scale']}, bounds from "
          f"{info['bounds_from']}")
    rows = []
    for name in [v for v in args.variants.split(",") if v]:
        rows.append(fit_variant(clip, name, args.seed, threads, truth, save=args.save))
        print(f"  {json.dumps(rows[-1])}", flush=True)
    print_table(f"real-like capture (seed {args.seed}): held-out PSNR at the default preset, "
                f"frames {rows[0]['heldout'] if rows else []} held out", rows)

    if args.synthetic is not None:
        from nerflocbench.io import read_clip
        from nerflocbench.io.synth import generate_clips
        srows = []
        for seed in args.synthetic or [0]:
            folder = out / "synth" / f"synth_{seed:05d}"
            if not (folder / "video.MOV").is_file():
                generate_clips(out / "synth", num_clips=1, seed=seed, num_frames=90,
                               progress=False)
            sclip = read_clip(folder)
            for name in ("before", "default"):
                row = fit_variant(sclip, name, 0, threads)
                row["variant"] = f"{seed}:{name}"
                srows.append(row)
                print(f"  {json.dumps(row)}", flush=True)
        print_table("synthetic 90-frame clips (nerflocbench synth; variant = seed:preset)",
                    srows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
