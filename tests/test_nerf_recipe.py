"""The real-capture recipe's parts (issue 28): valid-pixel masks, per-frame appearance, pose
refinement, the held-out protocols; each on the toy scene or on exact toy inputs."""

import cv2
import numpy as np
import pytest
import torch

from nerflocbench.nerf import fit_clip
from nerflocbench.nerf.appearance import AffineAppearance, apply_affine, fit_affine
from nerflocbench.nerf.field import GridField, gather, trilinear_corners
from nerflocbench.nerf.fit import load_masks, load_views
from nerflocbench.nerf.heldout import heldout_pixels, psnr
from nerflocbench.nerf.render import render_image
from nerflocbench.nerf.heldout import align_frame, fit_pixels, half_pixels
from nerflocbench.nerf.pose_refine import PoseCorrections, pose_errors, so3_exp
from nerflocbench.io.clip import frames_from_arrays
from fixtures.toyscene import make_toy_clip

FAST = dict(seed=0, device="cpu", threads=1, progress=False)


def _rotated(c2w, axis, degrees, shift=np.zeros(3)):
    out = np.array(c2w, dtype=np.float64, copy=True)
    rot = cv2.Rodrigues(np.asarray(axis, np.float64) / np.linalg.norm(axis)
                        * np.deg2rad(degrees))[0]
    out[:3, :3] = rot @ out[:3, :3]
    out[:3, 3] += shift
    return out


# ----------------------------------------------------------------------------- building blocks
def test_so3_exp_is_rodrigues_and_smooth_at_zero():
    rng = np.random.default_rng(0)
    omega = rng.normal(size=(5, 3)) * np.array([[1e-6], [1e-3], [0.1], [1.0], [2.5]])
    got = so3_exp(torch.tensor(omega, dtype=torch.float64)).numpy()
    for w, r in zip(omega, got):
        assert np.allclose(r, cv2.Rodrigues(w.reshape(3, 1))[0], atol=1e-12)
    w = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    so3_exp(w)[0, 2, 1].backward()            # d R[2, 1] / d omega_x = 1 at zero
    assert torch.allclose(w.grad, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))


def test_gather_weight_gradient_matches_autograd_of_indexing():
    torch.manual_seed(0)
    grid = torch.randn(5 ** 3, 4, dtype=torch.float64)
    g = (torch.rand(7, 3, dtype=torch.float64) * 4).requires_grad_(True)
    idx, w = trilinear_corners(g, 5)
    a = gather(grid, idx, w)
    ref = (grid[idx] * w.unsqueeze(-1)).sum(dim=1)
    up = torch.randn_like(a)
    ga, = torch.autograd.grad((a * up).sum(), g, retain_graph=True)
    gr, = torch.autograd.grad((ref * up).sum(), g)
    assert torch.allclose(a, ref) and torch.allclose(ga, gr) and ga.abs().sum() > 0


def test_rays_with_gradients_render_the_same_colours():
    clip = make_toy_clip(0, num_frames=4, width=24, height=32)
    from nerflocbench.nerf import scene_bounds
    lo, hi = scene_bounds(clip)
    field = GridField((lo + hi) / 2, (hi - lo) / 2, res=24)
    with torch.no_grad():
        field.grid.add_(torch.randn_like(field.grid, generator=torch.Generator().manual_seed(1)))
    field.update_occupancy()
    from nerflocbench.nerf.render import view_rays
    o, d, _ = view_rays(clip.intrinsics[0], clip.cam_to_world[0], 32, 24)
    o, d = torch.from_numpy(o), torch.from_numpy(d)
    plain = field.render_rays(o, d)["color"]
    corr = PoseCorrections(1, 1.0)
    oc, dc = corr(o, d, torch.zeros(len(o), dtype=torch.long))
    moving = field.render_rays(oc, dc)["color"]
    assert torch.allclose(plain, moving, atol=1e-5)
    moving.sum().backward()
    assert corr.delta.grad is not None and corr.delta.grad.abs().sum() > 0


def test_fit_affine_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    c = torch.tensor(rng.uniform(0, 1, (500, 3)), dtype=torch.float32)
    m = torch.tensor([[1.2, 0.05, 0.0, -0.03], [0.0, 0.9, 0.02, 0.01], [0.03, 0.0, 1.1, 0.02]])
    got = fit_affine(c, apply_affine(m, c), ridge=0.0)
    assert torch.allclose(got, m, atol=1e-5)


def test_appearance_starts_at_identity_and_keeps_a_mean_of_identity():
    app = AffineAppearance(3)
    c = torch.rand(6, 3)
    f = torch.tensor([0, 1, 2, 0, 1, 2])
    assert torch.equal(app(c, f), c)
    with torch.no_grad():
        app.weight.add_(torch.randn_like(app.weight))
    eye = torch.eye(3, 4)
    assert torch.allclose(app.transforms().mean(dim=0), eye, atol=1e-6)


# ----------------------------------------------------------------------------- valid-pixel masks
def _masked_clip(garbage: int):
    """The toy clip with a 6-pixel border of every frame marked invalid and painted with
    ``garbage``-seeded noise (as an undistortion border would be black)."""
    clip = make_toy_clip(2, num_frames=10, width=48, height=64)
    valid = np.zeros((64, 48), bool)
    valid[6:-6, 6:-6] = True
    rng = np.random.default_rng(garbage)
    frames = []
    for i in range(clip.num_frames):
        fr = clip.frame(i).copy()
        fr[~valid] = rng.integers(0, 256, (int((~valid).sum()), 3))
        frames.append(fr)
    clip.frame_reader = frames_from_arrays(frames)
    clip.valid_mask = lambda i: valid
    return clip


def test_masked_pixels_never_reach_the_loss_nor_the_psnr():
    """Two clips that differ only in their invalid pixels fit to the same field and score the
    same PSNR, bit for bit; without the masks (valid_mask off) the fits differ."""
    a, b = _masked_clip(1), _masked_clip(2)
    fa = fit_clip(a, "tiny", iterations=12, **FAST)
    fb = fit_clip(b, "tiny", iterations=12, **FAST)
    assert torch.equal(fa.field.grid, fb.field.grid)
    assert fa.metrics["psnr_heldout"] == fb.metrics["psnr_heldout"]
    assert 0 < fa.metrics["valid_pixel_fraction"] < 1
    ua = fit_clip(a, "tiny", iterations=12, valid_mask=False, **FAST)
    ub = fit_clip(b, "tiny", iterations=12, valid_mask=False, **FAST)
    assert not torch.equal(ua.field.grid, ub.field.grid)
    # scoring skips the invalid pixels whatever the training did
    assert ua.metrics["psnr_heldout"] != fa.metrics["psnr_heldout"]


def test_masks_are_resized_conservatively_and_subsets_drawn_inside():
    clip = make_toy_clip(0, num_frames=2, width=48, height=64)
    full = np.ones((64, 48), bool)
    full[:, :5] = False                   # 5 of 48 columns: the 2nd column of 24 is mixed
    clip.valid_mask = lambda i: full
    m = load_masks(clip, 24, 32)
    assert m.shape == (2, 32, 24) and not m[:, :, :3].any() and m[:, :, 3:].all()
    sub = heldout_pixels(0, 32, 24, 100, valid=m[0])
    assert len(sub) == 100 and m[0].reshape(-1)[sub].all()
    assert load_masks(make_toy_clip(0, num_frames=2, width=48, height=64), 24, 32) is None


def test_a_nerfstudio_scene_exposes_the_undistortion_border(tmp_path):
    """read_nerfstudio's valid_mask: False exactly where undistortion had no (whole) source."""
    import json
    img = np.full((40, 30, 3), 200, np.uint8)
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "a.png"), img)
    meta = {"fl_x": 30.0, "fl_y": 30.0, "cx": 15.0, "cy": 20.0, "w": 30, "h": 40, "k1": 0.2,
            "k2": 0.0, "p1": 0.0, "p2": 0.0,
            "frames": [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist()}]}
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    from nerflocbench.io.nerfstudio import read_nerfstudio
    clip = read_nerfstudio(tmp_path)
    mask, frame = clip.valid_mask(0), clip.frame(0)
    assert mask.shape == (40, 30) and 0 < mask.mean() < 1
    assert (frame[mask] == 200).all() and (frame[~mask] < 200).all()


# ----------------------------------------------------------------------------- appearance
def test_appearance_recovers_known_per_frame_gains():
    """Training frames darkened or brightened by known gains: the learned transforms' ratios
    match them, and the held-out frames (true colours) render closer than without."""
    clip = make_toy_clip(3, num_frames=18, width=48, height=64)
    gains = np.where(np.arange(18) % 2 == 0, 0.8, 1.15)
    gains[::8] = 1.0                       # the held-out frames 0, 8, 16 keep their colours
    frames = [np.clip(clip.frame(i) * gains[i] + 0.5, 0, 255).astype(np.uint8)
              for i in range(18)]
    clip.frame_reader = frames_from_arrays(frames)
    quick = dict(iterations=70, batch_rays=1024, lr_appearance=2e-2, **FAST)
    on = fit_clip(clip, "tiny", appearance=True, **quick)
    off = fit_clip(clip, "tiny", **quick)
    tr = on.appearance.transforms().detach().numpy()
    # each frame's gain on a mid grey (the transform's A and b together)
    gain_seen = np.array([(t[:, :3] @ np.full(3, 0.5) + t[:, 3]).mean() / 0.5 for t in tr])
    g = gains[on.train_indices]
    ratio = gain_seen[g > 1].mean() / gain_seen[g < 1].mean()
    assert abs(ratio - 1.15 / 0.8) < 0.1, ratio
    assert on.metrics["psnr_heldout"] > off.metrics["psnr_heldout"] + 1.0, (
        on.metrics["psnr_heldout"], off.metrics["psnr_heldout"])


# ----------------------------------------------------------------------------- pose refinement
def test_pose_refinement_corrects_a_known_perturbation():
    """Training poses turned by 1.5 degrees about random axes: refinement brings them back
    (median error at least a third smaller)."""
    clip = make_toy_clip(0, num_frames=16, width=48, height=64)
    true = np.array(clip.cam_to_world, copy=True)
    rng = np.random.default_rng(5)
    bad = true.copy()
    for i in range(len(bad)):
        if i % 8:                         # training frames only: the held-out ones stay exact
            bad[i] = _rotated(true[i], rng.normal(size=3), 1.5)
    clip.cam_to_world = bad
    on = fit_clip(clip, "tiny", iterations=100, batch_rays=1024, pose_refine=True,
                  pose_start=20, lr_pose=4e-3, **FAST)
    idx = on.train_indices
    before = np.median(pose_errors(bad[idx], true[idx])[0])
    after = np.median(pose_errors(on.poses.corrected(bad[idx]), true[idx])[0])
    assert after < before * 2 / 3, (before, after)
    assert on.metrics["pose_correction_deg"][0] > 0.5       # reported: how far they moved


def test_pose_refinement_is_deterministic():
    clip = make_toy_clip(1, num_frames=12, width=32, height=40)
    kw = dict(iterations=15, batch_rays=1024, pose_refine=True, pose_start=5, appearance=True)
    a = fit_clip(clip, "tiny", **kw, **FAST)
    b = fit_clip(clip, "tiny", **kw, **FAST)
    assert torch.equal(a.field.grid, b.field.grid)
    assert torch.equal(a.poses.delta, b.poses.delta) and a.poses.delta.abs().sum() > 0
    assert torch.equal(a.appearance.weight, b.appearance.weight)


# ----------------------------------------------------------------------------- held-out protocols
@pytest.fixture(scope="module")
def toy_fit():
    clip = make_toy_clip(0, num_frames=16, width=90, height=120)
    return clip, fit_clip(clip, "tiny", iterations=100, batch_rays=1024, **FAST)


def test_aligned_protocol_splits_the_frame_and_recovers_a_pose(toy_fit):
    clip, res = toy_fit
    valid = np.ones((120, 90), bool)
    left = fit_pixels(8, valid, 1024)
    assert len(left) == 1024 and (left % 90 < 45).all()
    assert not (half_pixels(valid, "left") & half_pixels(valid, "right")).any()
    images, ks = load_views(clip, 90, 120)
    true = clip.cam_to_world[8]
    bad = _rotated(true, [0.3, 1.0, -0.2], 1.0)
    fit = align_frame(res.field, ks[8], bad, images[8], valid, 8, steps=30, rays=1024,
                      scale=1.1)
    err0 = pose_errors(bad[None], true[None])[0][0]
    err1 = pose_errors(fit["c2w"][None], true[None])[0][0]
    assert err1 < 0.6 * err0, (err0, err1)
    before = psnr(render_image(res.field, ks[8], bad, 120, 90)["color"], images[8])
    after = psnr(render_image(res.field, ks[8], fit["c2w"], 120, 90)["color"], images[8])
    assert after > before + 0.5, (before, after)


def test_aligned_protocol_is_reported_beside_raw():
    clip = make_toy_clip(1, num_frames=12, width=32, height=40)
    res = fit_clip(clip, "tiny", iterations=20, heldout="aligned", align_steps=3, **FAST)
    m = res.metrics
    assert m["heldout_protocol"] == "aligned" and m["heldout_frames"] == [0, 8]
    assert np.isfinite(m["psnr_heldout"]) and np.isfinite(m["psnr_heldout_raw"])
    assert m["psnr_heldout"] != m["psnr_heldout_raw"]
    assert len(m["psnr_heldout_frames"]) == 2


def test_aabb_far_reads_instant_ngp_box():
    from nerflocbench.nerf.bounds import aabb_far
    assert aabb_far({}, np.zeros(3), np.ones(3)) is None
    assert aabb_far(None, np.zeros(3), np.ones(3)) is None
    # aabb_scale 16, scale 0.33, offset 0.5: a cube of half side 16 / 0.66 about the origin
    far = aabb_far({"aabb_scale": 16}, np.zeros(3), np.full(3, 2.0))
    assert far == pytest.approx((16 / 0.66 - 2.0) / 2.0)
    # a given scale and offset move and size it; the inner box off centre reaches further
    far = aabb_far({"aabb_scale": 2, "scale": 0.5, "offset": [0.0, 0.5, 0.5]},
                   np.zeros(3), np.ones(3))
    assert far == pytest.approx((1.0 + 2.0) - 1.0)      # centre x = 1, half side 2
    assert aabb_far({"aabb_scale": 1}, np.zeros(3), np.full(3, 10.0)) == 1.0   # at least 1


def test_pose_refine_auto_leaves_exact_poses_alone(tmp_path):
    from types import SimpleNamespace
    from nerflocbench.errors import NerfLocBenchError
    from nerflocbench.nerf.pose_refine import poses_known_exact, refines_poses
    (tmp_path / "synth").mkdir()
    (tmp_path / "synth" / "synth_info.json").write_text("{}")
    (tmp_path / "real").mkdir()
    synth = SimpleNamespace(source_format="objectron", path=str(tmp_path / "synth"))
    real = SimpleNamespace(source_format="objectron", path=str(tmp_path / "real"))
    scene = SimpleNamespace(source_format="nerfstudio", path=str(tmp_path / "real"))
    assert poses_known_exact(synth) and not poses_known_exact(real)
    assert not refines_poses("auto", synth) and refines_poses("auto", real)
    assert refines_poses("auto", scene) and refines_poses(True, synth)
    assert not refines_poses(False, real)
    with pytest.raises(NerfLocBenchError):
        refines_poses("sometimes", real)
    toy = make_toy_clip(1, num_frames=10, width=24, height=32)      # in memory: exact
    res = fit_clip(toy, "tiny", iterations=3, pose_refine="auto", **FAST)
    assert res.poses is None and res.metrics["pose_refine"] is False


def test_tiny_preset_keeps_the_recipe_off_and_default_turns_it_on():
    """The demo's fits (tiny) must not change: every part of the recipe off there."""
    from nerflocbench.nerf.presets import PRESETS, FitPreset
    tiny, default, base = PRESETS["tiny"], PRESETS["default"], FitPreset(name="x")
    assert not tiny.appearance and tiny.pose_refine is False and tiny.heldout == "raw"
    assert not tiny.far_from_aabb
    for key in ("samples_per_voxel", "cull_transmittance", "occ_threshold", "inner_fraction"):
        assert getattr(tiny, key) == getattr(base, key), key
    assert default.appearance and default.pose_refine == "auto" and default.heldout == "auto"
    assert default.valid_mask and tiny.valid_mask
