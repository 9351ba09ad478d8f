"""The original NeRF (nerflocbench.nerf.vanilla), the reference of benchmarks/nerf_fit.py: it
renders, its hierarchical sampling follows the coarse weights, it fits, and a fitted one saves
and loads. It is not a NeRF preset of `build` (test_build) nor exported by nerflocbench.nerf."""

import numpy as np
import pytest
import torch

import nerflocbench.nerf as nerf
from nerflocbench.nerf import load_field, save_field
from nerflocbench.nerf.fit import load_views
from nerflocbench.nerf.render import view_rays
from nerflocbench.nerf.vanilla import VanillaNeRF, _sample_pdf, fit_vanilla
from fixtures.toyscene import make_toy_clip

H, W = 16, 12


@pytest.fixture(scope="module")
def toy():
    clip = make_toy_clip(0, num_frames=9, width=24, height=32)
    images, ks = load_views(clip, W, H)
    o, d, _ = view_rays(ks[1], clip.cam_to_world[1], H, W)
    return clip, torch.from_numpy(o), torch.from_numpy(d), \
        torch.from_numpy(images[1].reshape(-1, 3).astype(np.float32))


def _small(seed=0):
    torch.manual_seed(seed)
    return VanillaNeRF((0.0, 0.1, 0.0), 1.5, near=0.05, far=6.0, num_coarse=16, num_fine=16)


def test_it_is_the_benchmarks_not_an_export_of_the_package():
    assert not hasattr(nerf, "VanillaNeRF") and not hasattr(nerf, "fit_vanilla")
    assert "VanillaNeRF" not in nerf.__all__


def test_render_rays_gives_colour_depth_opacity_in_range(toy):
    _, o, d, _ = toy
    field = _small().eval()
    with torch.no_grad():
        out = field.render_rays(o, d, return_coarse=True)
        again = field.render_rays(o, d)
    r = o.shape[0]
    assert out["color"].shape == (r, 3) and out["color_coarse"].shape == (r, 3)
    assert out["depth"].shape == (r,) and out["opacity"].shape == (r,)
    assert torch.all((out["color"] >= 0) & (out["color"] <= 1))
    assert torch.all((out["opacity"] >= 0) & (out["opacity"] <= 1 + 1e-6))
    assert torch.all((out["depth"] >= 0) & (out["depth"] <= field.far + 1e-4))
    torch.testing.assert_close(again["color"], out["color"])      # no perturbation: exact


def test_fine_samples_follow_the_coarse_weights():
    t = torch.linspace(1.0, 5.0, 9)[:-1].expand(3, -1).contiguous()   # segments of 0.5 m
    weights = torch.zeros(3, 8)
    weights[:, 5] = 1.0                       # all the weight on [3.5, 4.0)
    for perturb in (False, True):
        s = _sample_pdf(t, 5.0, weights, 32, perturb)
        assert s.shape == (3, 32)
        inside = ((s >= 3.5) & (s <= 4.0)).float().mean()
        assert inside > 0.95, s


def test_it_fits_a_view_of_the_toy_scene(toy):
    """Fixed steps on fixed rays (fit_vanilla's loss): the error falls well below the start."""
    _, o, d, rgb = toy
    field = _small()
    opt = torch.optim.Adam(field.parameters(), lr=5e-3)
    losses = []
    for _ in range(40):
        out = field.render_rays(o, d, return_coarse=True)
        loss = ((out["color"] - rgb) ** 2).mean() + ((out["color_coarse"] - rgb) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], losses


def test_fit_vanilla_returns_a_field_that_saves_and_loads(toy, tmp_path):
    clip, o, d, _ = toy
    res = fit_vanilla(clip, duration=0.5, threads=1, width=W, height=H, batch_rays=32,
                      eval_stride=2, progress=False)
    assert isinstance(res["field"], VanillaNeRF) and res["iterations"] >= 1
    assert np.isfinite(res["psnr_heldout"]) and res["trace"][-1][1] == res["iterations"]
    assert 0 < res["far"] and res["near"] == 0.05
    loaded = load_field(save_field(res["field"], tmp_path / "vanilla"))
    assert isinstance(loaded, VanillaNeRF) and loaded.config() == res["field"].config()
    with torch.no_grad():
        torch.testing.assert_close(loaded.render_rays(o[:20], d[:20])["color"],
                                   res["field"].render_rays(o[:20], d[:20])["color"])
