"""The original NeRF (Mildenhall et al. 2020), the reference that ``benchmarks/nerf_fit.py``
measures the toolkit's grid fit against: 8 x 256 MLP with positional encoding, coarse + fine
networks and hierarchical sampling. World frame, metres.

It is the benchmark's, not a supported way to build a benchmark: no NeRF preset of ``build``
or ``fit`` selects it (``--nerf-preset vanilla`` is refused) and :mod:`nerflocbench.nerf` does
not export it; import it from this module. It is registered as a field type only so that a
saved one loads (:func:`~nerflocbench.nerf.storage.load_field`). Tested in ``tests/test_vanilla.py``.

Inputs are normalised as ``(x - center) / scale`` before the encoding (10 frequencies for
positions, 4 for directions). Rays are sampled in [near, far] metres (from the scene: the
cameras and the capture's points), stratified while training; the fine network sees the
coarse samples plus ``num_fine`` samples drawn from the coarse weights. No background.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..progress import Progress
from .field import RadianceField, register_field
from .compositing import volume_render
from .render import view_rays


def positional_encoding(x: torch.Tensor, num_freqs: int) -> torch.Tensor:
    """(..., D) -> (..., D (1 + 2 num_freqs)): x, sin(2^i pi x), cos(2^i pi x)."""
    freqs = (2.0 ** torch.arange(num_freqs, device=x.device, dtype=x.dtype)) * math.pi
    xf = x[..., None, :] * freqs[:, None]
    return torch.cat([x, torch.sin(xf).flatten(-2), torch.cos(xf).flatten(-2)], dim=-1)


class NerfMLP(nn.Module):
    """8 x 256 ReLU MLP, skip connection into layer 5, sigma head, 128-wide colour branch."""

    def __init__(self, pos_freqs: int = 10, dir_freqs: int = 4, width: int = 256, depth: int = 8):
        super().__init__()
        self.pos_freqs, self.dir_freqs = pos_freqs, dir_freqs
        din = 3 * (1 + 2 * pos_freqs)
        ddir = 3 * (1 + 2 * dir_freqs)
        self.skip = depth // 2
        layers = []
        for i in range(depth):
            cin = din if i == 0 else width + (din if i == self.skip else 0)
            layers.append(nn.Linear(cin, width))
        self.layers = nn.ModuleList(layers)
        self.sigma = nn.Linear(width, 1)
        self.feature = nn.Linear(width, width)
        self.rgb = nn.Sequential(nn.Linear(width + ddir, width // 2), nn.ReLU(),
                                 nn.Linear(width // 2, 3))

    def forward(self, x: torch.Tensor, d: torch.Tensor):
        """x (P, 3) normalised positions, d (P, 3) unit dirs -> rgb (P, 3), raw sigma (P,)."""
        ex = positional_encoding(x, self.pos_freqs)
        h = ex
        for i, layer in enumerate(self.layers):
            if i == self.skip:
                h = torch.cat([h, ex], dim=-1)
            h = torch.relu(layer(h))
        sigma = self.sigma(h)[:, 0]
        h = torch.cat([self.feature(h), positional_encoding(d, self.dir_freqs)], dim=-1)
        return torch.sigmoid(self.rgb(h)), sigma


@register_field
class VanillaNeRF(RadianceField):
    """The original NeRF (coarse + fine MLPs). ``query`` uses the fine network; sigma is
    ``softplus(raw) / scale`` per metre (the network works in normalised units; softplus as in
    mip-NeRF instead of the paper's ReLU, which died at initialisation here)."""

    def __init__(self, center=(0.0, 0.0, 0.0), scale: float = 1.0, near: float = 0.05,
                 far: float = 6.0, num_coarse: int = 64, num_fine: int = 64):
        super().__init__()
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32).reshape(3))
        self.scale = float(scale)
        self.near = float(near)
        self.far = float(far)
        self.num_coarse, self.num_fine = int(num_coarse), int(num_fine)
        self.coarse = NerfMLP()
        self.fine = NerfMLP()

    def config(self) -> dict:
        return {"center": [float(v) for v in self.center], "scale": self.scale, "near": self.near,
                "far": self.far, "num_coarse": self.num_coarse, "num_fine": self.num_fine}

    def _eval(self, net, xyz, dirs):
        shape = xyz.shape[:-1]
        rgb, raw = net(((xyz - self.center) / self.scale).reshape(-1, 3), dirs.reshape(-1, 3))
        # softplus, not the paper's ReLU: with ReLU every density of this network started
        # negative (dead, opacity 0 for good) on the synthetic clips
        return rgb.reshape(*shape, 3), (F.softplus(raw) / self.scale).reshape(shape)

    def query(self, xyz, dirs):
        return self._eval(self.fine, xyz, dirs)

    def render_rays(self, origins, dirs, near=None, far=None, num_samples=None,
                    perturb: bool = False, return_coarse: bool = False, **_):
        """Hierarchical render of unit rays (R, 3): coarse, then fine on coarse + importance
        samples. Returns ``color`` (R, 3), ``depth`` (R,) metres along the ray, ``opacity``."""
        r = origins.shape[0]
        near = self.near if near is None else near
        far = self.far if far is None else far
        dev = origins.device
        s = torch.linspace(0, 1, self.num_coarse + 1, device=dev)[:-1].expand(r, -1)
        if perturb:
            s = s + torch.rand(r, self.num_coarse, device=dev) / self.num_coarse
        else:
            s = s + 0.5 / self.num_coarse
        t_c = near + (far - near) * s
        pts = origins[:, None] + t_c[..., None] * dirs[:, None]
        rgb_c, sig_c = self._eval(self.coarse, pts, dirs[:, None].expand_as(pts))
        out_c = volume_render(rgb_c, sig_c, t_c, far)
        with torch.no_grad():
            t_f = _sample_pdf(t_c, far, out_c["weights"], self.num_fine, perturb)
        t_all, _ = torch.sort(torch.cat([t_c, t_f], dim=1), dim=1)
        pts = origins[:, None] + t_all[..., None] * dirs[:, None]
        rgb_f, sig_f = self._eval(self.fine, pts, dirs[:, None].expand_as(pts))
        out = volume_render(rgb_f, sig_f, t_all, far)
        res = {"color": out["color"], "depth": out["depth"], "opacity": out["opacity"]}
        if return_coarse:
            res["color_coarse"] = out_c["color"]
        return res


def _sample_pdf(t, far, weights, n, perturb):
    """Inverse-transform samples (R, n) from piecewise-constant weights on segments of ``t``."""
    edges = torch.cat([t, torch.full_like(t[:, :1], far)], dim=1)
    w = weights + 1e-5
    cdf = torch.cumsum(w / w.sum(dim=1, keepdim=True), dim=1)
    cdf = torch.cat([torch.zeros_like(cdf[:, :1]), cdf], dim=1)
    if perturb:
        u = torch.rand(t.shape[0], n, device=t.device)
    else:
        u = torch.linspace(0.5 / n, 1 - 0.5 / n, n, device=t.device).expand(t.shape[0], n)
    u = u.contiguous()
    idx = torch.searchsorted(cdf, u, right=True).clamp(1, cdf.shape[1] - 1)
    c0, c1 = cdf.gather(1, idx - 1), cdf.gather(1, idx)
    e0, e1 = edges.gather(1, idx - 1), edges.gather(1, idx)
    frac = (u - c0) / (c1 - c0).clamp_min(1e-8)
    return e0 + frac * (e1 - e0)


def fit_vanilla(clip, *, duration: float = 600.0, seed: int = 0, threads: int | None = None,
                width: int = 180, height: int = 240, batch_rays: int = 256, lr: float = 5e-4,
                trace_every: float | None = None, eval_stride: int = 4, progress=True,
                device: str = "cpu") -> dict:
    """Train a :class:`VanillaNeRF` on a clip for ``duration`` seconds (same split and training
    size as :func:`~nerflocbench.nerf.fit.fit_clip`), Adam lr 5e-4 decaying 10x per 250k
    steps as in the paper.

    Held-out PSNR is evaluated on every ``eval_stride``-th pixel row/column of the held-out
    frames (a full render of 12 frames would take many minutes on a CPU).

    Returns dict ``field``, ``psnr_heldout`` (dB, strided), ``train_seconds``, ``iterations``,
    ``trace`` [(seconds, iteration, PSNR)] (when ``trace_every``), ``near``, ``far``.
    """
    from ..devices import resolve_device
    from .bounds import scene_bounds
    from .fit import evaluate, heldout_split, load_views

    dev = resolve_device(device)
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        lo, hi = scene_bounds(clip)
        c2w = np.asarray(clip.cam_to_world)
        pts = np.asarray(clip.points_world).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(1)]
        center = (lo + hi) / 2
        # far: beyond every capture point seen from every camera (the background), 1.2x
        cams = c2w[:, :3, 3]
        ref = np.concatenate([pts, [lo, hi]]) if len(pts) else np.stack([lo, hi])
        far = 1.2 * float(np.percentile(np.linalg.norm(ref[None] - cams[:, None], axis=-1), 99.5))
        scale = max(float(np.linalg.norm(hi - lo)) / 2, far / 3)
        field = VanillaNeRF(center, scale, near=0.05, far=far).to(dev)
        images, ks = load_views(clip, width, height)
        train_idx, held_idx = heldout_split(clip.num_frames)
        o_, d_, c_ = [], [], []
        for i in train_idx:
            o, d, _ = view_rays(ks[i], c2w[i], height, width)
            o_.append(o), d_.append(d), c_.append(images[i].reshape(-1, 3))
        ro = torch.from_numpy(np.concatenate(o_)).to(dev)
        rd = torch.from_numpy(np.concatenate(d_)).to(dev)
        rc = torch.from_numpy(np.concatenate(c_)).to(dev)
        opt = torch.optim.Adam(field.parameters(), lr=lr)
        trace, spent, it = [], 0.0, 0
        next_trace = trace_every
        with Progress(f"vanilla {clip.clip_id}", total=None, enabled=bool(progress)) as bar:
            while spent < duration:
                t0 = time.perf_counter()
                sel = torch.randint(0, ro.shape[0], (batch_rays,), generator=gen).to(dev)
                out = field.render_rays(ro[sel], rd[sel], perturb=True, return_coarse=True)
                loss = ((out["color"] - rc[sel]) ** 2).mean() + \
                    ((out["color_coarse"] - rc[sel]) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                for g in opt.param_groups:
                    g["lr"] = lr * 0.1 ** (it / 250000)
                it += 1
                spent += time.perf_counter() - t0
                bar.advance(1, info=f"loss {float(loss.detach()):.4f}")
                if next_trace is not None and spent >= next_trace and spent < duration:
                    ps, _ = evaluate(field, clip, images, ks, held_idx, height, width,
                                     stride=eval_stride, device=dev)
                    trace.append((round(spent, 1), it, round(ps, 3)))
                    next_trace += trace_every
        ps, _ = evaluate(field, clip, images, ks, held_idx, height, width, stride=eval_stride,
                         device=dev)
        trace.append((round(spent, 1), it, round(ps, 3)))
        return {"field": field, "psnr_heldout": ps, "train_seconds": spent, "iterations": it,
                "trace": trace, "near": 0.05, "far": far, "eval_stride": eval_stride}
    finally:
        if threads is not None:
            torch.set_num_threads(old)
