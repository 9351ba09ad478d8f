"""Box refinement against a NeRF's density: near exact on an analytic field, keeps correct
boxes, leaves boxes in empty space alone, never jumps to a neighbour, and the
``refine_predictions`` format on a benchmark folder."""

import dataclasses

import numpy as np
import pytest
import torch

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.evaluation.refine import RefineConfig, refine_boxes, refine_predictions
from nerflocbench.geometry import box_from_corners, corners_from_box, iou_3d
from nerflocbench.nerf import BoxDensityField, save_field
from nerflocbench.nerf.analytic import GreyField

torch.set_num_threads(1)


def yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


BOXES = [(yaw(0.4), [0.0, 0.15, 0.0], [0.3, 0.3, 0.2]),       # on the floor
         (yaw(-1.0), [0.6, 0.35, 0.1], [0.2, 0.5, 0.4])]      # floating 10 cm above it
POSE = np.array([[1.0, 0, 0, 0.2], [0, -1, 0, 0.8], [0, 0, -1, 1.8], [0, 0, 0, 1]])


def corners(rot, c, s):
    return np.asarray(corners_from_box(np.asarray(rot), np.asarray(c), np.asarray(s)))[1:]


def to_cam(world, pose=POSE):
    return (world - pose[:3, 3]) @ pose[:3, :3]


def to_world(cam, pose=POSE):
    return cam @ pose[:3, :3].T + pose[:3, 3]


def perturbed(rng, rot, c, s, n):
    out = []
    for _ in range(n):
        sign = rng.choice([-1.0, 1.0], 3)
        c2 = np.asarray(c) + np.asarray(rot) @ (sign * rng.uniform(0.05, 0.15, 3) * s)
        s2 = np.asarray(s) * np.exp(rng.choice([-1.0, 1.0], 3) * rng.uniform(0.05, 0.15, 3))
        r2 = yaw(np.deg2rad(rng.choice([-1, 1]) * rng.uniform(5, 10))) @ rot
        out.append(corners(r2, c2, s2))
    return np.stack(out)


@pytest.mark.parametrize("criterion", ["transmittance", "density"])
def test_perturbed_boxes_snap_back_near_exactly(criterion):
    field = BoxDensityField(BOXES, floor=0.0)
    rng = np.random.default_rng(0)
    starts, gts = [], []
    for rot, c, s in BOXES:
        starts.append(perturbed(rng, rot, c, s, 4))
        gts.append(np.repeat(corners(rot, c, s)[None], 4, 0))
    starts, gts = np.concatenate(starts), np.concatenate(gts)
    ref, info = refine_boxes(field, to_cam(starts), POSE, RefineConfig(criterion=criterion),
                             return_info=True)
    before = np.asarray(iou_3d(starts, gts))
    after = np.asarray(iou_3d(to_world(ref), gts))
    assert before.max() < 0.8
    assert after.min() > 0.98 and after.mean() > 0.99, after
    assert info["accepted"].all()
    assert info["on_floor"][:4].all() and not info["on_floor"][4:].any()


def test_correct_boxes_stay_correct():
    field = BoxDensityField(BOXES, floor=0.0)
    gts = np.stack([corners(*b) for b in BOXES])
    for criterion in ("transmittance", "density"):
        ref = refine_boxes(field, to_cam(gts), POSE, RefineConfig(criterion=criterion))
        assert np.asarray(iou_3d(to_world(ref), gts)).min() > 0.995
        # the corner order (object axes) is kept: corner k stays near corner k
        assert np.abs(to_world(ref) - gts).max() < 0.01


def test_box_in_empty_space_is_returned_unchanged():
    field = BoxDensityField(BOXES, floor=None)
    lost = corners(yaw(0.3), [3.0, 1.0, -2.0], [0.2, 0.3, 0.4])[None]
    ref, info = refine_boxes(field, to_cam(lost), POSE, return_info=True)
    assert not info["accepted"][0]
    np.testing.assert_allclose(to_world(ref), lost, atol=1e-9)


def test_neighbour_is_not_absorbed():
    # two boxes 4 cm apart: an oversized box on A reaches into B's margin but stays on A
    a = (yaw(0.0), [0.0, 0.15, 0.0], [0.3, 0.3, 0.3])
    b = (yaw(0.0), [0.34, 0.15, 0.0], [0.3, 0.3, 0.3])
    field = BoxDensityField([a, b], floor=0.0)
    start = corners(yaw(np.deg2rad(6)), [0.03, 0.16, 0.01], [0.34, 0.33, 0.32])[None]
    ref = to_world(refine_boxes(field, to_cam(start), POSE))
    assert float(iou_3d(ref, corners(*a)[None])[0]) > 0.98
    assert float(iou_3d(ref, corners(*b)[None])[0]) == 0.0


def test_a_part_cut_off_by_the_threshold_stays_part_of_the_object():
    """A laptop-like object: a base and a thin lid 1.5 cm above its back edge (apart in the
    occupancy grid, the lid a sixth of the base's volume). The lid lies inside the box, so it
    is kept (``keep_inside``); by size alone (``keep_fraction``) it was dropped, and the box
    without it failed the safeguards and stayed as it started."""
    rot = yaw(0.3)
    base = (rot, [0.0, 0.025, 0.0], [0.3, 0.05, 0.25])
    lid = (rot, rot @ np.array([0.0, 0.0, -0.12]) + np.array([0.0, 0.165, 0.0]), [0.3, 0.2, 0.01])
    field = BoxDensityField([base, lid], floor=0.0)
    gt = corners(rot, [0.0, 0.1325, 0.0], [0.3, 0.265, 0.25])[None]
    start = corners(yaw(0.3 + np.deg2rad(4)), [0.01, 0.14, 0.01], [0.32, 0.25, 0.27])[None]
    assert float(iou_3d(start, gt)[0]) < 0.8
    whole = to_world(refine_boxes(field, to_cam(start), POSE))
    assert float(iou_3d(whole, gt)[0]) > 0.95
    by_size = to_world(refine_boxes(field, to_cam(start), POSE, RefineConfig(keep_inside=None)))
    assert float(iou_3d(by_size, gt)[0]) < 0.8


@pytest.mark.parametrize("degrees", [25.0, 44.0])
def test_a_yaw_far_off_is_found(degrees):
    """The coarse pass searches 45 degrees either way: every orientation of a box's
    footprint. A start 44 degrees off ends as near as one 25 degrees off; the earlier 15
    degrees reached only the latter."""
    b = (yaw(0.5), [0.1, 0.15, 0.0], [0.07, 0.3, 0.22])
    field = BoxDensityField([b], floor=0.0)
    gt = corners(*b)[None]
    start = corners(yaw(0.5 + np.deg2rad(degrees)), [0.11, 0.15, 0.01],
                    [0.075, 0.31, 0.23])[None]
    ref = to_world(refine_boxes(field, to_cam(start), POSE))
    assert float(iou_3d(ref, gt)[0]) > 0.98
    narrow = to_world(refine_boxes(field, to_cam(start), POSE, RefineConfig(yaw_range=(15.0, 2.0))))
    assert (float(iou_3d(narrow, gt)[0]) > 0.98) == (degrees < 30)


def test_iters_zero_only_fits_the_boxes():
    field = BoxDensityField(BOXES)
    start = perturbed(np.random.default_rng(1), *BOXES[0], 2)
    ref = refine_boxes(field, to_cam(start), POSE, RefineConfig(iters=0))
    np.testing.assert_allclose(to_world(ref), start, atol=1e-9)
    with pytest.raises(NerfLocBenchError):
        refine_boxes(field, np.zeros((2, 5, 3)), POSE)
    assert refine_boxes(field, np.zeros((0, 8, 3)), POSE).shape == (0, 8, 3)


def test_refine_predictions_on_a_bench(tmp_path):
    from nerflocbench.dataset.reader import open_shard
    from fixtures.fake_bench import make_fake_bench
    from nerflocbench.evaluation.predictions import read_predictions, write_predictions
    bench = make_fake_bench(tmp_path / "b", clips=1, views=2, seed=4)
    import json
    entry = json.loads((bench / "manifest.json").read_text())["shards"][0]
    with open_shard(bench / entry["file"]) as sh:
        poses = sh["views/cam_to_world"][()]
        gt_cam = sh["views/gt_corners"][()][:, :, 1:]          # (V, O, 8, 3)
    gt_world = gt_cam[0] @ poses[0][:3, :3].T + poses[0][:3, 3]
    boxes = []
    for g in gt_world:
        rot, c, s = (x[0] for x in box_from_corners(g[None]))
        boxes.append((rot, c, s))
    views = [{"shard": entry["clip_id"], "view": 1, "boxes": []}]
    rng = np.random.default_rng(2)
    starts = np.concatenate([perturbed(rng, *b, 1) for b in boxes])
    st_cam = to_cam(starts, poses[1])
    views[0]["boxes"] = [{"corners": (c + 0.01).tolist(), "fitted_corners": c.tolist(),
                          "category": "cup", "score": 0.9} for c in st_cam]
    with pytest.raises(NerfLocBenchError, match="no fitted field"):
        refine_predictions(views, bench)
    stem = entry["file"].split("/")[-1][:-3]
    save_field(BoxDensityField(boxes), bench / "fields" / stem)
    # the fake world's up is the camera's -y; its boxes are upright about y either way. Its
    # two cameras leave faces unseen that the analytic field does hold: measured (the
    # default keeps an unseen face from shrinking a box below its start: below)
    exact = RefineConfig(ground=False, unseen_faces="measure")
    out = refine_predictions(views, bench, config=exact)
    hidden_any = 0
    assert len(out) == 1 and out[0]["view"] == 1 and out[0]["shard"] == entry["clip_id"]
    for b_in, b_out, g in zip(views[0]["boxes"], out[0]["boxes"], gt_cam[1]):
        assert b_out["refined"] is True and b_out["raw_corners"] == b_in["corners"]
        assert b_out["corners"] == b_out["fitted_corners"]    # the refined box is what is scored
        assert b_out["category"] == "cup" and b_out["raw_score"] == 0.9
        # each side face no camera saw lowers the score by unseen_score (counted here anew)
        from nerflocbench.evaluation.refine.box import Box
        from nerflocbench.evaluation.refine.unseen import face_seen
        box = Box(to_world(np.asarray(b_out["corners"]), poses[1]), np.array([0.0, 1, 0]), True)
        hidden = sum(not face_seen(box, ax, sg, poses[:, :3, 3], 10.0)
                     for ax in range(3) if ax != box.v for sg in (-1.0, 1.0))
        assert b_out["hidden_faces"] == hidden
        assert b_out["score"] == pytest.approx(0.9 * exact.unseen_score ** hidden, rel=1e-12)
        hidden_any += hidden
        fitted = np.asarray(b_out["fitted_corners"])
        assert fitted.shape == (8, 3)
        assert float(iou_3d(fitted[None], g[None])[0]) > 0.98
        assert float(iou_3d(np.asarray(b_in["fitted_corners"])[None], g[None])[0]) < 0.85
    assert hidden_any > 0                                  # the rescoring was exercised
    assert "refined" not in views[0]["boxes"][0]          # the input is not modified
    twice = refine_predictions(out, bench, config=exact)    # refined again: not lowered twice
    assert [b["score"] for b in twice[0]["boxes"]] == [b["score"] for b in out[0]["boxes"]]
    assert ([b["raw_corners"] for b in twice[0]["boxes"]]
            == [b["corners"] for b in views[0]["boxes"]])
    plain = refine_predictions(views, bench, config=dataclasses.replace(exact, unseen_score=1.0))
    assert [b["score"] for b in plain[0]["boxes"]] == [0.9] * len(boxes)
    assert [b["corners"] for b in plain[0]["boxes"]] == [b["corners"] for b in out[0]["boxes"]]
    # by default the shard's observation views are the cameras: no box ends smaller than
    # unseen_min of its start along an axis with an unseen face
    from nerflocbench.evaluation.refine.box import Box
    from nerflocbench.evaluation.refine.unseen import face_seen
    floor_cfg = RefineConfig(ground=False)
    floor = refine_predictions(views, bench, config=floor_cfg)
    up = np.array([0.0, 1.0, 0.0])
    grown = 0
    for b_in, b_out in zip(views[0]["boxes"], floor[0]["boxes"]):
        start = Box(to_world(np.asarray(b_in["fitted_corners"]), poses[1]), up, True)
        box = Box(to_world(np.asarray(b_out["corners"]), poses[1]), up, True)
        for axis in range(3):
            if axis == box.v or all(face_seen(box, axis, sg, poses[:, :3, 3], 10.0)
                                    for sg in (-1.0, 1.0)):
                continue
            k = int(np.argmax(np.abs(start.frame.T @ box.frame[:, axis])))
            assert box.half[axis] >= floor_cfg.unseen_min * start.half[k] - 1e-6
            grown += 1
    assert grown > 0
    write_predictions(tmp_path / "p.json", out)           # still the shared format
    assert len(read_predictions(tmp_path / "p.json")[0]["boxes"]) == len(boxes)

    # the same refinement against a field kept outside the bench (--refine-fields): the
    # bench's own field is now an empty room, so only the other folder's can snap the boxes
    other = tmp_path / "sharper"
    with pytest.raises(NerfLocBenchError, match="no fitted field at .*sharper"):
        refine_predictions(views, bench, fields_dir=other)
    save_field(BoxDensityField(boxes), other / stem)
    save_field(BoxDensityField([]), bench / "fields" / stem)
    empty = refine_predictions(views, bench, config=exact)  # unchanged
    np.testing.assert_allclose(empty[0]["boxes"][0]["corners"],
                               views[0]["boxes"][0]["fitted_corners"], atol=1e-9)
    again = refine_predictions(views, bench, config=exact, fields_dir=other)
    assert [b["corners"] for b in again[0]["boxes"]] == [b["corners"] for b in out[0]["boxes"]]
    # a field whose fit saw other cameras (other scene bounds) is refused
    import json as _json
    bounds = [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]
    (bench / "fields" / stem / "metrics.json").write_text(_json.dumps({"bounds": bounds}))
    (other / stem / "metrics.json").write_text(_json.dumps({"bounds": bounds}))
    refine_predictions(views, bench, config=RefineConfig(ground=False), fields_dir=other)
    (other / stem / "metrics.json").write_text(_json.dumps({"bounds": [[-2.0, -1, -1], [1, 1, 1]]}))
    with pytest.raises(NerfLocBenchError, match="not a fit of this capture"):
        refine_predictions(views, bench, fields_dir=other)


class SoftBoxField(GreyField):
    """A blurred, faint box (as fitted NeRFs make them): sigma = ``peak`` x prod_i
    sigmoid((h_i - |q_i|) / ``blur``) /m, whose half-maximum iso-surface is the box."""

    def __init__(self, rot, centre, size, peak=30.0, blur=0.006):
        super().__init__()
        self.rot, self.centre, self.half = np.asarray(rot), np.asarray(centre), np.asarray(size) / 2
        self.peak, self.blur = peak, blur

    def density(self, xyz):
        q = (xyz - torch.as_tensor(self.centre, dtype=xyz.dtype)) @ torch.as_tensor(
            self.rot, dtype=xyz.dtype)
        s = torch.sigmoid((torch.as_tensor(self.half, dtype=xyz.dtype) - q.abs()) / self.blur)
        return self.peak * s.prod(-1)



def test_faint_blurred_box_is_found_at_its_half_maximum():
    rot, c, s = yaw(0.7), np.array([0.1, 0.2, -0.1]), np.array([0.25, 0.2, 0.15])
    field = SoftBoxField(rot, c, s)
    gts = np.repeat(corners(rot, c, s)[None], 4, 0)
    starts = perturbed(np.random.default_rng(5), rot, c, s, 4)
    ref = to_world(refine_boxes(field, to_cam(starts), POSE, RefineConfig(ground=False)))
    before, after = np.asarray(iou_3d(starts, gts)), np.asarray(iou_3d(ref, gts))
    assert before.max() < 0.8 and after.min() > 0.95, (before, after)
    # an absolute threshold of 69 /m is above this field's peak: nothing is found, boxes kept
    kept = to_world(refine_boxes(field, to_cam(starts), POSE,
                                 RefineConfig(ground=False, relative_threshold=None)))
    np.testing.assert_allclose(kept, starts, atol=1e-9)


class FittedLikeField(GreyField):
    """What CPU-fitted NeRFs make of a box on a floor: each face is a blurred shell whose
    density differs per face (``shell`` (6,) /m for -x, +x, -y, +y, -z, +z; ramp ``blur`` m
    wide, half value on the face), a fainter interior (``interior`` /m beyond 2 cm inside),
    and a thin, faint floor layer (``floor_sigma`` /m, 1 cm thick, top at y = 0) everywhere
    but under the box (never seen)."""

    def __init__(self, rot, centre, size, shell=(40, 150, 30, 90, 60, 120), interior=15.0,
                 blur=0.01, floor_sigma=7.0):
        super().__init__()
        self.rot, self.centre, self.half = np.asarray(rot), np.asarray(centre), np.asarray(size) / 2
        self.shell = torch.as_tensor(shell, dtype=torch.float64)
        self.interior, self.blur, self.floor_sigma = interior, blur, floor_sigma

    def density(self, xyz):
        x = xyz.double()
        q = (x - torch.as_tensor(self.centre)) @ torch.as_tensor(self.rot)
        d = q.abs() - torch.as_tensor(self.half)                  # per axis, > 0 outside
        axis = d.argmax(-1)
        dist = d.max(-1).values                                   # ~ signed distance (boxy)
        side = (q.gather(-1, axis[..., None])[..., 0] > 0).long()
        shell = self.shell[2 * axis + side]
        ramp = torch.clamp(0.5 - dist / self.blur, 0.0, 1.0)
        sig = torch.where(dist < -0.02, torch.full_like(dist, self.interior), shell * ramp)
        layer = (x[..., 1] <= 0.0) & (x[..., 1] > -0.01)
        under = (d[..., 0] < 0) & (d[..., 2] < 0)
        sig = torch.where(layer & ~under, torch.full_like(sig, self.floor_sigma), sig)
        return sig.to(xyz.dtype)



def test_fitted_like_box_faces_and_faint_floor():
    # faces of unequal density defeat one threshold for the whole box (the occupied rule);
    # each face's own profile finds it, and the bottom goes onto the faint floor's top
    rot, c, s = yaw(0.5), np.array([0.05, 0.12, -0.1]), np.array([0.22, 0.24, 0.12])
    field = FittedLikeField(rot, c, s)
    gts = np.repeat(corners(rot, c, s)[None], 6, 0)
    starts = perturbed(np.random.default_rng(7), rot, c, s, 6)
    ref, info = refine_boxes(field, to_cam(starts), POSE, return_info=True)
    before, after = np.asarray(iou_3d(starts, gts)), np.asarray(iou_3d(to_world(ref), gts))
    assert before.max() < 0.8 and after.min() > 0.97, (before, after)
    assert info["on_floor"].all()
    bottoms = to_world(ref)[:, :, 1].min(1)
    np.testing.assert_allclose(bottoms, 0.0, atol=0.004)
    old = to_world(refine_boxes(field, to_cam(starts), POSE, RefineConfig(faces="occupied")))
    assert np.asarray(iou_3d(old, gts)).mean() < after.mean() - 0.04
    with pytest.raises(NerfLocBenchError, match="faces"):
        RefineConfig(faces="other")
    with pytest.raises(NerfLocBenchError, match="criterion"):
        RefineConfig(criterion="other")


def test_small_offset_boxes_are_regrown():
    # boxes predicted too small and off centre (IoU ~0.35, as tiny models' boxes): the coarse
    # search grows around them until the object no longer reaches its boundary
    field = BoxDensityField(BOXES, floor=0.0)
    rng = np.random.default_rng(3)
    starts, gts = [], []
    for rot, c, s in BOXES:
        for _ in range(4):
            sign = rng.choice([-1.0, 1.0], 3)
            c2 = np.asarray(c) + np.asarray(rot) @ (sign * rng.uniform(0.15, 0.25, 3) * s)
            s2 = np.asarray(s) * np.exp(-rng.uniform(0.25, 0.4, 3))
            starts.append(corners(yaw(np.deg2rad(rng.uniform(-12, 12))) @ rot, c2, s2))
            gts.append(corners(rot, c, s))
    starts, gts = np.stack(starts), np.stack(gts)
    before = np.asarray(iou_3d(starts, gts))
    assert before.max() < 0.45
    after = np.asarray(iou_3d(to_world(refine_boxes(field, to_cam(starts), POSE)), gts))
    assert after.min() > 0.97, after
    once = np.asarray(iou_3d(to_world(refine_boxes(field, to_cam(starts), POSE,
                                                   RefineConfig(grow=0))), gts))
    assert once.min() < 0.9, once                      # without regrowing some stay short


class FaintBaseField(GreyField):
    """A box standing on a floor slab (top at y = 0) whose lower ``base`` metres are
    ``faint`` x as dense as the rest (a bottle's dark base), or empty (``faint`` = 0: a box
    floating above the floor)."""

    def __init__(self, rot, centre, size, base=0.08, faint=0.3, density=1e5):
        super().__init__()
        self.rot, self.centre, self.half = np.asarray(rot), np.asarray(centre), np.asarray(size) / 2
        self.base, self.faint, self.value = base, faint, density

    def density(self, xyz):
        x = xyz.double()
        q = (x - torch.as_tensor(self.centre)) @ torch.as_tensor(self.rot)
        inside = (q.abs() <= torch.as_tensor(self.half)).all(-1)
        low = x[..., 1] < self.centre[1] - self.half[1] + self.base
        sig = torch.where(inside, torch.full_like(q[..., 0], self.value), torch.zeros_like(q[..., 0]))
        sig = torch.where(inside & low, sig * self.faint, sig)
        slab = (x[..., 1] <= 0.0) & (x[..., 1] > -0.05)
        return torch.where(slab, torch.full_like(sig, self.value), sig).to(xyz.dtype)


def test_faint_base_rests_on_the_floor_an_empty_gap_does_not():
    rot, c, s = yaw(0.3), np.array([0.0, 0.15, 0.0]), np.array([0.08, 0.30, 0.08])
    start = corners(rot, c + [0.004, 0.01, -0.003], s * [1.05, 0.95, 1.05])[None]
    gt = corners(rot, c, s)[None]
    # the base is below the search's threshold; the gap under the dense part holds matter
    ref, info = refine_boxes(FaintBaseField(rot, c, s), to_cam(start), POSE, return_info=True)
    assert info["on_floor"][0]
    assert abs(to_world(ref)[0, :, 1].min()) < 0.003
    assert float(iou_3d(to_world(ref), gt)[0]) > 0.95
    # the same dense part with nothing under it stays where the matter is
    ref, info = refine_boxes(FaintBaseField(rot, c, s, faint=0.0), to_cam(start), POSE,
                             return_info=True)
    assert not info["on_floor"][0]
    assert abs(to_world(ref)[0, :, 1].min() - 0.08) < 0.003


def test_a_face_no_camera_saw_does_not_collapse_the_box():
    """A cereal box's far face, never seen, is missing from the fitted field (only the 2 cm
    behind the seen face hold density): snapped to the field, the 6 cm thin side collapses
    to 2 cm; with the capture's cameras (all in front of the near face) the unseen face moves
    out to the start's size (``unseen_min`` 1; 0.8 of it with 0.8) and the seen face stays
    where the field puts it."""
    rot, c, s = yaw(0.4), np.array([0.1, 0.15, -0.1]), np.array([0.06, 0.3, 0.2])
    near = c - rot[:, 0] * 0.02                        # the field's slab: x in [-3, -1] cm
    field = SoftBoxField(rot, near, np.array([0.02, 0.3, 0.2]), blur=0.002)
    gt = corners(rot, c, s)
    start = corners(rot, c + rot[:, 0] * 0.005, s * np.array([1.1, 1.0, 1.0]))[None]
    cams = []
    for z in (-0.8, 0.0, 0.8):                          # all on the -x side of the box
        pose = np.eye(4)
        pose[:3, 3] = c + rot @ np.array([-1.2, 0.5, z])
        cams.append(pose)
    cfg = RefineConfig(ground=False, unseen_min=1.0)
    measured = to_world(refine_boxes(field, to_cam(start), POSE, cfg))
    kept, info = refine_boxes(field, to_cam(start), POSE, cfg, cameras=np.stack(cams),
                              return_info=True)
    kept, measured = to_world(kept)[0], measured[0]
    thin = lambda b: float(box_from_corners(b[None])[2][0].min())
    assert thin(measured) == pytest.approx(0.02, abs=0.004)
    assert thin(kept) == pytest.approx(0.066, abs=0.001)          # the start's 6.6 cm
    assert info["unseen_faces"].tolist() == [1]
    assert info["hidden_faces"].tolist() == [1]        # the +x face; the other three are seen
    default = to_world(refine_boxes(field, to_cam(start), POSE, RefineConfig(ground=False),
                                    cameras=np.stack(cams)))[0]
    assert thin(default) == pytest.approx(RefineConfig().unseen_min * 0.066, abs=0.001)
    # the seen (-x) face is the field's, i.e. the true one
    lo = lambda b: float(((b - c) @ rot[:, 0]).min())
    assert lo(kept) == pytest.approx(-0.03, abs=0.002)
    assert float(iou_3d(kept[None], gt[None])[0]) > 0.85 > 0.4 > float(
        iou_3d(measured[None], gt[None])[0])
    same = to_world(refine_boxes(field, to_cam(start), POSE,
                                 RefineConfig(ground=False, unseen_faces="measure"),
                                 cameras=np.stack(cams)))[0]
    np.testing.assert_allclose(same, measured, atol=1e-9)
    part = to_world(refine_boxes(field, to_cam(start), POSE, RefineConfig(ground=False,
                                 unseen_min=0.8), cameras=np.stack(cams)))[0]
    assert thin(part) == pytest.approx(0.8 * 0.066, abs=0.001)
    assert lo(part) == pytest.approx(-0.03, abs=0.002)
    # a box that an unseen face makes larger than it started is measured as before (the
    # field holds the whole box; the start is 10 % too thin)
    whole = SoftBoxField(rot, c, s, blur=0.002)
    small = to_cam(corners(rot, c, s * np.array([0.9, 1.0, 1.0]))[None])
    grown = refine_boxes(whole, small, POSE, cfg, cameras=np.stack(cams))
    np.testing.assert_allclose(grown, refine_boxes(whole, small, POSE, cfg), atol=1e-12)
    assert thin(to_world(grown)[0]) == pytest.approx(0.06, abs=0.002)
    with pytest.raises(NerfLocBenchError, match="unseen_faces"):
        RefineConfig(unseen_faces="other")
    for bad in ({"unseen_min": 1.5}, {"unseen_min": -0.1}, {"seen_elevation": 90.0},
                {"unseen_score": 0.0}, {"unseen_score": 1.2}, {"keep_inside": 0.0},
                {"keep_inside": 1.5}):
        with pytest.raises(NerfLocBenchError, match=next(iter(bad))) as e:
            RefineConfig(**bad)
        assert "\n" not in str(e.value)


def test_refine_config_documents_every_option():
    """Each RefineConfig field has its own docstring, and refine_boxes takes the config, not
    the options one by one."""
    import ast
    import dataclasses
    import inspect

    from nerflocbench.evaluation.refine import config as config_mod

    tree = ast.parse(inspect.getsource(config_mod))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "RefineConfig")
    documented = set()
    for stmt, nxt in zip(cls.body, cls.body[1:]):
        if isinstance(stmt, ast.AnnAssign) and isinstance(nxt, ast.Expr) and \
                isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
            documented.add(stmt.target.id)
    fields = {f.name for f in dataclasses.fields(RefineConfig)}
    assert len(fields) >= 20 and fields == documented, fields ^ documented
    assert list(inspect.signature(refine_boxes).parameters) == [
        "field", "corners_cam", "cam_to_world", "config", "return_info", "cameras"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        RefineConfig().iters = 3
