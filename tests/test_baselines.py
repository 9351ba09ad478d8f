"""Baselines (3DETR-, CDPN-, DETR3D-style): building blocks, smoke tests, learning tests."""

import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.baselines.cdpn import (cross_view_suppression, dense_targets,
                                         fit_scaled_rotation)
from nerflocbench.baselines.common import (SetAbstraction, backproject_depth, ball_query,
                                           box_corners, farthest_point_sample, nerf_point_cloud,
                                           pixel_rays, project, render_weights)
from nerflocbench.baselines.detr3d import sample_features
from nerflocbench.cli import main
from nerflocbench.dataset.torch_dataset import NeRFLocDataset, collate_views
from nerflocbench.evaluation.validation import score_views
from nerflocbench.geometry.iou import iou_3d
from nerflocbench.training import (METHODS, TrainConfig, load_model, predict, register_method,
                                   train)
from nerflocbench.training.detections import to_device
from fixtures.fake_bench import make_fake_bench
from nerflocbench.geometry.boxes import box_axes
from nerflocbench.detection.losses import SetCriterion, targets_from_batch
from nerflocbench.training.config import PRESETS, build_model

torch.set_num_threads(1)
BASELINES = ("3detr", "cdpn", "detr3d")


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


# ---------------------------------------------------------------- building blocks

def _fps_reference(x: np.ndarray, m: int) -> list[int]:
    chosen = [0]
    for _ in range(m - 1):
        d = np.min([[np.sum((x[i] - x[j]) ** 2) for j in chosen] for i in range(len(x))], axis=1)
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_bruteforce_and_spreads():
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(2, 60, 3, generator=g, dtype=torch.float64)
    idx = farthest_point_sample(xyz, 10)
    for b in range(2):
        assert idx[b].tolist() == _fps_reference(xyz[b].numpy(), 10)
        assert len(set(idx[b].tolist())) == 10
    # spread: the picks' smallest pairwise distance beats that of the first 10 points
    def min_gap(p):
        d = torch.cdist(p, p) + torch.eye(len(p), dtype=p.dtype) * 1e9
        return d.min()
    for b in range(2):
        assert min_gap(xyz[b, idx[b]]) > min_gap(xyz[b, :10])
    # two tight clusters: 2 picks land in different clusters
    pts = torch.cat([torch.randn(1, 20, 3, generator=g) * 0.01,
                     torch.randn(1, 20, 3, generator=g) * 0.01 + 5], 1)
    two = farthest_point_sample(pts, 2)[0]
    assert (two < 20).sum() == 1


def test_fps_numpy_path_equals_torch_path(monkeypatch):
    """The CPU path (numpy) picks exactly the torch loop's points: sums in the same order,
    the same first-of-equal-maxima rule (grid-snapped clouds make many ties)."""
    from nerflocbench.baselines.common import _fps_numpy, _fps_torch
    g = torch.Generator().manual_seed(3)
    for b, p, m, dtype in [(4, 256, 256, torch.float32), (4, 512, 256, torch.float32),
                           (3, 100, 37, torch.float64), (2, 7, 7, torch.float32),
                           (1, 1, 1, torch.float32)]:
        for trial in range(6):
            xyz = (torch.randn(b, p, 3, generator=g, dtype=dtype) * (0.1 + trial)
                   + torch.randn(1, 1, 3, generator=g, dtype=dtype) * 3)
            if trial % 2:
                xyz = (xyz * 4).round() / 4                 # ties
            assert torch.equal(_fps_numpy(xyz, m), _fps_torch(xyz, m)), (b, p, m, trial)
    # the public function takes the numpy path on the CPU
    xyz = torch.rand(2, 30, 3, generator=g)
    expected = _fps_torch(xyz, 9)
    import nerflocbench.baselines.common as common

    def no_torch_loop(*args):
        raise AssertionError("the torch loop ran on the CPU")
    monkeypatch.setattr(common, "_fps_torch", no_torch_loop)
    assert torch.equal(farthest_point_sample(xyz, 9), expected)


def test_ball_query_only_within_radius():
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(2, 200, 3, generator=g)
    centres = xyz[:, :15]
    r, k = 0.2, 8
    idx, valid = ball_query(xyz, centres, r, k)
    assert idx.shape == valid.shape == (2, 15, k)
    d = (torch.gather(xyz[:, None].expand(-1, 15, -1, -1), 2, idx[..., None].expand(-1, -1, -1, 3))
         - centres[:, :, None]).norm(dim=-1)
    assert (d[valid] <= r + 1e-6).all()
    assert (d <= r + 1e-6).all()           # padding repeats the (in-radius) nearest point
    full = torch.cdist(centres, xyz)
    for b in range(2):
        for m in range(15):
            inside = set(torch.nonzero(full[b, m] <= r).flatten().tolist())
            got = set(idx[b, m][valid[b, m]].tolist())
            assert got <= inside
            assert len(got) == min(k, len(inside))
    # a centre far from every point: nothing valid
    _, v2 = ball_query(xyz, torch.full((2, 1, 3), 10.0), r, k)
    assert not v2.any()


def test_set_abstraction_shapes_and_locality():
    g = torch.Generator().manual_seed(2)
    sa = SetAbstraction(4, [8, 16], num_centres=10, radius=0.3, num_samples=6)
    xyz, f = torch.rand(2, 50, 3, generator=g), torch.rand(2, 50, 4, generator=g)
    cen, h = sa(xyz, f)
    assert cen.shape == (2, 10, 3) and h.shape == (2, 10, 16) and torch.isfinite(h).all()
    # features of points far outside every ball do not change the output
    f2 = f.clone()
    far = torch.cdist(cen, xyz).min(1).values > 0.3       # (2, 50)
    assert far.any()
    f2[far] = 100.0
    assert torch.allclose(sa(xyz, f2)[1], h)


def test_render_weights_match_explicit_product():
    g = torch.Generator().manual_seed(3)
    sigma = torch.rand(2, 5, 7, generator=g, dtype=torch.float64) * 5
    t = torch.sort(torch.rand(2, 7, generator=g, dtype=torch.float64) * 3 + 1, dim=1).values
    norm = 1 + torch.rand(2, 5, generator=g, dtype=torch.float64)
    w = render_weights(sigma, t, norm)
    for b in range(2):
        for r in range(5):
            tt = t[b].tolist() + [t[b, -1].item() + (t[b, -1] - t[b, -2]).item()]  # far
            trans = 1.0
            for k in range(7):
                delta = (tt[k + 1] - tt[k]) * norm[b, r].item()
                alpha = 1 - math.exp(-sigma[b, r, k].item() * delta)
                assert w[b, r, k].item() == pytest.approx(trans * alpha, rel=1e-9, abs=1e-12)
                trans *= 1 - alpha


def test_point_cloud_lies_on_a_known_surface():
    """A solid sphere (radius 0.5 m at z = 2 m, sigma 200 / m): the top-weight samples are the
    first samples inside the sphere along each ray, i.e. within one segment of its surface."""
    h, w, n = 20, 16, 48
    kmat = torch.tensor([[[14.0, 0, 8], [0, 14.0, 10], [0, 0, 1]]])
    t = torch.linspace(1.0, 3.0, n)[None]
    dirs = pixel_rays(kmat, h, w)
    pts = dirs[:, :, :, None] * t[:, None, None, :, None]
    centre = torch.tensor([0.0, 0.0, 2.0])
    inside = (pts - centre).norm(dim=-1) < 0.5
    samples = torch.zeros(1, h, w, n, 4)
    samples[..., 0] = 1.0
    samples[..., 3] = inside * 200.0
    hits = int(inside.any(-1).sum())          # rays through the sphere: one surface sample each
    assert hits > 40
    xyz, rgb, wt = nerf_point_cloud(samples, t, kmat, num_top=hits, num_points=32)
    assert xyz.shape == (1, 32, 3) and rgb.shape == (1, 32, 3) and wt.shape == (1, 32)
    seg = float(t[0, 1] - t[0, 0]) * float(dirs.norm(dim=-1).max())
    dist = (xyz[0] - centre).norm(dim=-1)
    assert (dist <= 0.5 + 1e-5).all() and (dist >= 0.5 - seg - 1e-5).all()
    assert (xyz[0, :, 2] < 2.0).all()       # the near (visible) hemisphere
    assert (wt > 0.5).all() and (rgb[..., 0] == 1).all()
    # spread by FPS over the visible cap
    assert torch.cdist(xyz[0], xyz[0]).max() > 0.5
    # one more than the hits: a zero-weight (empty-space) sample comes in
    _, _, wt2 = nerf_point_cloud(samples, t, kmat, num_top=hits + 1, num_points=hits + 1)
    assert (wt2 < 1e-3).sum() == 1


def test_backproject_depth_divides_by_opacity():
    kmat = torch.tensor([[[10.0, 0, 3], [0, 10.0, 2], [0, 0, 1]]])
    opa = torch.full((1, 4, 6), 0.8)
    pts, valid = backproject_depth(torch.full((1, 4, 6), 1.6), opa, kmat)
    assert valid.all() and torch.allclose(pts[..., 2], torch.tensor(2.0))
    assert torch.allclose(pts[0, 0, 0, :2], torch.tensor([(0.5 - 3) / 10 * 2, (0.5 - 2) / 10 * 2]))


@pytest.mark.parametrize("known_centre", [False, True])
def test_scaled_rotation_fit_recovers_exactly(known_centre):
    rng = np.random.default_rng(4)
    m, p = 5, 40
    rots = torch.tensor(np.stack([_rotation(rng) for _ in range(m)]))
    s = torch.tensor(rng.uniform(0.2, 2.0, (m, 3)))
    c = torch.tensor(rng.normal(0, 1, (m, 3)))
    q = torch.tensor(rng.uniform(-0.5, 0.5, (m, p, 3)))
    pts = torch.einsum("mij,mpj->mpi", rots, q * s[:, None]) + c[:, None]
    w = torch.ones(m, p, dtype=torch.float64)
    pts[:, :5] += 7.0          # outliers with zero weight must not matter
    w[:, :5] = 0
    r_fit, s_fit, c_fit = fit_scaled_rotation(q, pts, w, centre=c if known_centre else None)
    torch.testing.assert_close(r_fit, rots, atol=1e-8, rtol=0)
    torch.testing.assert_close(s_fit, s, atol=1e-8, rtol=0)
    torch.testing.assert_close(c_fit, c, atol=1e-8, rtol=0)
    assert torch.allclose(torch.linalg.det(r_fit), torch.ones(m, dtype=torch.float64))


def test_scaled_rotation_fit_with_noise_beats_isotropic_scale():
    rng = np.random.default_rng(5)
    rot = torch.tensor(_rotation(rng))[None]
    s = torch.tensor([[0.3, 1.2, 0.6]])
    q = torch.tensor(rng.uniform(-0.5, 0.5, (1, 300, 3)))
    pts = torch.einsum("mij,mpj->mpi", rot, q * s[:, None]) + \
        torch.tensor(rng.normal(0, 0.01, (1, 300, 3)))
    r_fit, s_fit, _ = fit_scaled_rotation(q, pts, torch.ones(1, 300, dtype=torch.float64))
    assert (s_fit - s).abs().max() < 0.02
    assert (r_fit - rot).abs().max() < 0.05


def test_projection_and_visibility():
    kmat = torch.tensor([[[20.0, 0, 8], [0, 25.0, 6], [0, 0, 1]]])
    pts = torch.tensor([[[0.0, 0.0, 2.0],      # principal point: visible
                         [0.1, -0.1, 1.0],     # visible
                         [0.0, 0.0, -1.0],     # behind
                         [5.0, 0.0, 1.0],      # right of the image
                         [0.0, 0.3, 1.0]]])    # below the image (v = 13.5 > 12)
    eye = torch.eye(4)[None]
    uv, vis = project(pts, kmat, eye, height=12, width=16)
    assert vis[0].tolist() == [True, True, False, False, False]
    torch.testing.assert_close(uv[0, 0], torch.tensor([8.0, 6.0]))
    torch.testing.assert_close(uv[0, 1], torch.tensor([10.0, 3.5]))
    # a second camera 1 m to the right of the reference one (x_cam = x_ref - 1)
    ref_to_cam = eye.clone()
    ref_to_cam[0, 0, 3] = -1.0
    uv2, vis2 = project(torch.tensor([[[1.0, 0.0, 2.0]]]), kmat, ref_to_cam, 12, 16)
    assert vis2.all() and torch.allclose(uv2[0, 0], torch.tensor([8.0, 6.0]))


def test_sample_features_at_pixel_centres():
    """A map whose value is the pixel's u (and one at half resolution) sampled at pixel
    centres gives back u: grid_sample's mapping of the pixel convention is right."""
    h, w = 6, 8
    u = (torch.arange(w, dtype=torch.float32) + 0.5).expand(h, w)
    half = (torch.arange(w // 2, dtype=torch.float32) * 2 + 1.0).expand(h // 2, w // 2)
    pts = torch.tensor([[[2.5, 1.5], [5.5, 4.5], [4.0, 3.0]]])
    f = sample_features([u[None, None], half[None, None]], pts, h, w)
    assert f.shape == (1, 3, 2, 1)
    torch.testing.assert_close(f[0, :, 0, 0], pts[0, :, 0])
    # the half-resolution map holds each 2x2 block's centre u: read at a pixel centre it
    # gives back u exactly (an align_corners mix-up reads 2.875 instead of 2.5)
    torch.testing.assert_close(f[0, :, 1, 0], pts[0, :, 0], atol=1e-5, rtol=0)


# ---------------------------------------------------------------- data, smoke tests

#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=2, views=4, splits=["train", "val"], seed=7)


def _batch(bench, streams, n=3):
    st = ("fine", "coarse") if streams == "both" else ("fine",)
    ds = NeRFLocDataset(bench, "train", streams=st)
    return to_device(collate_views([ds[i] for i in range(n)]), "cpu")


def _model(method, streams, modality="X+C+D", **over):
    cfg = TrainConfig(bench="", method=method, preset="tiny", streams=streams,
                      modality=modality, model_overrides=over).resolve()
    torch.manual_seed(0)
    return build_model(cfg, {"num_samples": 16, "height": 24, "width": 18, "num_classes": 9})


def _loss(model, batch):
    tg = targets_from_batch(batch)
    if hasattr(model, "loss"):
        return model.loss(batch, model(batch), tg)
    return SetCriterion()(model(batch), tg)


def test_methods_registered():
    assert set(BASELINES) <= set(METHODS)


@pytest.mark.parametrize("method", BASELINES)
@pytest.mark.parametrize("streams", ["fine", "both"])
def test_smoke_shapes_gradients_step(bench, method, streams):
    batch = _batch(bench, streams)
    model = _model(method, streams)
    model.eval()
    out = model(batch)
    j = 12 * (2 if method == "cdpn" and streams == "both" else 1)
    assert out["logits"].shape == (3, j, 10) and out["corners"].shape == (3, j, 8, 3)
    assert torch.isfinite(out["corners"]).all() and torch.isfinite(out["logits"]).all()
    model.train()
    loss = _loss(model, batch)["loss"]
    assert torch.isfinite(loss)
    loss.backward()
    missing = [n for n, p in model.named_parameters()
               if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing                    # every parameter is connected to the loss
    zero = [n for n, p in model.named_parameters() if p.grad.abs().sum() == 0]
    # an L1 term's bias gradient (a sum of signs) can cancel exactly (cdpn's depth head on this
    # batch: 3 errors of each sign); any other zero gradient is a bug
    assert all(n.endswith("bias") for n in zero) and len(zero) <= 1, zero
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    opt.step()
    with torch.no_grad():
        after = _loss(model, batch)["loss"]
    assert after < loss, (float(after), float(loss))


def test_3detr_and_detr3d_share_the_crop_refinement_stage(bench):
    """The tiny preset puts NeRF-Loc's second stage (its crop refinement steps) after 3DETR's
    heads: the earlier stages come back as aux_corners, the refined boxes are upright about the
    view's up, and the shared criterion trains every stage."""
    batch = _batch(bench, "both")
    model = _model("3detr", "both").eval()
    out = model(batch)
    steps = PRESETS["tiny"].model["crop_steps"]
    assert len(out["aux_corners"]) == steps >= 2
    assert not torch.allclose(out["aux_corners"][0], out["corners"])
    _, axes, _ = box_axes(out["corners"])                 # (B, J, 3, 3), rows = box axes
    up = torch.nn.functional.normalize(batch["up"].float(), dim=-1)
    cos = (axes[..., 1, :] * up[:, None]).sum(-1).abs()     # box y along the view's up
    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-4)
    tg = targets_from_batch(batch)
    crit = SetCriterion()
    assert crit(out, tg)["loss"] > crit({k: v for k, v in out.items() if k != "aux_corners"},
                                        tg)["loss"]
    plain = _model("3detr", "both", crop_refine=0).eval()(batch)
    assert "aux_corners" not in plain
    # DETR3D-style too, after its last layer, when its modality has the samples X
    out = _model("detr3d", "both").eval()(batch)
    assert len(out["aux_corners"]) == steps and out["corners"].shape == out["aux_corners"][0].shape
    assert "aux_corners" not in _model("detr3d", "both", modality="C+D").eval()(batch)
    # CDPN-style too, after its fit (the stage's input boxes carry no gradient: the set
    # criterion on the stage's boxes is added to the dense losses, and trains the stage)
    model = _model("cdpn", "both")
    out = model.eval()(batch)
    assert len(out["aux_corners"]) == steps and out["corners"].shape == out["aux_corners"][0].shape
    _, axes, _ = box_axes(out["corners"])
    cos = (axes[..., 1, :] * up[:, None]).sum(-1).abs()
    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-4)
    model.train()
    train_out = model(batch)
    with_stage = model.loss(batch, train_out, tg)
    plain_cdpn = _model("cdpn", "both", crop_refine=0).train()
    assert "aux_corners" not in plain_cdpn(batch) and "corners" not in plain_cdpn(batch)
    assert {"loss_l1", "loss_iou"} <= set(with_stage)
    model.zero_grad()
    with_stage["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0
               for p in model.refiners.parameters() if p.dim() > 1)


@pytest.mark.parametrize("method", BASELINES)
def test_streams_change_the_input(bench, method):
    """Multi-view mode reads the coarse view: changing it changes the output; single view
    ignores it."""
    for streams, should_change in (("both", True), ("fine", False)):
        batch = _batch(bench, "both")
        model = _model(method, streams).eval()
        a = model(batch)["corners"]
        for k in ("coarse_samples", "coarse_rgb", "coarse_depth"):
            batch[k] = batch[k].flip(1)
        b = model(batch)["corners"]
        assert (not torch.allclose(a, b)) == should_change, (method, streams)


def test_modality_checks():
    with pytest.raises(ValueError, match="X"):
        _model("3detr", "fine", modality="C+D")
    with pytest.raises(ValueError, match="D"):
        _model("cdpn", "fine", modality="X+C")
    with pytest.raises(ValueError, match="C"):
        _model("detr3d", "fine", modality="X")


def test_detr3d_refinement_detached_and_moves(bench):
    batch = _batch(bench, "fine")
    model = _model("detr3d", "fine", crop_refine=0)     # its own layers only (no crop stage)
    out = model(batch)
    refs = out["references"]
    assert refs.shape == (3, 3, 12, 3) and not refs.requires_grad
    assert not torch.allclose(refs[:, 0], refs[:, -1])
    # final centres are the last reference points
    torch.testing.assert_close(out["corners"].mean(-2).detach(), refs[:, -1])
    # detached between layers: the last layer's boxes do not depend on layer 0's box head
    # (its offsets only move the next reference point), but on layer 0's attention
    out["corners"].sum().backward()
    assert all(p.grad is None for p in model.box_heads[0].parameters())
    assert model.layers[0].ffn[0].weight.grad.abs().sum() > 0


def test_cdpn_dense_targets_and_fit_recover_gt(bench):
    """From the gt dense targets (coordinates on mask pixels) and the true centre, the fit
    reproduces each gt box (3D IoU > 0.7): targets, back-projection and fit agree."""
    batch = _batch(bench, "fine")
    eye = torch.eye(4).expand(3, 4, 4)
    tg = dense_targets(batch, "fine", 9, eye)
    assert tg["mask"].any() and tg["heat"].max() == 1
    assert tg["coords"][tg["mask"]].abs().max() <= 0.5
    pts, _ = backproject_depth(batch["fine_depth"], batch["fine_opacity"], batch["fine_K"])
    gt = batch["gt_corners"][..., 1:, :]
    centre, axes, half = box_axes(gt)
    # instance of every mask pixel: the box its voted centre points to
    h, w = 24, 18
    checked = 0
    for b in range(3):
        for o in range(int(batch["gt_mask"][b].sum())):
            if not tg["peak"][b, o]:
                continue
            u = (tg["peak_idx"][b, o] % w).float() + 0.5 + tg["offset"][b, o, 0]
            v = (tg["peak_idx"][b, o] // w).float() + 0.5 + tg["offset"][b, o, 1]
            uu = torch.arange(w) + 0.5
            vv = torch.arange(h)[:, None] + 0.5
            vu = uu + tg["vote"][b, ..., 0] * w
            vvv = vv + tg["vote"][b, ..., 1] * w
            mine = tg["mask"][b] & ((vu - u).abs() < 1e-3) & ((vvv - v).abs() < 1e-3)
            assert mine.sum() >= 4
            r, s, _ = fit_scaled_rotation(tg["coords"][b][mine][None].double(),
                                          pts[b][mine][None].double(),
                                          torch.ones(1, int(mine.sum()), dtype=torch.float64),
                                          centre=centre[b, o][None].double())
            pred = box_corners(centre[b, o][None].double(), s, r)[0]
            box = torch.cat([pred.mean(0, keepdim=True), pred])
            gt9 = batch["gt_corners"][b, o].double()
            assert iou_3d(box.numpy(), gt9.numpy()) > 0.7
            checked += 1
    assert checked >= 2


def test_cdpn_scores_and_cross_view_suppression(bench):
    model = _model("cdpn", "fine", crop_refine=0).eval()     # its own first stage
    batch = _batch(bench, "fine")
    out = model(batch)
    prob = out["logits"].softmax(-1)
    heat = torch.sigmoid(model(batch)["dense"]["fine"]["heat"]).flatten(1)
    top = heat.topk(12, dim=1).values   # the peaks are local maxima, at most the global top
    assert torch.allclose(prob[..., :-1].sum(-1) + prob[..., -1], torch.ones(3, 12))
    assert (prob[..., :-1].max(-1).values <= top[:, :1] + 1e-6).all()
    # duplicates: the same box twice (scores 0.9, 0.6), and a far one
    c = box_corners(torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [0.5, 0, 0]]]),
                    torch.full((1, 3, 3), 0.2), torch.eye(3).expand(1, 3, 3, 3))
    lg = torch.full((1, 3, 10), -30.0)
    for j, sc in enumerate((0.9, 0.6, 0.5)):
        lg[0, j, 2], lg[0, j, -1] = math.log(sc), math.log(1 - sc)
    kept = cross_view_suppression(lg, c).softmax(-1)[0, :, 2]
    assert kept[0] == pytest.approx(0.9) and kept[1] < 1e-6 and kept[2] == pytest.approx(0.5)


def test_method_loss_hook_used_by_trainer(bench, tmp_path):
    """A network with ``loss(batch, outputs, targets)`` trains on it; nerfloc has none."""
    calls = []

    class Wrapped(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, batch):
            return self.inner(batch)

        def loss(self, batch, outputs, targets):
            calls.append(len(targets))
            return {"loss": outputs["corners"].abs().mean()}

    register_method("hook-test", lambda o, i: Wrapped(METHODS["nerfloc"](o, i)))
    try:
        res = train(TrainConfig(bench=str(bench), out=str(tmp_path / "h"), method="hook-test",
                                preset="tiny", epochs=1, progress=False), log=lambda *_: None)
    finally:
        METHODS.pop("hook-test")
    assert calls == [4]  # 4 train views, batch size 4: one step
    assert res["history"][0]["loss_ce"] == 0.0 and "val_loss" in res["history"][0]
    assert not hasattr(METHODS["nerfloc"]({**TrainConfig(bench="").resolve()["model"]},
                                          {"num_samples": 16, "height": 24, "width": 18,
                                           "num_classes": 9}), "loss")


@pytest.mark.parametrize("method", BASELINES)
def test_cli_train_model_baseline(bench, tmp_path, method):
    out = tmp_path / method
    res = CliRunner().invoke(main, ["train-model", "--method", method, "--bench", str(bench),
                                    "--preset", "tiny", "--streams", "fine", "--epochs", "1",
                                    "--out", str(out), "--device", "cpu"])
    assert res.exit_code == 0, res.output
    assert (out / "predictions_val.json").is_file()


# ---------------------------------------------------------------- learning

def _learns(tmp_path, method, streams, epochs=60):
    b = make_fake_bench(tmp_path / "learn", clips=6, views=5, splits=["train"] * 5 + ["val"])
    train(TrainConfig(bench=str(b), out=str(tmp_path / "run"), method=method, preset="tiny",
                      streams=streams, epochs=epochs, progress=False), log=lambda *_: None)
    model, state = load_model(tmp_path / "run" / "last.pt")
    st = ("fine", "coarse") if streams == "both" else ("fine",)
    dl = torch.utils.data.DataLoader(NeRFLocDataset(b, "train", streams=st), batch_size=4,
                                     collate_fn=collate_views)
    trained = score_views(predict(model, dl, include_gt=True))["mAP"]["0.1"]
    torch.manual_seed(123)
    untrained = score_views(predict(build_model(state["config"], state["info"]), dl,
                                    include_gt=True))["mAP"]["0.1"] or 0.0
    assert trained > 0.5 and trained > untrained + 0.4, (trained, untrained)


@pytest.mark.parametrize("method", BASELINES)
def test_tiny_preset_learns_single_view(tmp_path, method):
    """60 tiny epochs, fine view: training-view mAP@0.1 about 0.96 (3detr), 1.0 (cdpn),
    1.0 (detr3d) vs 0.0 untrained when this was written."""
    _learns(tmp_path, method, "fine")


@pytest.mark.slow
@pytest.mark.parametrize("method", BASELINES)
def test_tiny_preset_learns_multi_view(tmp_path, method):
    """Fine + coarse: about 1.0 (3detr), 0.98 (cdpn), 1.0 (detr3d) vs 0.0 untrained."""
    _learns(tmp_path, method, "both")
