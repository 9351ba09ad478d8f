"""Synthetic captures: an AR-like camera path through a scene, rendered frames, feature points
and annotations, as an in-memory :class:`~nerflocbench.io.clip.Clip` or Objectron files.

See :mod:`nerflocbench.io.synth` for what a capture holds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from ...atomic import write_text_atomic
from ...errors import NerfLocBenchError
from ...geometry.boxes import corners_from_box
from ...geometry.cameras import corner_visibility, invert_pose, look_at, project
from ...geometry.rotations import rot_y
from ...progress import Progress
from ..clip import Clip, ClipObject, FrameAnnotation, frames_from_arrays
from .noise import smooth_noise as _smooth_noise
from .render import RenderResult, render_view
from .scene import Scene, build_scene

GENERATOR_VERSION = "1"
FPS = 30.0
#: The scene suites: ``easy`` (1-3 distinct objects upright on the floor, one fixed light; the
#: demo's) and ``hard`` (:mod:`~.hard`: 1-6 objects, lying ones, tables and boxes, near walls,
#: coloured lights, exposure drift, partial orbits of 60-360 degrees).
SUITES = ("easy", "hard")


@dataclass
class SyntheticCapture:
    """A synthetic capture with everything used to make it.

    Attributes:
        clip: the in-memory :class:`Clip` (frames held in memory).
        frames: the (H, W, 3) uint8 RGB frames.
        points_per_frame: per frame, (P_i, 3) float64 world feature points, metres.
        point_ids_per_frame: per frame, (P_i,) int64 ids (the same id = the same point).
        scene: the :class:`~nerflocbench.io.synth.scene.Scene` (scene frame + scene_to_world).
        seed: the seed.
        suite: ``"easy"`` or ``"hard"``.
        record: the hard suite's record of the scene (:func:`~.hard.build_hard_scene`), what
            ``synth_info.json`` adds; empty for the easy suite.
    """

    clip: Clip
    frames: list[np.ndarray]
    points_per_frame: list[np.ndarray]
    point_ids_per_frame: list[np.ndarray]
    scene: Scene
    seed: int
    suite: str = "easy"
    record: dict = field(default_factory=dict)


def _f32(x) -> np.ndarray:
    """float64 array holding float32-representable values."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _camera_path(rng: np.random.Generator, scene: Scene, n: int) -> np.ndarray:
    """(n, 4, 4) OpenCV camera -> scene poses of an AR-like partial orbit (metres)."""
    objs = scene.objects
    centres = np.array([o.to_scene(o.box_center) for o in objs])
    tops = np.array([o.box_scale[1] for o in objs])          # object heights, metres
    target = np.array([(centres[:, 0].min() + centres[:, 0].max()) / 2,
                       float(np.mean(centres[:, 1])),
                       (centres[:, 2].min() + centres[:, 2].max()) / 2])
    reach = max(float(np.hypot(*(c[[0, 2]] - target[[0, 2]]))) + o.footprint_radius()
                for c, o in zip(centres, objs))
    r_lo = max(0.8, reach + 0.35)
    r_hi = max(min(2.0, r_lo + 0.4 + reach), r_lo + 0.4)   # small objects: nearer cameras
    ra, rb = np.sort(rng.uniform(r_lo, r_hi, 2))
    rb = min(max(rb, ra + 0.2), r_hi)
    h_lo = max(0.5, float(tops.max()) * 0.6)
    # elevation of the view above the target, 12-45 degrees (a phone held at chest height)
    ea, eb = np.sort(np.deg2rad(rng.uniform(12.0, 45.0, 2)))
    span = np.deg2rad(rng.uniform(90, 220)) * rng.choice([-1.0, 1.0])
    theta0 = rng.uniform(-np.pi, np.pi)
    t = np.linspace(0.0, 1.0, n)
    warp = t + rng.uniform(-0.03, 0.03) * np.sin(2 * np.pi * t)   # uneven but monotone speed
    theta = theta0 + span * warp
    radius = ra + (rb - ra) * (0.5 + 0.5 * _smooth_noise(rng, n))
    elev = ea + (eb - ea) * (0.5 + 0.5 * _smooth_noise(rng, n))
    height = np.clip(target[1] + radius * np.tan(elev), h_lo, 1.5)
    eye = np.stack([target[0] + radius * np.cos(theta), height, target[2] + radius * np.sin(theta)], 1)
    # hand shake: smooth few-mm wobble plus sub-mm per-frame noise
    eye += 0.004 * np.stack([_smooth_noise(rng, n, 4, 8) for _ in range(3)], 1)
    eye += rng.normal(0, 0.0007, size=eye.shape)
    look = target + 0.03 * np.stack([_smooth_noise(rng, n, 3, 3) for _ in range(3)], 1)
    look += rng.normal(0, 0.002, size=look.shape)
    roll = np.deg2rad(2.0) * _smooth_noise(rng, n, 3, 2) + rng.normal(0, np.deg2rad(0.1), n)
    return np.stack([look_at(eye[i], look[i], roll=roll[i]) for i in range(n)])


def _arkit_world(first_pose: np.ndarray) -> np.ndarray:
    """(4, 4) scene -> world: origin at the first camera, -z its horizontal heading, +y up."""
    f = first_pose[:3, 2]
    yaw = np.arctan2(-f[0], -f[2])          # heading of -z rotated by yaw about +y is f
    r = rot_y(-yaw)
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = -r @ first_pose[:3, 3]
    return out


def _intrinsics(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(3, 3) phone-like portrait intrinsics, values on a 1/256 px grid (float32 exact)."""
    q = lambda v: np.round(v * 256.0) / 256.0  # noqa: E731
    fx = q(width * rng.uniform(1.0, 1.1))
    fy = q(fx * (1 + rng.normal(0, 0.0005)))
    cx = q(width / 2 + rng.uniform(-0.012, 0.012) * width)
    cy = q(height / 2 + rng.uniform(-0.012, 0.012) * height)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


class _PointTracker:
    """ARKit-like raw feature points: new points on textured pixels, re-observed while visible."""

    def __init__(self, rng: np.random.Generator, per_frame: int = 256, noise: float = 0.005):
        self.rng = rng
        self.per_frame = per_frame
        self.noise = noise
        self.true = np.zeros((0, 3))      # exact surface points (world)
        self.noisy = np.zeros((0, 3))     # what ARKit reports (fixed error per point)
        self.first_id = int(rng.integers(1 << 40, 1 << 41))

    def observe(self, res: RenderResult, k: np.ndarray, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = res.supersample
        hs, ws = res.depth.shape
        target = int(self.per_frame * self.rng.uniform(0.7, 1.3))
        ids = np.zeros(0, np.int64)
        if len(self.true):
            pc = (self.true - c2w[:3, 3]) @ c2w[:3, :3]
            z = pc[:, 2]
            front = z > 0.05
            uv = np.full((len(z), 2), -1.0)
            uv[front] = (pc[front] @ k.T)[:, :2] / z[front, None] * s
            col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
            inside = front & (col >= 0) & (col < ws) & (row >= 0) & (row < hs)
            cand = np.nonzero(inside)[0]
            dz = res.depth[row[cand], col[cand]]
            vis = cand[np.abs(dz - z[cand]) < 0.01 + 0.01 * z[cand]]
            keep = min(len(vis), int(target * 0.75))
            ids = np.sort(self.rng.choice(vis, size=keep, replace=False)) if keep else ids
        new = target - len(ids)
        if new > 0:
            grey = cv2.cvtColor(res.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
            g = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0)) + np.abs(cv2.Sobel(grey, cv2.CV_32F, 0, 1))
            w = g.ravel() ** 2
            w[w < np.percentile(w, 50)] = 0
            if w.sum() <= 0:
                w = np.ones_like(w)
            draw = self.rng.choice(len(w), size=2 * new, replace=True, p=w / w.sum())
            pix = draw[np.sort(np.unique(draw, return_index=True)[1])][:new]
            rows, cols = np.divmod(pix, res.rgb.shape[1])
            pts = res.world_points(rows * s, cols * s)
            start = len(self.true)
            self.true = np.vstack([self.true, pts])
            self.noisy = np.vstack([self.noisy, pts + self.rng.normal(0, self.noise, pts.shape)])
            ids = np.concatenate([ids, np.arange(start, start + len(pts))])
        return _f32(self.noisy[ids]), ids.astype(np.int64) + self.first_id


def build_synthetic_capture(seed: int, num_frames: int = 90, width: int = 360, height: int = 480,
                            clip_id: str | None = None, supersample: int = 2,
                            categories: list[str] | None = None,
                            progress: Progress | None = None,
                            category_pool: Sequence[str] | None = None,
                            num_objects: int | None = None, suite: str = "easy",
                            targets: Sequence[str] | None = None, min_targets: int = 1
                            ) -> SyntheticCapture:
    """Build and render one synthetic capture (see the module docstring).

    Args:
        seed: the random seed; the same arguments give identical outputs.
        num_frames: N frames at 30 fps.
        width, height: portrait frame size, pixels.
        clip_id: defaults to ``synth_<seed:05d>``.
        supersample: rays per pixel per axis (2 = 2 x 2, 1 = one ray through each pixel centre).
        categories: force the objects' categories (default: random ones; easy: 1-3 distinct,
            hard: 1-6, repeats allowed, and a repeated name here gives several instances).
        category_pool: draw the random categories from these only (default: all nine).
        num_objects: how many objects (default: easy 1-3 at random, capped at the pool's size;
            hard 1-6, drawn from the pool with replacement).
        progress: an open :class:`Progress` to advance once per rendered frame.
        suite: ``"easy"`` (the default; its output never changes) or ``"hard"`` (see
            :mod:`~.hard`).
        targets: hard suite only: the annotated classes (default ``None``: every object, the
            output exactly what it always was). Objects are drawn from the pool as without
            it; those of other classes are rendered as distractors (``scene.distractors``,
            never in ``clip.objects`` nor its annotations; the record lists them with
            ``distractor: true`` and their world ``box``).
        min_targets: with ``targets``: at least this many target objects per scene (1-6;
            the drawn count is raised to it, non-target classes redrawn from ``targets``).

    Raises:
        NerfLocBenchError: an unknown suite, ``targets`` with the easy suite, ``min_targets``
            without ``targets``, or a bad ``targets`` (:func:`~.layout.check_targets`).
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    check_suite_options(suite, targets, min_targets)
    ss = np.random.SeedSequence(int(seed))
    record: dict = {}
    gains = None
    if suite == "easy":
        r_scene, r_cam, r_pts = (np.random.default_rng(s) for s in ss.spawn(3))
        scene = build_scene(r_scene, num_objects=num_objects, categories=categories,
                            category_pool=category_pool)
        poses_scene = _camera_path(r_cam, scene, num_frames)
    else:
        from .hard import build_hard_scene
        r_scene, r_cam, r_pts, r_light = (np.random.default_rng(s) for s in ss.spawn(4))
        scene, poses_scene, record = build_hard_scene(
            r_scene, r_cam, r_light, num_frames, num_objects=num_objects,
            categories=categories, category_pool=category_pool, targets=targets,
            min_targets=min_targets)
        gains = scene.lighting.gains
    scene.scene_to_world = _arkit_world(poses_scene[0])
    t = scene.scene_to_world
    if scene.lighting is not None:
        record["lights"] = scene.lighting.to_json(t)     # in the clip's world frame
    c2w = _f32(t @ poses_scene)
    c2w[:, 3] = [0.0, 0.0, 0.0, 1.0]
    k = _intrinsics(r_cam, width, height)
    ks = np.repeat(k[None], num_frames, axis=0)
    t0 = float(np.round(r_cam.uniform(50.0, 5000.0), 3))
    timestamps = t0 + np.arange(num_frames) / FPS

    objects = []
    for i, obj in enumerate(scene.objects):
        rot = t[:3, :3] @ obj.rotation
        trans = t[:3, :3] @ obj.to_scene(obj.box_center) + t[:3, 3]
        objects.append(ClipObject(object_id=i + 1, category=obj.category, rotation=_f32(rot),
                                  translation=_f32(trans), scale=_f32(obj.box_scale)))
    kp_world = [corners_from_box(o.rotation, o.translation, o.scale) for o in objects]
    if scene.distractors:       # their boxes, for reports of false positives on them
        rec = [o for o in record["objects"] if o.get("distractor")]
        for entry, obj in zip(rec, scene.distractors):
            entry["box"] = _world_box(obj, t)

    tracker = _PointTracker(r_pts)
    frames, annotations, ppf, pids = [], [], [], []
    for i in range(num_frames):
        res = render_view(scene, k, c2w[i], width, height, supersample=supersample,
                          gain=1.0 if gains is None else float(gains[i]))
        frames.append(res.rgb)
        pts, ids = tracker.observe(res, k, c2w[i])
        ppf.append(pts)
        pids.append(ids)
        w2c = invert_pose(c2w[i])
        anns = {}
        for o, kw in zip(objects, kp_world):
            kc = _f32(kw @ w2c[:3, :3].T + w2c[:3, 3])
            k2 = project(kc, k)
            vis = float(corner_visibility(kc, k, height, width))
            anns[o.object_id] = FrameAnnotation(keypoints_2d=k2, keypoints_3d=kc, visibility=vis)
        annotations.append(anns)
        if progress is not None:
            progress.advance()

    all_ids = np.concatenate(pids) if pids else np.zeros(0, np.int64)
    all_pts = np.concatenate(ppf) if ppf else np.zeros((0, 3))
    _, first = np.unique(all_ids, return_index=True)
    plane = _f32(t)[None]            # the floor plane (scene y = 0) at the scene origin, y = normal
    clip = Clip(clip_id=clip_id or f"synth_{int(seed):05d}", width=width, height=height,
                intrinsics=ks, cam_to_world=c2w, timestamps=timestamps, objects=objects,
                annotations=annotations, points_world=all_pts[np.sort(first)],
                plane_transforms=plane, source_format="memory",
                frame_reader=frames_from_arrays(frames))
    return SyntheticCapture(clip, frames, ppf, pids, scene, int(seed), suite, record)


def _world_box(obj, scene_to_world: np.ndarray) -> dict:
    """A solid's tight box in the world as JSON: ``rotation`` (3, 3) object -> world rows,
    ``translation`` (3,) m, ``scale`` (3,) m (the Objectron box, as :class:`ClipObject`)."""
    t = scene_to_world
    rot = _f32(t[:3, :3] @ obj.rotation)
    trans = _f32(t[:3, :3] @ obj.to_scene(obj.box_center) + t[:3, 3])
    return {"rotation": [[round(float(v), 6) for v in row] for row in rot],
            "translation": [round(float(v), 6) for v in trans],
            "scale": [round(float(v), 6) for v in _f32(obj.box_scale)]}


def check_suite_options(suite: str, targets: Sequence[str] | None = None,
                        min_targets: int = 1) -> None:
    """One-line NerfLocBenchError for an unknown ``suite``, ``targets`` with the easy suite
    (it annotates every object and its output is frozen) or ``min_targets`` other than 1
    without ``targets`` (every object is then a target)."""
    if suite not in SUITES:
        raise NerfLocBenchError(f"unknown suite {suite!r}; choose from {', '.join(SUITES)}")
    if targets is not None and suite == "easy":
        raise NerfLocBenchError("targets (annotated classes, the rest distractors) needs the "
                                "hard suite: the easy suite annotates every object")
    if targets is None and int(min_targets) != 1:
        raise NerfLocBenchError(f"min_targets {min_targets} needs targets (without them "
                                f"every object is annotated)")


def make_synthetic_capture(seed: int, num_frames: int = 90, width: int = 360, height: int = 480,
                           clip_id: str | None = None
                           ) -> tuple[Clip, list[np.ndarray], list[np.ndarray]]:
    """(clip, points_per_frame, point_ids_per_frame) of one synthetic capture.

    ``points_per_frame[i]`` is (P_i, 3) float64 world metres, ``point_ids_per_frame[i]`` (P_i,)
    int64; the clip's ``points_world`` is their union (unique ids, first observation order).
    """
    cap = build_synthetic_capture(seed, num_frames, width, height, clip_id)
    return cap.clip, cap.points_per_frame, cap.point_ids_per_frame


def make_synthetic_clip(seed: int, num_frames: int = 90, width: int = 360, height: int = 480,
                        clip_id: str | None = None) -> Clip:
    """An in-memory synthetic :class:`Clip`, deterministic per seed (see the module docstring).

    Frames: (height, width, 3) uint8 RGB portrait; intrinsics (N, 3, 3) pixels; cam_to_world
    (N, 4, 4) OpenCV camera -> ARKit-like world (+y up, metres); timestamps (N,) s at 30 fps;
    1-3 objects with tight boxes; per-frame annotations of every object; ``points_world``
    (P, 3) metres; one ground plane anchor in ``plane_transforms`` (1, 4, 4).
    """
    return make_synthetic_capture(seed, num_frames, width, height, clip_id)[0]


def generate_clips(out_dir, num_clips: int = 1, seed: int = 0, num_frames: int = 90,
                   width: int = 360, height: int = 480, progress: bool = True,
                   category_pool: Sequence[str] | None = None,
                   num_objects: int | None = None, suite: str = "easy",
                   targets: Sequence[str] | None = None, min_targets: int = 1) -> list[Path]:
    """Write ``num_clips`` synthetic clips in the Objectron format; clip i uses ``seed + i``.

    ``category_pool`` restricts the objects' random categories (default: all nine);
    ``num_objects`` fixes how many each clip holds (easy: distinct ones, default 1-3 at
    random, e.g. every class of a pool of three in every clip: classes balanced; hard: drawn
    with replacement, default 1-6). ``suite``: ``"easy"`` (the default, byte for byte what it
    always wrote) or ``"hard"``, whose ``synth_info.json`` adds ``"suite": "hard"`` and the
    scene's record (per object its class, pose, support and support height; the furniture,
    room, lights with the exposure gains, and the orbit's arc: see
    :func:`~.hard.build_hard_scene`); :func:`~.info.read_synth_info` reads either suite's.
    ``targets`` (hard suite only; default ``None``: every object annotated, the files what
    they always were): only objects of these classes go to annotation.pbdata (and
    ``categories``); the others are rendered distractors, recorded in ``objects`` with
    ``distractor: true`` and their world ``box``; ``synth_info.json`` adds ``targets`` and
    ``min_targets`` (every clip holds at least that many target objects).

    Each goes to ``out_dir/synth_<seed+i:05d>/`` (video.MOV, geometry.pbdata,
    annotation.pbdata, plus ``synth_info.json``); the clip id is the folder name.
    Returns the folders.
    """
    from ..objectron import write_objectron_clip

    check_suite_options(suite, targets, min_targets)
    if targets is not None:
        from .layout import check_targets
        try:
            targets = check_targets(targets, category_pool, min_targets, num_objects)
        except ValueError as exc:
            raise NerfLocBenchError(str(exc)) from None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    with Progress("synth", total=num_clips * num_frames, enabled=progress) as bar:
        for i in range(num_clips):
            s = int(seed) + i
            name = f"synth_{s:05d}"
            cap = build_synthetic_capture(s, num_frames, width, height, clip_id=name, progress=bar,
                                          category_pool=category_pool, num_objects=num_objects,
                                          suite=suite, targets=targets,
                                          min_targets=min_targets)
            folder = out_dir / name
            folder.mkdir(parents=True, exist_ok=True)
            write_objectron_clip(folder, cap.clip, frames=cap.frames, fps=FPS,
                                 points_per_frame=cap.points_per_frame,
                                 point_ids_per_frame=cap.point_ids_per_frame)
            info = {"seed": s, "generator": "nerflocbench.io.synth",
                    "generator_version": GENERATOR_VERSION, "num_frames": num_frames,
                    "width": width, "height": height,
                    "category_pool": None if category_pool is None else list(category_pool),
                    "num_objects": num_objects,
                    "categories": [o.category for o in cap.clip.objects]}
            if targets is not None:
                info = {**info, "targets": list(targets), "min_targets": int(min_targets)}
            if suite != "easy":     # the easy suite's record stays exactly what it was
                info = {**info, "suite": suite, **cap.record}
            write_text_atomic(folder / "synth_info.json", json.dumps(info, indent=2) + "\n")
            paths.append(folder)
            bar.advance(0, info=name)
    return paths
