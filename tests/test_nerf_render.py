"""Volume rendering against a hand-computed ray; render_view; bounds; broken poses."""

import math

import numpy as np
import pytest
import torch

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.geometry.cameras import camera_rays
from nerflocbench.nerf import (GridField, check_poses, near_far_for_view, render_view,
                               scene_bounds, volume_render)
from nerflocbench.geometry.cameras import look_at as _look_at
from fixtures.toyscene import make_toy_clip


def test_volume_render_hand_computed_ray():
    # three samples at t = 1, 2, 4, far = 5, metres per unit t = 2
    # deltas: (2-1)*2 = 2, (4-2)*2 = 4, (5-4)*2 = 2
    # sigma*delta: 0.5, 0.5, 2.0 ; T: 1, e^-0.5, e^-1
    sigma = torch.tensor([0.25, 0.125, 1.0], dtype=torch.float64)
    rgb = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], dtype=torch.float64)
    t = torch.tensor([1.0, 2.0, 4.0], dtype=torch.float64)
    out = volume_render(rgb, sigma, t, 5.0, 2.0)
    w = [1 - math.exp(-0.5), math.exp(-0.5) * (1 - math.exp(-0.5)),
         math.exp(-1.0) * (1 - math.exp(-2.0))]
    assert out["weights"].tolist() == pytest.approx(w, abs=1e-12)
    assert out["color"].tolist() == pytest.approx(w, abs=1e-12)
    assert float(out["depth"]) == pytest.approx(w[0] * 1 + w[1] * 2 + w[2] * 4, abs=1e-12)
    assert float(out["opacity"]) == pytest.approx(sum(w), abs=1e-12)
    # depth is NOT normalised by opacity
    assert float(out["depth"]) != pytest.approx(float(out["depth"]) / sum(w))


def test_volume_render_batched_broadcasting():
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(4, 5, 7, 3, generator=g)
    sigma = torch.rand(4, 5, 7, generator=g) * 3
    t = torch.linspace(0.5, 3.0, 7)
    far = torch.full((4, 5), 3.5)
    norm = torch.rand(4, 5, generator=g) + 1
    out = volume_render(rgb, sigma, t, far, norm)
    assert out["color"].shape == (4, 5, 3) and out["depth"].shape == (4, 5)
    assert out["weights"].shape == (4, 5, 7) and out["opacity"].shape == (4, 5)
    one = volume_render(rgb[1, 2], sigma[1, 2], t, float(far[1, 2]), float(norm[1, 2]))
    assert torch.allclose(one["color"], out["color"][1, 2], atol=1e-6)
    assert torch.allclose(one["depth"], out["depth"][1, 2], atol=1e-6)
    assert (out["opacity"] <= 1 + 1e-6).all() and (out["opacity"] >= 0).all()


def _small_field(seed=0):
    torch.manual_seed(seed)
    f = GridField([0.0, 0.0, 2.0], [1.0, 1.0, 1.0], res=16)
    with torch.no_grad():
        f.density_grid.normal_(0, 3)
        f.rgb_grid.normal_(0, 1)
    return f


def test_render_view_shapes_and_formula():
    f = _small_field()
    k = np.array([[10.0, 0, 4.0], [0, 10.0, 5.0], [0, 0, 1]])
    c2w = np.eye(4)
    t = np.linspace(1.0, 3.0, 16)
    out = render_view(f, k, c2w, 10, 8, t, 3.2, chunk=200, skip_sigma=0.5)
    assert out["samples"].shape == (10, 8, 16, 4) and out["samples"].dtype == np.float32
    for key, shape in (("color", (10, 8, 3)), ("depth", (10, 8)), ("opacity", (10, 8))):
        assert out[key].shape == shape and out[key].dtype == np.float32
    s = out["samples"].astype(np.float64)
    sigma, rgb = s[..., 3], s[..., :3]
    # colour skipped exactly where sigma <= skip_sigma
    assert (rgb[sigma <= 0.5] == 0).all() and (rgb[sigma > 0.5].max(-1) > 0).all()
    # the samples are the field at o + t d, unit-z rays
    o, d = camera_rays(k, 10, 8, c2w)
    pts = torch.tensor(o[:, :, None] + t[None, None, :, None] * d[:, :, None], dtype=torch.float32)
    assert np.allclose(f.density(pts).detach().numpy(), sigma, rtol=1e-4, atol=1e-5)
    # depth / opacity obey the paper's formula on the samples
    norm = np.linalg.norm(d, axis=-1)
    delta = np.concatenate([np.diff(t), [3.2 - t[-1]]])[None, None] * norm[..., None]
    sd = sigma * delta
    trans = np.exp(-(np.cumsum(sd, -1) - sd))
    w = trans * (1 - np.exp(-sd))
    assert np.allclose(out["opacity"], w.sum(-1), atol=1e-5)
    assert np.allclose(out["depth"], (w * t).sum(-1), atol=1e-4)
    assert np.isfinite(out["color"]).all() and (out["color"] >= 0).all()
    assert (out["color"] <= 1 + 1e-5).all()
    # same answer whatever the chunk
    out2 = render_view(f, k, c2w, 10, 8, t, 3.2, chunk=1 << 16, skip_sigma=0.5)
    assert np.allclose(out["depth"], out2["depth"], atol=1e-6)


def test_near_far_for_view_matches_box():
    k = np.array([[100.0, 0, 50.0], [0, 100.0, 50.0], [0, 0, 1]])
    c2w = np.eye(4)
    near, far = near_far_for_view((np.array([-0.1, -0.1, 2.0]), np.array([0.1, 0.1, 3.0])),
                                  c2w, k, 100, 100)
    # central rays enter at z = 2 and rays near the box's edge leave by its back face z = 3
    assert near == pytest.approx(2.0, abs=1e-9)
    assert far == pytest.approx(3.0, abs=1e-9)
    # camera inside the box: near clipped to min_near
    near, far = near_far_for_view((np.array([-1, -1, -1.0]), np.array([1, 1, 1.0])), c2w, k,
                                  100, 100, min_near=0.05)
    assert near == pytest.approx(0.05) and far == pytest.approx(1.0, abs=1e-9)


def test_scene_bounds_ignore_objects_and_hold_the_scene():
    clip = make_toy_clip(0, num_frames=12, width=30, height=40)
    lo, hi = scene_bounds(clip)
    # the toy spheres sit around the origin: inside the box; cameras look at them
    assert (lo < [-0.3, 0.0, -0.1]).all() and (hi > [0.3, 0.3, 0.2]).all()
    assert (hi - lo < 4).all()
    from nerflocbench.io.clip import ClipObject
    clip.objects = [ClipObject(1, "cup", np.eye(3), np.array([50.0, 50, 50]), np.ones(3))]
    lo2, hi2 = scene_bounds(clip)
    assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)


@pytest.mark.parametrize("kind", ["nan", "inf", "shear", "mirror"])
def test_broken_pose_names_the_frame(kind):
    clip = make_toy_clip(0, num_frames=10, width=20, height=24)
    if kind == "nan":
        clip.cam_to_world[5, 0, 3] = np.nan
    elif kind == "inf":
        clip.cam_to_world[5, 1, 1] = np.inf
    elif kind == "shear":
        clip.cam_to_world[5, :3, :3] = clip.cam_to_world[5, :3, :3] @ np.array(
            [[1, 0.2, 0], [0, 1, 0], [0, 0, 1.0]])
    else:
        clip.cam_to_world[5, :3, 0] *= -1
    with pytest.raises(NerfLocBenchError, match="frame 5"):
        check_poses(clip)
    with pytest.raises(NerfLocBenchError, match="frame 5"):
        scene_bounds(clip)
    from nerflocbench.nerf import fit_clip
    with pytest.raises(NerfLocBenchError, match="frame 5"):
        fit_clip(clip, "tiny", progress=False, iterations=2)


def test_look_at_is_opencv():
    c2w = _look_at(np.array([0.0, 0, 0]), np.array([0.0, 0, -1]))
    assert np.allclose(c2w[:3, 0], [1, 0, 0]) and np.allclose(c2w[:3, 1], [0, -1, 0])
