"""The fast query/render path of the default grid field (issue 15) against the plain one:
equal up to float32 rounding (float16 ulps once stored), the same colour-skip and
early-termination decisions, independent of chunking and thread count, rebuilt when the grid
changes; other fields keep the plain path."""

import numpy as np
import pytest
import torch

from nerflocbench.dataset.build_config import PRESETS
from nerflocbench.dataset.rendering import build_clip_arrays, render_streams, stored_samples
from nerflocbench.dataset.schema import SIGMA_MAX
from nerflocbench.dataset.writer import store_samples
from nerflocbench.nerf import GridField
from nerflocbench.nerf import render as R


def _field(seed=0, res=24, dense=0.06):
    """A random grid field around z = 2 m in front of an identity camera: blobs of density
    (``dense`` of the vertices) high enough for rays to terminate early, the rest nearly empty
    (a third or so of the cells occupied)."""
    torch.manual_seed(seed)
    f = GridField([0.0, 0.0, 2.0], [0.6, 0.5, 0.7], res=res, bg_res=8)
    with torch.no_grad():
        raw = torch.full((res ** 3,), -8.0)
        blob = torch.rand(res ** 3) < dense
        raw[blob] = torch.randn(int(blob.sum())) * 2 + 4
        f.density_grid[:, 0] = raw
        f.rgb_grid.normal_(0, 1)
        f.bg_map.normal_(0, 1)
    f.update_occupancy()
    assert 0.1 < float(f.occupancy.float().mean()) < 0.95
    return f


K = np.array([[14.0, 0, 9.0], [0, 14.0, 12.0], [0, 0, 1]])
T = np.linspace(1.2, 2.9, 24, endpoint=False)


def _ulps(a16, b16):
    return np.abs(a16.view(np.int16).astype(np.int32) - b16.view(np.int16).astype(np.int32))


def _compare_views(a, b):
    """a: fast, b: reference render_view outputs."""
    sa, sb = stored_samples(a["samples"]), store_samples(b["samples"])
    assert _ulps(sa, sb).max() <= 1                      # at most float16 rounding
    # colour kept exactly where the reference keeps it
    assert np.array_equal(a["samples"][..., :3] == 0, b["samples"][..., :3] == 0)
    assert np.allclose(a["samples"], b["samples"], rtol=1e-5, atol=1e-6)
    assert np.allclose(a["depth"], b["depth"], rtol=1e-5, atol=1e-6)
    assert np.allclose(a["opacity"], b["opacity"], rtol=1e-5, atol=1e-6)
    assert np.abs(a["color"] - b["color"]).max() < 1e-5
    ua, ub = (np.round(np.clip(x["color"], 0, 1) * 255).astype(np.int32) for x in (a, b))
    assert np.abs(ua - ub).max() <= 1


@pytest.mark.parametrize("pose", ["identity", "inside"])
def test_fast_render_view_matches_reference(pose):
    f = _field()
    c2w = np.eye(4)
    if pose == "inside":  # camera inside the inner box, looking along +x
        c2w[:3, :3] = np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])
        c2w[:3, 3] = [-0.3, 0.1, 2.1]
    a = R.render_view(f, K, c2w, 24, 18, T, 3.0, skip_sigma=0.05)
    b = R.render_view_reference(f, K, c2w, 24, 18, T, 3.0, skip_sigma=0.05)
    _compare_views(a, b)
    # the test covers skipped colours, kept ones, and rays the field terminates early
    s = b["samples"]
    assert (s[..., 3] <= 0.05).any() and (s[..., 3] > 0.05).any()
    o = torch.zeros(64, 3)
    d = torch.nn.functional.normalize(torch.randn(64, 3) * 0.2 + torch.tensor([0, 0, 1.0]), dim=-1)
    with torch.no_grad():
        full = f.render_rays(o, d, return_extras=True)
    assert float(full["opacity"].max()) > 0.999


@pytest.mark.parametrize("index", ["float32", "int64"])
def test_fast_render_rays_matches_the_fields_own(index, monkeypatch):
    if index == "int64":  # the cell-index arithmetic of grids too large for float32's
        monkeypatch.setattr(R, "FLOAT_INDEX_LIMIT", 0)
    f = _field(seed=1)
    g = torch.Generator().manual_seed(0)
    # rays from everywhere: in front of the box, inside it, missing it, pointing away
    o = torch.randn(700, 3, generator=g) * torch.tensor([0.8, 0.8, 1.5]) + torch.tensor([0, 0, 1.5])
    d = torch.nn.functional.normalize(torch.randn(700, 3, generator=g), dim=-1)
    with torch.no_grad():
        ref = f.render_rays(o, d)
    fast = R.render_rays(f, o, d, rays_per_chunk=128)
    for key in ("color", "depth", "opacity"):
        assert torch.allclose(fast[key], ref[key], rtol=1e-5, atol=1e-5), key
    assert float(ref["opacity"].max()) > 0.99 and float(ref["opacity"].min()) < 0.1


def test_fast_path_ignores_the_thread_count():
    """Same chunks, any thread count: identical bytes (another chunk size may move the last
    bit: torch's vectorised kernels round a tensor's tail elements otherwise)."""
    f = _field(seed=2)
    old = torch.get_num_threads()
    outs = {}
    try:
        for threads, chunk in ((1, 1 << 16), (2, 1 << 16), (1, 24 * 5), (3, 24 * 5)):
            torch.set_num_threads(threads)
            outs[threads, chunk] = R.render_view(f, K, np.eye(4), 24, 18, T, 3.0, chunk=chunk)
            assert torch.get_num_threads() == threads  # restored
    finally:
        torch.set_num_threads(old)
    for a, b in (((1, 1 << 16), (2, 1 << 16)), ((1, 120), (3, 120))):
        for key in outs[a]:
            assert np.array_equal(outs[a][key], outs[b][key]), (a, b, key)
    for key in outs[1, 120]:
        assert np.allclose(outs[1, 120][key], outs[1, 1 << 16][key], rtol=1e-5, atol=1e-6)


def test_tables_follow_in_place_updates_and_new_occupancy():
    f = _field(seed=3)
    before = R.render_view(f, K, np.eye(4), 24, 18, T, 3.0)
    tables = R.grid_tables(f)
    assert R.grid_tables(f) is tables                  # cached while nothing changes
    with torch.no_grad():
        f.grid.mul_(0.7)                               # an in-place update (an optimiser step)
    assert R.grid_tables(f) is not tables
    f.update_occupancy(threshold=0.2)                  # a new occupancy tensor
    a = R.render_view(f, K, np.eye(4), 24, 18, T, 3.0)
    b = R.render_view_reference(f, K, np.eye(4), 24, 18, T, 3.0)
    _compare_views(a, b)
    assert not np.allclose(a["samples"], before["samples"])


def test_other_fields_take_the_reference_path():
    class Shifted(GridField):
        def query(self, xyz, dirs):
            rgb, sigma = super().query(xyz, dirs)
            return 1 - rgb, sigma

    f = _field(seed=4)
    sub = Shifted([0.0, 0.0, 2.0], [0.6, 0.5, 0.7], res=24, bg_res=8)
    sub.load_state_dict(f.state_dict())
    sub.occupancy = f.occupancy.clone()
    assert R.grid_tables(sub) is None and R.grid_tables(f) is not None
    a = R.render_view(sub, K, np.eye(4), 24, 18, T, 3.0)
    b = R.render_view_reference(sub, K, np.eye(4), 24, 18, T, 3.0)
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_stored_samples_are_store_samples_bytes():
    g = np.random.default_rng(0)
    s = g.normal(0, 3, size=(7, 5, 33, 4)).astype(np.float32)
    s[..., 3] = np.abs(s[..., 3]) * 10 ** g.uniform(-6, 5.5, size=s.shape[:-1])
    s.reshape(-1)[g.choice(s.size, 60, replace=False)] = np.nan
    s.reshape(-1)[g.choice(s.size, 60, replace=False)] = np.inf
    s.reshape(-1)[g.choice(s.size, 60, replace=False)] = -np.inf
    s[0, 0, 0, 3] = SIGMA_MAX * 3
    a, b = stored_samples(s), store_samples(s)
    assert a.dtype == b.dtype == np.float16
    assert a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def small_clip():
    from nerflocbench.io.synth import make_synthetic_clip
    return make_synthetic_clip(5, num_frames=12, width=60, height=80)


def test_build_arrays_identical_run_to_run_and_close_to_the_reference(small_clip):
    from dataclasses import replace
    from nerflocbench.nerf import scene_bounds
    lo, hi = scene_bounds(small_clip)
    f = GridField((lo + hi) / 2, (hi - lo) / 2, res=20, bg_res=8)
    f.load_state_dict(_field(seed=5, res=20).state_dict())  # the random grid, this box
    f.occupancy = f.occupancy.clone()
    preset = replace(PRESETS["tiny"], num_views=2, height=20, width=15, num_samples=16,
                     novel_views=1)
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        a, attrs_a = build_clip_arrays(small_clip, f, (lo, hi), preset, seed=0)
        torch.set_num_threads(2)
        b, attrs_b = build_clip_arrays(small_clip, f, (lo, hi), preset, seed=0)
    finally:
        torch.set_num_threads(old)
    assert a.keys() == b.keys() and attrs_a == attrs_b
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
    # the shard's arrays against the reference renderer's, view by view
    for i in range(3):
        pose = a["views/cam_to_world"][i]
        t = a["views/fine/t"][i]
        far = float(t[-1] + (t[-1] - t[-2]))
        kf, kc = a["views/fine/K"][i], a["views/coarse/K"][i]
        new = render_streams(f, pose, kf, kc, preset, t, far)
        for stream, k in (("fine", kf), ("coarse", kc)):
            ref = R.render_view_reference(f, k, pose, preset.height, preset.width, t, far)
            assert _ulps(new[stream]["samples"], store_samples(ref["samples"])).max() <= 1
            rgb = np.round(np.clip(ref["color"], 0, 1) * 255).astype(np.int32)
            assert np.abs(new[stream]["rgb"].astype(np.int32) - rgb).max() <= 1
            assert np.array_equal(new[stream]["rgb"], a[f"views/{stream}/rgb"][i])


def test_warp_planes_is_the_fields_warp_bit_for_bit():
    f = _field(seed=6)
    g = torch.Generator().manual_seed(1)
    o = torch.randn(50, 3, generator=g) + torch.tensor([0, 0, 2.0])
    d = torch.nn.functional.normalize(torch.randn(50, 3, generator=g), dim=-1)
    t = torch.sort(torch.rand(50, 40, generator=g) * 100 ** torch.rand(50, 1, generator=g),
                   dim=1).values                   # inside the box, the shell, far beyond
    t[:, :3] = 0.05
    ref = f.warp((o[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3))
    planes = R.warp_planes(f, o, d, t)
    assert torch.equal(planes.reshape(3, -1).t(), ref)
    shared = torch.linspace(0.1, 4.0, 40)
    ref = f.warp((o[:, None, :] + shared[None, :, None] * d[:, None, :]).reshape(-1, 3))
    assert torch.equal(R.warp_planes(f, o, d, shared).reshape(3, -1).t(), ref)


# --------------------------------------------------------------------------------------------
# the fit's trilinear gather: the same numbers as the plain formulas, bit for bit
# --------------------------------------------------------------------------------------------
def _plain_corners(g, res):
    """The corners' indices and weights as one broadcast product (the formula before)."""
    g = g.clamp(0, res - 1 - 1e-4)
    i0 = g.floor()
    f = g - i0
    i0 = i0.long()
    base = (i0[:, 0] * res + i0[:, 1]) * res + i0[:, 2]
    offs = torch.tensor([(a * res + b) * res + c for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    wx, wy, wz = (torch.stack([1 - f[:, i], f[:, i]], 1) for i in range(3))
    w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).reshape(-1, 8)
    return base[:, None] + offs, w


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_gather_matches_plain_indexing_and_autograd_bit_for_bit(channels):
    from nerflocbench.nerf.field import gather, trilinear_corners
    torch.manual_seed(channels)
    res = 9
    g = torch.rand(5000, 3) * (res - 1)
    g[:7] = torch.tensor([0.0, res - 1.0, res - 1e-6])           # at and beyond the edges
    idx, w = trilinear_corners(g, res)
    idx0, w0 = _plain_corners(g, res)
    assert torch.equal(idx, idx0) and torch.equal(w, w0)
    grid = torch.randn(res ** 3, channels, requires_grad=True)
    out = gather(grid, idx, w)
    upstream = torch.randn_like(out)
    (out * upstream).sum().backward()
    plain = grid.detach().clone().requires_grad_(True)
    out0 = (plain[idx] * w.unsqueeze(-1)).sum(dim=1)              # autograd's own gradient
    (out0 * upstream).sum().backward()
    assert torch.equal(out, out0)
    # the gradient adds each corner's share in the points' order, as index_add_ does
    want = torch.zeros(res ** 3, channels).index_add_(
        0, idx.reshape(-1), (w.unsqueeze(-1) * upstream.unsqueeze(1)).reshape(-1, channels))
    assert torch.equal(grid.grad, want)
    assert torch.allclose(grid.grad, plain.grad, rtol=0, atol=1e-5)
