"""Tests of the hard synthetic suite (nerflocbench.io.synth, suite="hard"): annotations exact for
lying objects and objects on supports, nothing interpenetrating, lights, orbits, the record."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.io.synth import CATEGORIES, build_synthetic_capture
from nerflocbench.io.synth.layout import build_layout
from nerflocbench.io.synth.render import render_view

W, H, N = 90, 120, 12
UNIT = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) - 0.5
#: seeds whose scenes hold, together, every kind the suite makes (checked by
#: test_fixture_covers_every_scene_kind): lying objects on the floor, on tables and on boxes,
#: boxes on tables, six objects, repeated classes, a lying bike and a lying chair
SEEDS = (6, 9, 14, 17, 18, 33)


@pytest.fixture(scope="module")
def caps():
    return [build_synthetic_capture(s, N, W, H, suite="hard") for s in SEEDS]


def _surface_extremes(prim) -> np.ndarray:
    """(M, 3) points on a primitive's surface (its frame's parent) including its extreme points."""
    kind, p = prim.kind, np.asarray(prim.params, float)
    if kind == "box":
        local = UNIT * 2 * p
    elif kind == "tube":
        a = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
        ring = np.stack([p[0] * np.cos(a), np.zeros_like(a), p[0] * np.sin(a)], 1)
        local = np.vstack([ring + [0, p[2], 0], ring - [0, p[2], 0]])
    else:
        th, ph = np.meshgrid(np.linspace(0, np.pi, 241), np.linspace(0, 2 * np.pi, 480),
                             indexing="ij")
        local = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)],
                         -1).reshape(-1, 3) * p
    return local @ prim.rotation.T + prim.center


def _to_world(cap, pts: np.ndarray) -> np.ndarray:
    t = cap.scene.scene_to_world
    return pts @ t[:3, :3].T + t[:3, 3]


def _world_corners(co) -> np.ndarray:
    """(8, 3) world corners of a ClipObject's box, computed here."""
    return (UNIT * co.scale) @ co.rotation.T + co.translation


def _obb_overlap(ra, ca, ha, rb, cb, hb) -> float:
    """Penetration depth (m) of two oriented boxes by the separating axis test (<= 0: apart or
    touching). ``r`` (3, 3) columns = box axes, ``c`` (3,) centre, ``h`` (3,) half extents."""
    axes = [ra[:, i] for i in range(3)] + [rb[:, j] for j in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    d = cb - ca
    depth = np.inf
    for ax in axes:
        norm = np.linalg.norm(ax)
        if norm < 1e-9:
            continue
        ax = ax / norm
        ext = np.sum(ha * np.abs(ra.T @ ax)) + np.sum(hb * np.abs(rb.T @ ax))
        depth = min(depth, ext - abs(d @ ax))
    return depth


def _solid_boxes(scene):
    """Per annotated object its tight box, per piece of furniture each part (all exact boxes):
    (owner, rotation, centre, half) in the scene frame."""
    out = [(("object", i), o.rotation, o.to_scene(o.box_center), o.box_scale / 2)
           for i, o in enumerate(scene.objects)]
    for j, piece in enumerate(scene.furniture):
        for prim in piece.primitives:
            assert prim.kind == "box"
            out.append((("furniture", j), piece.rotation @ prim.rotation,
                        piece.to_scene(prim.center), np.asarray(prim.params, float)))
    return out


# ------------------------------------------------------------------------ determinism
def test_hard_same_seed_identical_other_seed_and_easy_differ():
    a = build_synthetic_capture(3, 4, 45, 60, suite="hard")
    b = build_synthetic_capture(3, 4, 45, 60, suite="hard")
    c = build_synthetic_capture(4, 4, 45, 60, suite="hard")
    e = build_synthetic_capture(3, 4, 45, 60)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(a.clip.cam_to_world, b.clip.cam_to_world)
    for oa, ob in zip(a.clip.objects, b.clip.objects):
        np.testing.assert_array_equal(oa.rotation, ob.rotation)
        np.testing.assert_array_equal(oa.translation, ob.translation)
    assert a.record == b.record
    assert a.suite == "hard" and e.suite == "easy" and e.record == {}
    assert not np.array_equal(a.frames[0], c.frames[0])
    assert not np.array_equal(a.frames[0], e.frames[0])


def test_unknown_suite_is_one_line_error(tmp_path):
    from nerflocbench.io.synth import generate_clips

    with pytest.raises(NerfLocBenchError, match="unknown suite 'medium'"):
        build_synthetic_capture(0, 2, 24, 32, suite="medium")
    with pytest.raises(NerfLocBenchError, match="unknown suite"):
        generate_clips(tmp_path / "x", suite="medium", progress=False)
    assert not (tmp_path / "x").exists()
    with pytest.raises(NerfLocBenchError, match="1 to 6 objects, got 7"):
        build_synthetic_capture(0, 2, 24, 32, suite="hard", num_objects=7)


# ------------------------------------------------------------------- scene statistics
def test_layouts_cover_the_suite():
    """Over many layouts (no rendering): every class, repeats, lying objects, every support
    kind at several heights, 1 to 6 objects; bikes and chairs only on the floor."""
    classes, counts, heights = set(), set(), set()
    lying = total = repeats = box_on_table = 0
    supports = set()
    for seed in range(120):
        lay = build_layout(np.random.default_rng(seed))
        cats = [o.category for o in lay.objects]
        classes |= set(cats)
        counts.add(len(cats))
        repeats += len(set(cats)) < len(cats)
        for o, p in zip(lay.objects, lay.placements):
            total += 1
            lying += p.pose == "lying"
            assert (p.pose == "lying") == (o.tilt is not None)
            supports.add(p.support)
            heights.add(round(p.support_height / 0.05))
            box_on_table += p.support == "box" and p.support_base == "table"
            if o.category in ("bike", "chair"):
                assert p.support == "floor"
    assert classes == set(CATEGORIES)
    assert counts == set(range(1, 7))
    assert repeats > 10
    assert 0.15 < lying / total < 0.45
    assert supports == {"floor", "table", "box"}
    assert box_on_table > 3
    assert len(heights) >= 8          # many support heights: floor, tables, boxes, box on table


def test_layout_honours_pool_count_and_categories():
    for seed in range(10):
        lay = build_layout(np.random.default_rng(seed), num_objects=6,
                           category_pool=["cup", "book"])
        cats = [o.category for o in lay.objects]
        assert len(cats) == 6 and set(cats) <= {"cup", "book"}
    lay = build_layout(np.random.default_rng(0), categories=["shoe", "shoe", "bike"])
    assert [o.category for o in lay.objects] == ["shoe", "shoe", "bike"]
    with pytest.raises(ValueError, match="unknown categories"):
        build_layout(np.random.default_rng(0), category_pool=["cup", "sofa"])


def test_nothing_interpenetrates_in_many_layouts():
    for seed in range(60):
        lay = build_layout(np.random.default_rng(seed))

        class _S:
            objects, furniture = lay.objects, lay.furniture
        boxes = _solid_boxes(_S)
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                if boxes[i][0] == boxes[j][0]:
                    continue            # the parts of one table touch each other
                depth = _obb_overlap(*boxes[i][1:], *boxes[j][1:])
                assert depth < 1e-6, (seed, boxes[i][0], boxes[j][0], depth)


def test_fixture_covers_every_scene_kind(caps):
    objs = [o for cap in caps for o in cap.record["objects"]]
    kinds = {(o["pose"], o["support"]) for o in objs}
    assert {("lying", "floor"), ("lying", "table"), ("lying", "box"), ("upright", "floor"),
            ("upright", "table"), ("upright", "box")} <= kinds
    assert any(o["support"] == "box" and o["support_base"] == "table" for o in objs)
    assert {"bike", "chair"} <= {o["category"] for o in objs if o["pose"] == "lying"}
    assert max(len(cap.clip.objects) for cap in caps) == 6
    assert any(len({o.category for o in cap.clip.objects}) < len(cap.clip.objects) for cap in caps)


# ------------------------------------------------------------------------------- boxes
def test_boxes_tight_around_primitives_lying_or_not(caps):
    for cap in caps:
        for so, co in zip(cap.scene.objects, cap.clip.objects):
            assert so.category == co.category
            pts = np.vstack([_surface_extremes(p) for p in so.primitives])
            local = (_to_world(cap, so.to_scene(pts)) - co.translation) @ co.rotation
            half = co.scale / 2
            assert np.all(np.abs(local) <= half + 1e-5), co.category
            assert np.all(local.max(0) >= half - 1e-3), co.category
            assert np.all(local.min(0) <= -half + 1e-3), co.category


def test_box_poses_lying_and_upright(caps):
    for cap in caps:
        plane = cap.clip.plane_transforms[0]
        up = plane[:3, 1]
        np.testing.assert_allclose(up, [0, 1, 0], atol=1e-6)     # up from the capture
        for co, rec in zip(cap.clip.objects, cap.record["objects"]):
            assert rec["object_id"] == co.object_id and rec["category"] == co.category
            r = co.rotation
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
            dots = np.abs(r.T @ up)
            assert np.isclose(dots.max(), 1.0, atol=1e-6)        # one box axis is vertical
            if rec["pose"] == "upright":
                np.testing.assert_allclose(r[:, 1], up, atol=1e-6)
                assert rec["lying_axis"] is None
            else:
                assert abs(r[:, 1] @ up) < 1e-6                 # the object's y lies flat
                axis = {"x": 0, "z": 2}[rec["lying_axis"]]
                assert abs(r[:, axis] @ up) < 1e-6              # turned about that axis


def test_supported_objects_rest_on_their_support(caps):
    checked = set()
    for cap in caps:
        ground = cap.clip.plane_transforms[0][1, 3]
        for so, co, rec in zip(cap.scene.objects, cap.clip.objects, cap.record["objects"]):
            corners = _world_corners(co)
            bottom = corners[:, 1].min() - ground
            assert bottom == pytest.approx(rec["support_height"], abs=2e-5)
            if rec["support"] == "floor":
                assert rec["support_height"] == pytest.approx(0.0, abs=1e-6)
                checked.add("floor")
                continue
            piece = cap.scene.furniture[rec["support_index"]]
            assert piece.kind == rec["support"]
            # the support's top, from its parts: the highest face of its highest part
            parts = [_to_world(cap, piece.to_scene(_surface_extremes(p))) for p in piece.primitives]
            top = max(p[:, 1].max() for p in parts)
            assert bottom + ground == pytest.approx(top, abs=2e-5)
            # and the object stands wholly over that top face (its corners inside it, seen
            # from above): the face's corners are UNIT's +y ones, (-,-), (-,+), (+,-) adjacent
            top_part = max(parts, key=lambda p: p[:, 1].max())
            face = top_part[np.abs(top_part[:, 1] - top) < 1e-6][:, [0, 2]]
            assert len(face) == 4
            e1, e2 = face[1] - face[0], face[2] - face[0]
            assert abs(e1 @ e2) < 1e-9
            q = corners[:, [0, 2]] - face[0]
            for e in (e1, e2):
                s = q @ e / (e @ e)
                assert np.all((s >= -1e-6) & (s <= 1 + 1e-6)), (rec, s)
            checked.add(rec["support"] + ("/table" if rec["support_base"] == "table" else ""))
    assert {"floor", "table", "box", "box/table"} <= checked


def test_nothing_interpenetrates_and_all_inside_the_room(caps):
    for cap in caps:
        boxes = _solid_boxes(cap.scene)
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                if boxes[i][0] != boxes[j][0]:
                    assert _obb_overlap(*boxes[i][1:], *boxes[j][1:]) < 1e-6
        room = cap.scene.room
        for _, r, c, h in boxes:
            pts = c + (UNIT * 2 * h) @ r.T
            assert np.all(pts >= room.lo - 1e-9) and np.all(pts <= room.hi + 1e-9)
        # furniture is never annotated
        assert len(cap.clip.objects) == len(cap.scene.objects)
        assert {o.category for o in cap.clip.objects} <= set(CATEGORIES)


def test_walls_stand_near_the_objects_where_the_camera_does_not_pass(caps):
    short = 0
    for cap in caps:
        room = cap.scene.room
        pts = np.vstack([b[2] + (UNIT * 2 * b[3]) @ b[1].T for b in _solid_boxes(cap.scene)])
        gaps = [(pts[:, 0] - room.lo[0]).min(), (room.hi[0] - pts[:, 0]).min(),
                (pts[:, 2] - room.lo[2]).min(), (room.hi[2] - pts[:, 2]).min()]
        assert min(gaps) > 0.1
        assert cap.record["room"]["wall_gap_m"] == pytest.approx(min(gaps), abs=1e-3)
        if cap.record["orbit"]["arc_deg"] <= 140:
            assert min(gaps) <= 1.2 + 1e-6      # a short orbit leaves a side for a near wall
            short += 1
    assert short >= 1


# ------------------------------------------------------------------------ the cameras
def test_cameras_partial_orbits_looking_at_the_objects(caps):
    arcs = []
    for cap in caps:
        clip = cap.clip
        ground = clip.plane_transforms[0][1, 3]
        centres = clip.cam_to_world[:, :3, 3]
        height = centres[:, 1] - ground
        assert np.all((height > 0.3) & (height < 2.0)), height
        # the objects' centre: the middle of their boxes' bounding box in the scene frame
        # (the room's axes; a bounding box depends on its axes)
        inv = np.linalg.inv(cap.scene.scene_to_world)
        t = cap.scene.scene_to_world
        pts = np.vstack([_world_corners(o) for o in clip.objects]) @ inv[:3, :3].T + inv[:3, 3]
        target = (pts.min(0) + pts.max(0)) / 2 @ t[:3, :3].T + t[:3, 3]
        to = target - centres
        to /= np.linalg.norm(to, axis=1, keepdims=True)
        ang = np.degrees(np.arccos(np.clip(np.sum(clip.cam_to_world[:, :3, 2] * to, 1), -1, 1)))
        assert ang.max() < 5.0, ang.max()                  # always looking at the objects
        # the camera stays inside the room (scene frame)
        cs = centres @ inv[:3, :3].T + inv[:3, 3]
        room = cap.scene.room
        assert np.all(cs > room.lo + 0.2) and np.all(cs < room.hi - 0.2)
        # the arc swept around the target, from the cameras alone, is the recorded one
        rel = (centres - target)[:, [0, 2]]
        theta = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        swept = abs(np.degrees(theta[-1] - theta[0]))
        rec = cap.record["orbit"]
        assert 60 <= rec["arc_deg"] <= 360
        assert swept == pytest.approx(rec["arc_deg"], abs=3.0)
        arcs.append(rec["arc_deg"])
        dist = np.hypot(*rel.T)
        assert dist.min() >= rec["radius_m"][0] - 0.02 and dist.max() <= rec["radius_m"][1] + 0.02
    assert max(arcs) - min(arcs) > 60          # partial orbits of many lengths


# --------------------------------------------------------------------------- rendering
def test_rendered_object_pixels_lie_in_their_boxes(caps):
    hits, furniture_px = {}, 0
    for cap in caps:
        clip = cap.clip
        for i in range(0, clip.num_frames, 3):
            res = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H,
                              supersample=1)
            furniture_px += int(np.sum(res.object_index <= -2))
            for oi, co in enumerate(clip.objects):
                rows, cols = np.nonzero(res.object_index == oi)
                hits[(cap.seed, oi)] = hits.get((cap.seed, oi), 0) + len(rows)
                if not len(rows):
                    continue
                local = (res.world_points(rows, cols) - co.translation) @ co.rotation
                assert np.all(np.abs(local) <= co.scale / 2 + 1e-3), co.category
                ann = clip.annotations[i][co.object_id]
                if np.all(ann.keypoints_3d[:, 2] > 0):
                    uv = ann.keypoints_2d
                    assert np.all(cols + 0.5 >= uv[:, 0].min() - 1e-6)
                    assert np.all(cols + 0.5 <= uv[:, 0].max() + 1e-6)
                    assert np.all(rows + 0.5 >= uv[:, 1].min() - 1e-6)
                    assert np.all(rows + 0.5 <= uv[:, 1].max() + 1e-6)
            # furniture pixels lie on furniture, room pixels on the room's faces
            for j, piece in enumerate(cap.scene.furniture):
                rr, cc = np.nonzero(res.object_index == -2 - j)
                if len(rr):
                    inv = np.linalg.inv(cap.scene.scene_to_world)
                    pw = res.world_points(rr, cc)
                    ps = pw @ inv[:3, :3].T + inv[:3, 3]
                    local = (ps - piece.to_scene(piece.box_center)) @ piece.rotation
                    assert np.all(np.abs(local) <= piece.box_scale / 2 + 1e-3)
    assert all(v > 0 for v in hits.values()), hits     # every object is seen
    assert furniture_px > 0
    vis = [a.visibility for cap in caps for fr in cap.clip.annotations for a in fr.values()]
    assert np.mean(vis) > 0.5


def test_lights_coloured_and_exposure_drifts(caps):
    colours, drifts = [], []
    for cap in caps:
        lights = cap.record["lights"]
        assert len(lights["lights"]) >= 2
        t = cap.scene.scene_to_world
        inv = np.linalg.inv(t)
        room = cap.scene.room
        for light, lit in zip(lights["lights"], cap.scene.lighting.lights):
            assert light["kind"] in ("directional", "point") and light["intensity"] > 0
            assert max(light["colour"]) == pytest.approx(1.0)
            colours.append(light["colour"])
            # recorded in the clip's world frame: lamps inside the room, light from above
            if light["kind"] == "point":
                pos = np.array(light["position"])
                np.testing.assert_allclose(pos, t[:3, :3] @ lit.vector + t[:3, 3], atol=1e-5)
                ps = inv[:3, :3] @ pos + inv[:3, 3]
                assert np.all(ps > room.lo) and np.all(ps < room.hi)
            else:
                d = np.array(light["direction"])
                np.testing.assert_allclose(d, t[:3, :3] @ lit.vector, atol=1e-5)
                assert d[1] > 0.3
        gains = np.array(lights["exposure_gains"])
        assert gains.shape == (N,)
        assert gains.max() > gains.min()                     # it drifts along the clip
        assert np.all(np.abs(np.diff(np.log(gains))) < 0.06)  # smoothly (at most ~5 % a frame)
        drifts.append(gains.max() / gains.min())
    assert max(drifts) > 1.05
    assert np.ptp(np.array(colours), axis=0).max() > 0.1     # not all white

    # the frame is the gain times the ungained render (where nothing saturates)
    cap = caps[0]
    clip = cap.clip
    i = int(np.argmax(np.abs(np.log(cap.scene.lighting.gains))))
    g = float(cap.scene.lighting.gains[i])
    plain = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H).rgb
    np.testing.assert_array_equal(cap.frames[i], render_view(
        cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H, gain=g).rgb)
    ok = (plain > 20) & (plain < 200)
    ratio = cap.frames[i][ok].astype(float).sum() / plain[ok].astype(float).sum()
    assert ratio == pytest.approx(g, rel=0.02)
    assert abs(g - 1.0) > 0.01

    # another light changes the frame: the lights are what shades it
    import copy
    dim = copy.copy(cap.scene)
    dim.lighting = copy.deepcopy(cap.scene.lighting)
    for light in dim.lighting.lights:
        light.intensity *= 0.5
    darker = render_view(dim, clip.intrinsics[i], clip.cam_to_world[i], W, H).rgb
    assert darker.astype(float).mean() < 0.9 * plain.astype(float).mean()


def test_feature_points_on_visible_surfaces(caps):
    for cap in caps[:3]:
        clip = cap.clip
        close = total = 0
        for i in range(0, clip.num_frames, 4):
            res = render_view(cap.scene, clip.intrinsics[i], clip.cam_to_world[i], W, H,
                              supersample=1)
            w2c = np.linalg.inv(clip.cam_to_world[i])
            pc = cap.points_per_frame[i] @ w2c[:3, :3].T + w2c[:3, 3]
            uv = pc @ clip.intrinsics[i].T
            uv = uv[:, :2] / uv[:, 2:]
            c = np.clip(uv[:, 0].astype(int), 0, W - 1)
            r = np.clip(uv[:, 1].astype(int), 0, H - 1)
            close += (np.abs(res.depth[r, c] - pc[:, 2]) < 0.03 + 0.02 * pc[:, 2]).sum()
            total += len(pc)
        assert total > 0 and close > 0.85 * total, close / total


# ------------------------------------------------------------------ files and the CLI
def test_generate_hard_clips_record_and_round_trip(tmp_path):
    from nerflocbench.io import read_clip
    from nerflocbench.io.synth import generate_clips, read_synth_info

    paths = generate_clips(tmp_path, num_clips=1, seed=14, num_frames=4, width=45, height=60,
                           progress=False, suite="hard")
    info = json.loads((paths[0] / "synth_info.json").read_text())
    cap = build_synthetic_capture(14, 4, 45, 60, suite="hard", clip_id="synth_00014")
    assert info["suite"] == "hard" and info["seed"] == 14
    assert info["categories"] == [o.category for o in cap.clip.objects]
    assert [o["category"] for o in info["objects"]] == info["categories"]
    assert info["objects"] == cap.record["objects"]
    assert info["orbit"] == cap.record["orbit"] and info["lights"] == cap.record["lights"]
    for key in ("pose", "lying_axis", "support", "support_height", "support_index"):
        assert all(key in o for o in info["objects"])
    for j, f in enumerate(info["furniture"]):
        assert f["kind"] in ("table", "box")
        assert f["holds"] == [o["object_id"] for o in info["objects"] if o["support_index"] == j]
    # the file has no distractor keys (made without targets); the reader fills them in
    assert "targets" not in info and all("distractor" not in o for o in info["objects"])
    assert read_synth_info(paths[0]) == {
        **info, "targets": None, "min_targets": None,
        "objects": [{**o, "distractor": False} for o in info["objects"]]}
    got = read_clip(paths[0], video=False)
    assert [o.category for o in got.objects] == info["categories"]
    for a, b in zip(got.objects, cap.clip.objects):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-6)   # lying boxes too
        np.testing.assert_array_equal(a.translation, b.translation)
        np.testing.assert_array_equal(a.scale, b.scale)
    np.testing.assert_array_equal(got.cam_to_world, cap.clip.cam_to_world)


def test_read_synth_info_of_an_easy_clip(tmp_path):
    from nerflocbench.io.synth import generate_clips, read_synth_info

    folder = generate_clips(tmp_path, num_clips=1, seed=2, num_frames=2, width=24, height=32,
                            progress=False)[0]
    raw = json.loads((folder / "synth_info.json").read_text())
    assert "suite" not in raw                 # the easy file is what it always was
    info = read_synth_info(folder)
    assert info["suite"] == "easy" and info["furniture"] == []
    assert [o["category"] for o in info["objects"]] == raw["categories"]
    assert all(o["pose"] == "upright" and o["support"] == "floor" and o["support_height"] == 0
               for o in info["objects"])
    with pytest.raises(NerfLocBenchError, match="not a synthetic clip folder"):
        read_synth_info(tmp_path)


def test_cli_synth_suite_hard(tmp_path):
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.io import read_clip

    out = tmp_path / "hard"
    res = CliRunner().invoke(main, ["synth", str(out), "--clips", "2", "--seed", "8",
                                    "--frames", "2", "--size", "24x32", "--suite", "hard",
                                    "--objects", "6", "--categories", "cup,book"])
    assert res.exit_code == 0, res.output
    for name in ("synth_00008", "synth_00009"):
        info = json.loads((out / name / "synth_info.json").read_text())
        assert info["suite"] == "hard" and len(info["categories"]) == 6
        assert set(info["categories"]) <= {"cup", "book"}
        clip = read_clip(out / name, video=False)
        assert len(clip.objects) == 6
    res = CliRunner().invoke(main, ["synth", str(tmp_path / "e"), "--objects", "4"])
    assert res.exit_code == 2 and "easy suite" in res.output
    res = CliRunner().invoke(main, ["synth", str(tmp_path / "e"), "--objects", "7",
                                    "--suite", "hard"])
    assert res.exit_code == 2
    res = CliRunner().invoke(main, ["synth", str(tmp_path / "e"), "--suite", "medium"])
    assert res.exit_code == 2 and "medium" in res.output
    assert not (tmp_path / "e").exists()


def test_cli_synth_targets(tmp_path):
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.io import read_clip
    from nerflocbench.io.synth import read_synth_info as _read_info

    out = tmp_path / "hard"
    res = CliRunner().invoke(main, ["synth", str(out), "--clips", "2", "--seed", "0",
                                    "--frames", "2", "--size", "24x32", "--suite", "hard",
                                    "--targets", "bike, cup", "--min-targets", "2"])
    assert res.exit_code == 0, res.output
    for name in ("synth_00000", "synth_00001"):
        info = _read_info(out / name)
        assert info["targets"] == ["bike", "cup"] and info["min_targets"] == 2
        clip = read_clip(out / name, video=False)
        assert len(clip.objects) >= 2 and {o.category for o in clip.objects} <= {"bike", "cup"}
        assert all(o["distractor"] == (o["category"] not in ("bike", "cup"))
                   for o in info["objects"])
    assert any(o["distractor"] for o in _read_info(out / "synth_00000")["objects"])
    bad = [(["--targets", "cup"], "--suite hard"),
           (["--suite", "hard", "--min-targets", "2"], "needs --targets"),
           (["--suite", "hard", "--targets", "sofa"], "unknown categories"),
           (["--suite", "hard", "--targets", "cup", "--categories", "book"], "category pool"),
           (["--suite", "hard", "--targets", "cup", "--objects", "2", "--min-targets", "3"],
            "more than the 2 objects")]
    for args, match in bad:
        res = CliRunner().invoke(main, ["synth", str(tmp_path / "e"), *args])
        assert res.exit_code == 2 and match in res.output, (args, res.output)
    assert not (tmp_path / "e").exists()
