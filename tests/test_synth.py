"""Tests of the procedural synthetic captures (nerflocbench.io.synth)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerflocbench.io.synth import (CATEGORIES, build_synthetic_capture, make_synthetic_capture,
                                   make_synthetic_clip)
from nerflocbench.io.synth.render import render_view

W, H, N = 90, 120, 12
UNIT = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) - 0.5

#: plausible full box extents (sorted, metres) per category: (min, max) of each sorted extent
SIZE_RANGES = {
    "bike": ((0.3, 0.8), (0.7, 1.3), (1.3, 2.0)),
    "book": ((0.01, 0.07), (0.1, 0.25), (0.15, 0.3)),
    "bottle": ((0.05, 0.1), (0.05, 0.1), (0.18, 0.4)),
    "camera": ((0.03, 0.14), (0.06, 0.14), (0.09, 0.16)),
    "cereal_box": ((0.04, 0.1), (0.15, 0.32), (0.2, 0.4)),
    "chair": ((0.35, 0.6), (0.4, 0.7), (0.7, 1.1)),
    "cup": ((0.06, 0.13), (0.06, 0.13), (0.07, 0.16)),
    "laptop": ((0.12, 0.32), (0.25, 0.42), (0.25, 0.45)),
    "shoe": ((0.07, 0.16), (0.07, 0.16), (0.22, 0.33)),
}


@pytest.fixture(scope="module")
def caps():
    """A few small captures covering every category."""
    out = [build_synthetic_capture(s, N, W, H) for s in range(4)]
    out += [build_synthetic_capture(100, N, W, H, categories=list(CATEGORIES[:3])),
            build_synthetic_capture(101, N, W, H, categories=list(CATEGORIES[3:6])),
            build_synthetic_capture(102, N, W, H, categories=list(CATEGORIES[6:]))]
    return out


def _world_keypoints(obj) -> np.ndarray:
    """(9, 3) world keypoints of a ClipObject, computed here independently."""
    pts = np.vstack([np.zeros(3), UNIT]) * obj.scale
    return pts @ obj.rotation.T + obj.translation


def _surface_extremes(prim) -> np.ndarray:
    """(M, 3) points on a primitive's surface (object frame) that include its extreme points."""
    kind, p = prim.kind, np.asarray(prim.params, float)
    if kind == "box":
        local = UNIT * 2 * p
    elif kind == "tube":
        a = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
        ring = np.stack([p[0] * np.cos(a), np.zeros_like(a), p[0] * np.sin(a)], 1)
        local = np.vstack([ring + [0, p[2], 0], ring - [0, p[2], 0]])
    else:
        th, ph = np.meshgrid(np.linspace(0, np.pi, 241), np.linspace(0, 2 * np.pi, 480), indexing="ij")
        local = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3) * p
    return local @ prim.rotation.T + prim.center


# ------------------------------------------------------------------------- determinism
def test_same_seed_identical_different_seed_differs():
    a = build_synthetic_capture(7, N, W, H)
    b = build_synthetic_capture(7, N, W, H)
    c = build_synthetic_capture(8, N, W, H)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(a.clip.cam_to_world, b.clip.cam_to_world)
    np.testing.assert_array_equal(a.clip.intrinsics, b.clip.intrinsics)
    assert [o.category for o in a.clip.objects] == [o.category for o in b.clip.objects]
    for oa, ob in zip(a.clip.objects, b.clip.objects):
        np.testing.assert_array_equal(oa.translation, ob.translation)
        np.testing.assert_array_equal(oa.scale, ob.scale)
    for pa, pb, ia, ib in zip(a.points_per_frame, b.points_per_frame, a.point_ids_per_frame,
                              b.point_ids_per_frame):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(ia, ib)
    assert not np.array_equal(a.frames[0], c.frames[0])
    assert not np.allclose(a.clip.cam_to_world, c.clip.cam_to_world)


def test_make_synthetic_clip_api():
    clip = make_synthetic_clip(3, num_frames=5, width=W, height=H)
    assert clip.num_frames == 5 and clip.width == W and clip.height == H
    assert clip.clip_id == "synth_00003"
    assert clip.frame(4).shape == (H, W, 3) and clip.frame(4).dtype == np.uint8
    assert len(list(clip.iter_frames())) == 5
    clip2, ppf, pids = make_synthetic_capture(3, num_frames=5, width=W, height=H, clip_id="x")
    assert clip2.clip_id == "x"
    np.testing.assert_array_equal(clip2.frame(2), clip.frame(2))
    assert len(ppf) == len(pids) == 5
    for p, i in zip(ppf, pids):
        assert p.ndim == 2 and p.shape[1] == 3 and i.shape == (len(p),) and i.dtype == np.int64
    assert clip.plane_transforms.shape == (1, 4, 4)
    assert len(clip.annotations) == 5


# ------------------------------------------------------------------------------- boxes
def test_boxes_tight_around_primitives(caps):
    for cap in caps:
        t = cap.scene.scene_to_world
        for so, co in zip(cap.scene.objects, cap.clip.objects):
            assert so.category == co.category
            pts = np.vstack([_surface_extremes(p) for p in so.primitives])
            world = so.to_scene(pts) @ t[:3, :3].T + t[:3, 3]
            local = (world - co.translation) @ co.rotation      # box frame
            half = co.scale / 2
            assert np.all(np.abs(local) <= half + 1e-5), (co.category, np.abs(local).max(0) - half)
            assert np.all(local.max(0) >= half - 1e-3), co.category
            assert np.all(local.min(0) <= -half + 1e-3), co.category


def test_box_pose_conventions(caps):
    for cap in caps:
        ground_y = cap.clip.plane_transforms[0][1, 3]
        for co in cap.clip.objects:
            r = co.rotation
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
            # yaw only: the object's y axis is world +y
            np.testing.assert_allclose(r[:, 1], [0, 1, 0], atol=1e-6)
            # resting on the ground plane
            assert co.translation[1] - co.scale[1] / 2 == pytest.approx(ground_y, abs=1e-5)
        # plane anchor: normal (its y axis) = world up
        np.testing.assert_allclose(cap.clip.plane_transforms[0][:3, 1], [0, 1, 0], atol=1e-6)


def test_categories_and_sizes(caps):
    from nerflocbench.io import OBJECTRON_CLASSES

    assert set(CATEGORIES) == set(OBJECTRON_CLASSES)
    seen = set()
    for cap in caps:
        cats = [o.category for o in cap.clip.objects]
        assert 1 <= len(cats) <= 3 and len(set(cats)) == len(cats)
        for co in cap.clip.objects:
            assert co.category in CATEGORIES
            seen.add(co.category)
            ext = np.sort(co.scale)
            for e, (lo, hi) in zip(ext, SIZE_RANGES[co.category]):
                assert lo <= e <= hi, (co.category, ext)
    assert seen == set(CATEGORIES)


def test_objects_do_not_overlap(caps):
    for cap in caps:
        objs = cap.scene.objects
        for i in range(len(objs)):
            for j in range(i + 1, len(objs)):
                a, b = objs[i], objs[j]
                d = np.hypot(*(a.position - b.position)[[0, 2]])
                assert d > a.footprint_radius() + b.footprint_radius()


# -------------------------------------------------------------------- cameras and keys
def test_cameras_intrinsics_timestamps(caps):
    for cap in caps:
        clip = cap.clip
        k = clip.intrinsics
        assert k.shape == (N, 3, 3)
        assert np.all((k[:, 0, 0] > 0.95 * W) & (k[:, 0, 0] < 1.15 * W))
        np.testing.assert_allclose(k[:, 1, 1], k[:, 0, 0], rtol=0.01)
        off = np.abs(k[:, :2, 2] - [W / 2, H / 2])
        assert np.all(off < 0.02 * np.array([W, H]))
        assert np.any(off > 0)  # not exactly centred, as real captures
        np.testing.assert_allclose(np.diff(clip.timestamps), 1 / 30, atol=1e-9)
        for arr in (clip.intrinsics, clip.cam_to_world):
            np.testing.assert_array_equal(arr, arr.astype(np.float32).astype(np.float64))
        rot = clip.cam_to_world[:, :3, :3]
        np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape),
                                   atol=1e-6)
        # ARKit-like world: origin at the first camera, level heading
        np.testing.assert_allclose(clip.cam_to_world[0, :3, 3], 0, atol=1e-6)
        fwd = clip.cam_to_world[0, :3, 2]
        assert abs(fwd[0]) < 1e-6 and fwd[2] < 0
        ground_y = clip.plane_transforms[0][1, 3]
        centres = clip.cam_to_world[:, :3, 3]
        height = centres[:, 1] - ground_y
        assert np.all((height > 0.45) & (height < 1.6)), height
        target = np.mean([o.translation for o in clip.objects], axis=0)
        dist = np.hypot(*(centres - target)[:, [0, 2]].T)
        assert np.all((dist > 0.5) & (dist < 3.0))
        # the path is smooth: steps change slowly (hand shake is a few mm)
        step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        assert np.abs(np.diff(step)).max() < 0.2 * step.mean() + 0.01, step


def test_keypoints_consistent(caps):
    for cap in caps:
        clip = cap.clip
        for i in range(clip.num_frames):
            w2c = np.linalg.inv(clip.cam_to_world[i])
            kk = clip.intrinsics[i]
            for co in clip.objects:
                ann = clip.annotations[i][co.object_id]
                np.testing.assert_allclose(co.keypoints_world(), _world_keypoints(co), atol=1e-12)
                kc = _world_keypoints(co) @ w2c[:3, :3].T + w2c[:3, 3]
                np.testing.assert_allclose(ann.keypoints_3d, kc, atol=1e-5)
                uv = ann.keypoints_3d @ kk.T
                uv = uv[:, :2] / uv[:, 2:]
                np.testing.assert_allclose(ann.keypoints_2d, uv, atol=1e-6)
                inside = ((kc[1:, 2] > 0) & (uv[1:, 0] >= 0) & (uv[1:, 0] <= W)
                          & (uv[1:, 1] >= 0) & (uv[1:, 1] <= H))
                assert ann.visibility == pytest.approx(inside.mean())
    # the objects are mostly in view over the clips
    vis = [a.visibility for cap in caps for fr in cap.clip.annotations for a in fr.values()]
    assert np.mean(vis) > 0.6


# --------------------------------------------------------------------------- rendering
def test_rendered_object_pixels_lie_in_their_boxes(caps):
    hits = {}
    for cap in caps:
        clip = cap.clip
        for i in range(0, clip.num_frames, 3):
            res = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H, supersample=1)
            w2c = np.linalg.inv(clip.cam_to_world[i])
            for oi, co in enumerate(clip.objects):
                rows, cols = np.nonzero(res.object_index == oi)
                hits[(cap.seed, oi)] = hits.get((cap.seed, oi), 0) + len(rows)
                if not len(rows):
                    continue
                pw = res.world_points(rows, cols)
                local = (pw - co.translation) @ co.rotation
                assert np.all(np.abs(local) <= co.scale / 2 + 1e-3), co.category
                ann = clip.annotations[i][co.object_id]
                if np.all(ann.keypoints_3d[:, 2] > 0):
                    uv = ann.keypoints_2d
                    assert np.all(cols + 0.5 >= uv[:, 0].min() - 1e-6)
                    assert np.all(cols + 0.5 <= uv[:, 0].max() + 1e-6)
                    assert np.all(rows + 0.5 >= uv[:, 1].min() - 1e-6)
                    assert np.all(rows + 0.5 <= uv[:, 1].max() + 1e-6)
            # room pixels: the floor is at the plane anchor's height, all inside the room
            room = res.object_index < 0
            rr, cc = np.nonzero(room)
            pw = res.world_points(rr, cc)
            ground = clip.plane_transforms[0][1, 3]
            assert np.all(pw[:, 1] >= ground - 1e-3)
            assert np.mean(room) > 0.5      # mostly floor and walls, as a real capture
    assert all(v > 0 for v in hits.values()), hits


def test_box_centre_pixel_hits_solid_object():
    cap = build_synthetic_capture(11, 8, W, H, categories=["cereal_box"])
    clip = cap.clip
    checked = 0
    for i in range(clip.num_frames):
        res = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H, supersample=1)
        u, v = clip.annotations[i][1].keypoints_2d[0]
        if 0 <= u < W and 0 <= v < H:
            assert res.object_index[int(v), int(u)] == 0
            checked += 1
    assert checked > 0


def test_frames_textured_and_antialiased(caps):
    import cv2
    for cap in caps[:3]:
        f = cap.frames[0]
        assert f.shape == (H, W, 3) and f.dtype == np.uint8
        grey = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(float)
        assert cv2.Laplacian(grey, cv2.CV_64F).std() > 3      # real texture detail
        assert len(np.unique(f.reshape(-1, 3), axis=0)) > 200  # not flat colours


def test_rendered_frame_matches_supersampled_render(caps):
    cap = caps[0]
    res = render_view(cap.scene, cap.clip.intrinsics[2], cap.clip.cam_to_world[2], W, H, supersample=2)
    np.testing.assert_array_equal(res.rgb, cap.frames[2])
    assert res.depth.shape == (2 * H, 2 * W)


# ------------------------------------------------------------------------------ points
def test_feature_points(caps):
    for cap in caps:
        clip = cap.clip
        seen = {}
        for i, (p, ids) in enumerate(zip(cap.points_per_frame, cap.point_ids_per_frame)):
            assert 50 <= len(p) <= 500
            assert len(np.unique(ids)) == len(ids)
            for pid, x in zip(ids, p):
                if pid in seen:
                    np.testing.assert_array_equal(seen[pid], x)   # one id, one point
                seen[pid] = x
            # visible in that frame: in front of the camera and inside the image
            w2c = np.linalg.inv(clip.cam_to_world[i])
            pc = p @ w2c[:3, :3].T + w2c[:3, 3]
            assert np.all(pc[:, 2] > 0)
            uv = pc @ clip.intrinsics[i].T
            uv = uv[:, :2] / uv[:, 2:]
            assert np.all((uv > -5) & (uv < [W + 5, H + 5]))
        assert len(clip.points_world) == len(seen)
        # tracked: points are re-observed in later frames
        assert sum(len(x) for x in cap.point_ids_per_frame) > 1.5 * len(seen)
        # near the floor or the objects/room (noise ~5 mm)
        ground = clip.plane_transforms[0][1, 3]
        assert np.all(clip.points_world[:, 1] > ground - 0.05)


# ------------------------------------------------------------------ files and the CLI
def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return 99.0 if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def test_round_trip_through_objectron_files(tmp_path):
    from nerflocbench.io import read_clip
    from nerflocbench.io.synth import generate_clips

    paths = generate_clips(tmp_path, num_clips=1, seed=5, num_frames=8, width=W, height=H,
                           progress=False)
    assert [p.name for p in paths] == ["synth_00005"]
    info = json.loads((paths[0] / "synth_info.json").read_text())
    cap = build_synthetic_capture(5, 8, W, H, clip_id="synth_00005")
    mem = cap.clip
    assert info["seed"] == 5 and info["categories"] == [o.category for o in mem.objects]
    got = read_clip(paths[0])
    assert got.clip_id == "synth_00005"
    assert (got.width, got.height, got.num_frames) == (W, H, 8)
    np.testing.assert_array_equal(got.intrinsics, mem.intrinsics)
    np.testing.assert_array_equal(got.cam_to_world, mem.cam_to_world)
    np.testing.assert_array_equal(got.timestamps, mem.timestamps)
    assert [(o.object_id, o.category) for o in got.objects] == \
        [(o.object_id, o.category) for o in mem.objects]
    for a, b in zip(got.objects, mem.objects):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-6)
        np.testing.assert_array_equal(a.translation, b.translation)
        np.testing.assert_array_equal(a.scale, b.scale)
    for i in range(8):
        assert set(got.annotations[i]) == set(mem.annotations[i])
        for oid, ann in mem.annotations[i].items():
            g = got.annotations[i][oid]
            np.testing.assert_allclose(g.keypoints_3d, ann.keypoints_3d, atol=2e-6)
            np.testing.assert_allclose(g.keypoints_2d, ann.keypoints_2d, atol=1e-3)
            assert g.visibility == pytest.approx(ann.visibility, abs=1e-6)
    np.testing.assert_array_equal(got.points_world, mem.points_world)
    np.testing.assert_allclose(got.plane_transforms, mem.plane_transforms, atol=1e-7)
    for i, f in enumerate(got.iter_frames()):
        assert f.shape == (H, W, 3)
        assert _psnr(f, cap.frames[i]) > 35


def test_cli_synth(tmp_path):
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.io import read_clip

    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["synth", str(out), "--clips", "2", "--seed", "3",
                                    "--frames", "6", "--size", "90x120"])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in out.iterdir())
    assert names == ["synth_00003", "synth_00004"]
    assert str(out / "synth_00003") in res.output
    for name, seed in zip(names, (3, 4)):
        clip = read_clip(out / name, video=False)
        assert clip.num_frames == 6 and (clip.width, clip.height) == (90, 120)
        mem = make_synthetic_clip(seed, 6, 90, 120)
        np.testing.assert_array_equal(clip.cam_to_world, mem.cam_to_world)


def test_category_pool_restricts_and_default_is_unchanged(tmp_path):
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.io.synth import CATEGORIES, build_synthetic_capture
    from nerflocbench.io.synth.scene import build_scene

    pool = ["cup", "laptop"]
    seen = set()
    for seed in range(12):
        scene = build_scene(np.random.default_rng(seed), category_pool=pool)
        cats = [o.category for o in scene.objects]
        assert 1 <= len(cats) <= 2 and len(set(cats)) == len(cats) and set(cats) <= set(pool)
        seen |= set(cats)
    assert seen == set(pool)
    # passing the full pool draws exactly what the default draws (existing clips unchanged)
    for seed in range(5):
        a = build_scene(np.random.default_rng(seed))
        b = build_scene(np.random.default_rng(seed), category_pool=list(CATEGORIES))
        assert [o.category for o in a.objects] == [o.category for o in b.objects]
    with pytest.raises(ValueError, match="unknown categories"):
        build_scene(np.random.default_rng(0), category_pool=["cup", "sofa"])
    cap = build_synthetic_capture(2, 3, 45, 60, category_pool=["shoe"])
    assert [o.category for o in cap.clip.objects] == ["shoe"]
    out = tmp_path / "pool"
    res = CliRunner().invoke(main, ["synth", str(out), "--clips", "1", "--frames", "3",
                                    "--size", "45x60", "--categories", "bottle"])
    assert res.exit_code == 0, res.output
    info = json.loads((out / "synth_00000" / "synth_info.json").read_text())
    assert info["categories"] == ["bottle"] and info["category_pool"] == ["bottle"]
    res = CliRunner().invoke(main, ["synth", str(out), "--categories", "cup,sofa"])
    assert res.exit_code == 2 and "sofa" in res.output
    res = CliRunner().invoke(main, ["synth", str(out), "--categories", ",,"])
    assert res.exit_code == 2 and "empty" in res.output


# ----------------------------------------------------------- ray casting, independently
def _inside(prim, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(M,) bool: primitive-local points (M, 3) inside the solid grown by ``margin`` metres
    (shrunk when negative); written independently of the renderer."""
    q = np.asarray(prim.params, float)
    if prim.kind == "box":
        return np.all(np.abs(p) <= q + margin, axis=1)
    if prim.kind == "tube":
        rho = np.hypot(p[:, 0], p[:, 2])
        return (rho <= q[0] + margin) & (rho >= q[1] - margin) & (np.abs(p[:, 1]) <= q[2] + margin)
    return np.linalg.norm(p / (q + margin), axis=1) <= 1


@pytest.mark.parametrize("kind,params", [("box", (0.3, 0.1, 0.2)), ("tube", (0.3, 0.0, 0.1)),
                                         ("tube", (0.3, 0.2, 0.15)), ("ellipsoid", (0.3, 0.1, 0.2))])
def test_intersections_are_first_surface_hits(kind, params):
    from nerflocbench.io.synth.primitives import Primitive
    from nerflocbench.io.synth.raycast import intersect_local
    from nerflocbench.io.synth.textures import Texture

    prim = Primitive(kind, np.eye(3), np.zeros(3), np.array(params, float),
                     Texture(np.ones((1, 3)), np.ones(3)))
    rng = np.random.default_rng(0)
    n_hit = 0
    for _ in range(40):
        o = rng.normal(size=3)
        o *= rng.uniform(0.6, 1.5) / np.linalg.norm(o)
        target = rng.uniform(-0.35, 0.35, size=(400, 3))
        d = target - o
        d *= rng.uniform(0.5, 2.0, size=(len(d), 1))          # not unit: t scales with it
        t = intersect_local(prim, o.astype(np.float32), d.astype(np.float32)).astype(float)
        hit = t < 1e29
        n_hit += hit.sum()
        samples = np.linspace(0, 1, 300)[:-1]
        for ti, di, h in zip(t, d, hit):
            span = ti if h else 4.0
            before = o + (samples * span)[:, None] * di
            assert not _inside(prim, before, -1e-5).any(), (kind, h)     # nothing earlier
            if h:
                assert _inside(prim, (o + ti * di)[None], 1e-5)[0]       # the hit is on the solid
    assert n_hit > 1000


def test_visibility_counts_only_corners_in_front_and_inside():
    from nerflocbench.geometry.cameras import corner_visibility

    k = np.array([[128.0, 0.0, W / 2], [0.0, 128.0, H / 2], [0.0, 0.0, 1.0]])  # exact in binary
    kc = np.zeros((9, 3))
    kc[:, 2] = 1.0                                    # every keypoint at the principal point
    assert corner_visibility(kc, k, H, W) == 1.0
    kc[1] = [0.0, 0.0, -1.0]              # behind the camera, even if it "projects" inside
    kc[2, 0] = (W / 2 + 1) / 128          # u = W + 1: right of the image
    kc[3, 1] = -(H / 2 + 0.5) / 128       # v = -0.5: above the image
    kc[4, 0] = (W / 2) / 128              # u = W: on the border, inside
    assert corner_visibility(kc, k, H, W) == pytest.approx(5 / 8)
    assert corner_visibility(kc[1:], k, H, W) == pytest.approx(5 / 8)   # 8 corners alone
    # the synthetic annotations use this rule
    cap = build_synthetic_capture(5, num_frames=2, width=40, height=52, supersample=1)
    for i, anns in enumerate(cap.clip.annotations):
        for ann in anns.values():
            assert ann.visibility == corner_visibility(ann.keypoints_3d, cap.clip.intrinsics[i],
                                                       52, 40)


def test_feature_points_lie_on_visible_surfaces(caps):
    for cap in caps[:4]:
        clip = cap.clip
        close = total = 0
        for i in range(0, clip.num_frames, 4):
            res = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H, supersample=1)
            w2c = np.linalg.inv(clip.cam_to_world[i])
            pc = cap.points_per_frame[i] @ w2c[:3, :3].T + w2c[:3, 3]
            uv = pc @ clip.intrinsics[i].T
            uv = uv[:, :2] / uv[:, 2:]
            c = np.clip(uv[:, 0].astype(int), 0, W - 1)
            r = np.clip(uv[:, 1].astype(int), 0, H - 1)
            err = np.abs(res.depth[r, c] - pc[:, 2])
            close += (err < 0.03 + 0.02 * pc[:, 2]).sum()
            total += len(pc)
        assert close > 0.9 * total, close / total


# ------------------------------------------------------------ the easy suite is frozen
#: sha256 of every file (and of the raw in-memory frames) of small easy clips, recorded before
#: the hard suite was added (issue 26): the easy suite's output must never change, so that the
#: demo's clips, shards and leaderboard stay the same (the last case names the suite, the others
#: take the default). (video.MOV's bytes depend on the OpenCV/FFmpeg build as well; the frames'
#: digest does not.)
EASY_GOLDEN = [
    (dict(seed=3, num_frames=6, width=90, height=120), {
        "annotation.pbdata": "7ba213e5305288d20f92f6d5014d022d1400a1644684bcbea5d6123c657173e7",
        "geometry.pbdata": "5bf2e174e52fbbdc65edc521c59173edbcabddf1e58f0556c9f88e13ee3932ea",
        "synth_info.json": "20766c6ee978fdbd654ac82f8c0d9d3a8eb18135b366a2df654efce20534ba17",
        "video.MOV": "b7570d19626ffad124a88fff873d7bcdd7bd53d318348e3e8461e44dc52e40be",
        "frames": "14995edf2284052568334a5ed3af3fb0d5fc2d14a24cda120130bb92a2bb583d"}),
    (dict(seed=0, num_frames=4, width=90, height=120,
          category_pool=("cereal_box", "cup", "laptop"), num_objects=3), {
        "annotation.pbdata": "797820d361fc69eef79b3dc5aed2ecc48476acc69aa0e2af8b11491126d49b03",
        "geometry.pbdata": "509c8d87c5a568c0cc277636e98e38a236f49d5b0b705caef0427aaba1e3a78c",
        "synth_info.json": "1609d04368492aeb7661db790a74ece68b8f8ca8624dceccd661f78ea375dc71",
        "video.MOV": "49007e03934bab3c9375b758d3f16a3c0b083f4993505f736ba43df39c5fcf86",
        "frames": "f61a8474f87a8abc1f28f55dfe5939a3ae630a51060d57072966bb90931e4f53"}),
    (dict(seed=21, num_frames=3, width=45, height=60, num_objects=2, suite="easy"), {
        "annotation.pbdata": "41d1827aa36fe7ac47bfa9e6835a487b4788910e00d2349c83098eea8a9d4227",
        "geometry.pbdata": "2c07d8f6790e20bb2ee7a6819b0d2265390873f3e2429874fe2f6b212704b563",
        "synth_info.json": "dc7c9dba1be12a284618cd0a2d30b075bf4478559a0cb062e4faa635fc884085",
        "video.MOV": "830eadcecd74cfab16c4b7c587dd87ba46adcca602b5792204e6b2f3258203d2",
        "frames": "b6aacb674106a95415a0276698798f3432e89945b0beae6141bc1f598e0b59e5"}),
]


@pytest.mark.parametrize("kwargs,digests", EASY_GOLDEN)
def test_easy_suite_output_is_byte_identical(tmp_path, kwargs, digests):
    import hashlib

    from nerflocbench.io.synth import generate_clips

    folder = generate_clips(tmp_path, num_clips=1, progress=False, **kwargs)[0]
    got = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in folder.iterdir()}
    kw = dict(kwargs)
    cap = build_synthetic_capture(kw.pop("seed"), kw.pop("num_frames"), kw.pop("width"),
                                  kw.pop("height"), **kw)
    h = hashlib.sha256()
    for frame in cap.frames:
        h.update(frame.tobytes())
    got["frames"] = h.hexdigest()
    assert got == digests
