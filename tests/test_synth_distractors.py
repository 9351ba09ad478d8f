"""Tests of the hard suite's distractors (nerflocbench.io.synth, ``targets``): objects of classes
outside ``targets`` are rendered but never annotated, every clip holds ``min_targets`` target
objects, and without ``targets`` the hard suite's output stays byte for byte what it was."""

from __future__ import annotations

import copy
import hashlib
import json

import numpy as np
import pytest

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.io.synth import build_synthetic_capture, generate_clips, read_synth_info
from nerflocbench.io.synth.layout import build_layout
from nerflocbench.io.synth.render import DISTRACTOR_CODE, render_view


# ------------------------------------------------------ the default hard suite is frozen
#: sha256 of every file (and of the raw in-memory frames) of small hard clips, recorded before
#: ``targets`` was added: without ``targets`` the hard suite's output must not change, so
#: clips already generated stay the same. (video.MOV's bytes depend on the OpenCV/FFmpeg build
#: as well; the frames' digest does not.)
HARD_GOLDEN = [
    (dict(seed=33, num_frames=4, width=45, height=60, suite="hard"), {
        "annotation.pbdata": "8dc9cac3dc3fca7eb2e655ee979a3918fa637fac44bc11bfbb2727a4660768ae",
        "geometry.pbdata": "781387f396fc7efcb97ff999894c6a141af59abc88e9e4a6d72807e8d940733c",
        "synth_info.json": "3f74a4a471dbd8ae3d83a0b55741b92a2776ba6e92db7f1ca027ad5d087b774c",
        "video.MOV": "8e211a85f1bc867719b8913c1a8ff345b74c54d2ceea263e79552f88c0a199cd",
        "frames": "16a68fc0ed35f0d9f4372acbc568841488b7dd75eb7528052d5a9c42f9dbe8db"}),
    (dict(seed=9, num_frames=3, width=45, height=60, suite="hard",
          category_pool=("cup", "chair", "book"), num_objects=5), {
        "annotation.pbdata": "acc306254ca1e7d7a8bce4cd9b0239b5cb4c67792d175e49688131b3ab9bbf63",
        "geometry.pbdata": "411e0f86f585afe80ffa98ba0c237208abf286dd48517fc797cd002f32c51b89",
        "synth_info.json": "0e8625bc79f3f830689c577be7741bed8ccd6a21d1e34e2e8bb4f8b33b865117",
        "video.MOV": "4a7c2187b1b821b6797eca63cb8b70d00ac201e84b2f53898dcb3dec0e14f59d",
        "frames": "2f566821bbd51f7c9339b89cd85116cc96b245de02bbb3ab423742856496fdb3"}),
]


@pytest.mark.parametrize("kwargs,digests", HARD_GOLDEN)
def test_default_hard_suite_output_is_byte_identical(tmp_path, kwargs, digests):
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


# ------------------------------------------------------------------ distractors
SEED, N, W, H = 0, 4, 60, 80
#: seed 0's hard scene holds a shoe, a bike, a bottle and two cups (checked below): the bike
#: alone as target leaves four distractors, the other classes as targets one (the bike)
BIKE = ("bike",)
OTHERS = ("bottle", "cup", "shoe")


@pytest.fixture(scope="module")
def caps():
    """(default, targets=BIKE, targets=OTHERS) captures of the same seed."""
    return tuple(build_synthetic_capture(SEED, N, W, H, suite="hard", targets=t)
                 for t in (None, BIKE, OTHERS))


def _box_local(box: dict, pts: np.ndarray) -> np.ndarray:
    """(M, 3) world points in the frame of a recorded world box (centre origin, its axes)."""
    return (pts - np.array(box["translation"])) @ np.array(box["rotation"])


def test_distractors_are_rendered_but_not_annotated(caps):
    default, cap, _ = caps
    assert [o.category for o in default.clip.objects] == ["shoe", "bike", "bottle", "cup", "cup"]
    assert [o.category for o in cap.clip.objects] == ["bike"]
    assert [o.category for o in cap.scene.distractors] == ["shoe", "bottle", "cup", "cup"]
    # the record: the annotated object first (id 1), then the distractors (ids 2..5)
    rec = cap.record["objects"]
    assert [(o["object_id"], o["category"], o["distractor"]) for o in rec] == [
        (1, "bike", False), (2, "shoe", True), (3, "bottle", True), (4, "cup", True),
        (5, "cup", True)]
    assert all(set(a) == {1} for a in cap.clip.annotations)
    assert all("box" in o for o in rec if o["distractor"])
    held = [i for f in cap.record["furniture"] for i in f["holds"]]
    assert set(held) == {o["object_id"] for o in rec if o["support"] != "floor"}
    # every distractor is seen, its pixels (object_index codes) lie inside its recorded box,
    # and they are no annotated object's nor furniture's pixels
    seen = np.zeros(len(cap.scene.distractors), int)
    for i in range(N):
        res = render_view(cap.scene, cap.clip.intrinsics[i], cap.clip.cam_to_world[i], W, H,
                          supersample=1)
        assert not np.any(res.distractor_mask & (res.object_mask | res.furniture_mask))
        for d, entry in enumerate(o for o in rec if o["distractor"]):
            rows, cols = np.nonzero(res.object_index == DISTRACTOR_CODE - d)
            seen[d] += len(rows)
            if len(rows):
                local = _box_local(entry["box"], res.world_points(rows, cols))
                assert np.all(np.abs(local) <= np.array(entry["box"]["scale"]) / 2 + 1e-3)
        assert res.distractor_mask.sum() == sum(
            (res.object_index == DISTRACTOR_CODE - d).sum() for d in range(len(seen)))
    assert np.all(seen > 0), seen
    # the recorded boxes are the distractors' tight boxes (as the default capture annotates
    # the same objects)
    for entry, co in zip((o for o in rec if o["distractor"]),
                         [o for o in default.clip.objects if o.category != "bike"]):
        np.testing.assert_allclose(entry["box"]["rotation"], co.rotation, atol=1e-6)
        np.testing.assert_allclose(entry["box"]["translation"], co.translation, atol=1e-6)
        np.testing.assert_allclose(entry["box"]["scale"], co.scale, atol=1e-6)


def test_distractor_pixels_are_in_the_frames(caps):
    """The frames hold the distractors: rendering the scene without them changes the pixels
    they cover (and only near them: their own pixels and their contact shadows)."""
    _, cap, _ = caps
    views = [render_view(cap.scene, cap.clip.intrinsics[i], cap.clip.cam_to_world[i], W, H,
                         gain=float(cap.scene.lighting.gains[i])) for i in range(N)]
    i = int(np.argmax([v.distractor_mask.sum() for v in views]))   # the most distractor
    k, c2w = cap.clip.intrinsics[i], cap.clip.cam_to_world[i]
    np.testing.assert_array_equal(views[i].rgb, cap.frames[i])     # the frame itself
    bare = copy.copy(cap.scene)
    bare.distractors = []
    without = render_view(bare, k, c2w, W, H, gain=float(cap.scene.lighting.gains[i]))
    assert not np.any(without.distractor_mask)
    # pixels whose 2 x 2 rays all hit a distractor
    full = views[i].distractor_mask.reshape(H, 2, W, 2).all(axis=(1, 3))
    assert full.sum() > 20
    differs = np.any(cap.frames[i] != without.rgb, axis=-1)
    assert differs[full].mean() > 0.9
    # the annotated bike's own pixels do not change
    on_bike = views[i].object_mask.reshape(H, 2, W, 2).all(axis=(1, 3))
    assert on_bike.sum() > 0 and not differs[on_bike].any()


def test_frames_do_not_depend_on_which_classes_are_targets(caps):
    """The same scene with every object annotated, the bike alone, or all but the bike: the
    same frames, cameras and feature points (distractors are rendered exactly as targets);
    only the annotation and the record's split differ."""
    default, bike, others = caps
    for cap in (bike, others):
        for a, b in zip(default.frames, cap.frames):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(default.clip.cam_to_world, cap.clip.cam_to_world)
        np.testing.assert_array_equal(default.clip.points_world, cap.clip.points_world)
        assert default.record["lights"] == cap.record["lights"]
        assert default.record["orbit"] == cap.record["orbit"]
    assert [o.category for o in others.clip.objects] == ["shoe", "bottle", "cup", "cup"]
    assert [o.category for o in others.scene.distractors] == ["bike"]
    # annotated boxes are the default's boxes of the same objects
    for co in others.clip.objects:
        match = [o for o in default.clip.objects if o.category == co.category
                 and np.array_equal(o.translation, co.translation)]
        assert len(match) == 1
        np.testing.assert_array_equal(match[0].rotation, co.rotation)
    # the default record has no distractor keys; with targets every object has one
    assert all("distractor" not in o for o in default.record["objects"])
    assert sum(o["distractor"] for o in others.record["objects"]) == 1


def test_same_seed_and_targets_identical_other_seed_differs():
    a = build_synthetic_capture(5, 3, 30, 40, suite="hard", targets=BIKE, min_targets=2)
    b = build_synthetic_capture(5, 3, 30, 40, suite="hard", targets=BIKE, min_targets=2)
    c = build_synthetic_capture(6, 3, 30, 40, suite="hard", targets=BIKE, min_targets=2)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa, fb)
    assert a.record == b.record
    assert [o.category for o in a.scene.distractors] == [o.category for o in b.scene.distractors]
    for oa, ob in zip(a.clip.objects, b.clip.objects):
        np.testing.assert_array_equal(oa.translation, ob.translation)
    assert not np.array_equal(a.frames[0], c.frames[0])


# ------------------------------------------------------------------ min_targets
@pytest.mark.parametrize("targets,min_targets", [(("bike",), 1), (("cup", "book"), 2),
                                                 (("laptop",), 3)])
def test_every_scene_holds_min_targets(targets, min_targets):
    """Over many layouts (no rendering): at least ``min_targets`` target objects; the count is
    the default's (raised to ``min_targets``); a scene that already held enough targets is
    the default's, and some scenes needed a redraw."""
    redrawn = 0
    for seed in range(40):
        plain = [o.category for o in build_layout(np.random.default_rng(seed)).objects]
        cats = [o.category for o in build_layout(np.random.default_rng(seed), targets=targets,
                                                 min_targets=min_targets).objects]
        assert sum(c in targets for c in cats) >= min_targets, (seed, cats)
        assert len(cats) == max(len(plain), min_targets)
        if sum(c in targets for c in plain) >= min_targets:
            assert cats == plain
        else:
            redrawn += 1
            # only classes were redrawn, the first non-targets, into targets
            changed = [i for i, (p, c) in enumerate(zip(plain, cats)) if p != c]
            assert all(cats[i] in targets and plain[i] not in targets for i in changed)
    assert redrawn >= 5


def test_generated_clips_hold_min_targets_and_record_distractors(tmp_path):
    from nerflocbench.io import read_clip

    targets = ("cup", "book")
    paths = generate_clips(tmp_path, num_clips=4, seed=40, num_frames=2, width=24, height=32,
                           progress=False, suite="hard", targets=targets, min_targets=2)
    distractors = 0
    for folder in paths:
        clip = read_clip(folder, video=False)
        info = read_synth_info(folder)
        raw = json.loads((folder / "synth_info.json").read_text())
        assert raw["targets"] == list(targets) and raw["min_targets"] == 2
        assert len(clip.objects) >= 2
        assert {o.category for o in clip.objects} <= set(targets)
        assert info["categories"] == [o.category for o in clip.objects]
        ann = [o for o in info["objects"] if not o["distractor"]]
        dis = [o for o in info["objects"] if o["distractor"]]
        assert [o["object_id"] for o in ann] == [o.object_id for o in clip.objects]
        assert [o["category"] for o in ann] == [o.category for o in clip.objects]
        assert all(o["category"] not in targets for o in dis)
        assert [o["object_id"] for o in dis] == list(range(len(ann) + 1, len(ann) + 1 + len(dis)))
        assert {i for fr in clip.annotations for i in fr} == {o.object_id for o in clip.objects}
        distractors += len(dis)
    assert distractors > 0


# ------------------------------------------------------------------ usage errors
def test_usage_errors_are_one_line(tmp_path):
    with pytest.raises(NerfLocBenchError, match="needs the hard suite"):
        build_synthetic_capture(0, 2, 24, 32, targets=["cup"])
    with pytest.raises(NerfLocBenchError, match="needs the hard suite"):
        generate_clips(tmp_path / "x", targets=["cup"], progress=False)
    with pytest.raises(NerfLocBenchError, match="min_targets 2 needs targets"):
        generate_clips(tmp_path / "x", suite="hard", min_targets=2, progress=False)
    assert not (tmp_path / "x").exists()
    for kwargs, match in [
            (dict(targets=["sofa"]), "unknown categories"),
            (dict(targets=[]), "empty"),
            (dict(targets=["cup"], category_pool=["book", "shoe"]), "not in the category pool"),
            (dict(targets=["cup"], min_targets=4, num_objects=3), "more than the 3 objects"),
            (dict(targets=["cup"], min_targets=7), "1 to 6"),
            (dict(targets=["cup"], categories=["book", "cup"], min_targets=2),
             "hold 1 target objects")]:
        with pytest.raises(NerfLocBenchError, match=match) as err:
            build_synthetic_capture(0, 1, 24, 32, suite="hard", **kwargs)
        assert "\n" not in str(err.value)
