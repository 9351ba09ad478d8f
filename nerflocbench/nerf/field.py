"""Radiance fields: the interface the toolkit sees, and the default explicit-grid field.

Everything is in the world frame of the clip, metres; directions are unit vectors; densities
are per metre.

- :class:`RadianceField` is the interface: ``query(xyz, dirs) -> (rgb, sigma)`` plus an optional
  ``background(dirs)``. Plug in another trained NeRF by subclassing it (or duck-typing
  ``query``/``background``/``render_rays``).
- :class:`GridField` is the default: a dense density grid and a dense RGB grid (direct colour
  per voxel) over a warped, contracted space: an *inner box* (the region the cameras converge
  on, from cameras and the capture's feature points) gets ``inner_fraction`` of the voxels per
  axis at uniform resolution; everything outside is contracted (mip-NeRF 360 style, in the
  inf-norm) into the outer shell of the same grid, so the far ground and background are
  modelled too. A small colour map by ray direction models what lies beyond. An occupancy grid
  skips empty space when rendering.
"""

from __future__ import annotations

import json
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from .compositing import composite_selected, volume_render


class RadianceField(nn.Module):
    """The interface of a radiance field (world frame, metres).

    Subclasses implement :meth:`query`; they may override :meth:`background`,
    :meth:`density`, :meth:`color` (faster partial queries) and :meth:`render_rays` (their own
    sampling). To be saved with :func:`~nerflocbench.nerf.storage.save_field` they also implement
    :meth:`config` (JSON-able keyword arguments of the constructor) and are registered in
    :data:`FIELD_TYPES`.
    """

    #: default near distance of :meth:`render_rays`, metres along the ray
    near: float = 0.05

    def query(self, xyz: torch.Tensor, dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour and density at points.

        Args:
            xyz: (..., 3) world points, metres.
            dirs: (..., 3) unit viewing directions (from the camera towards the point).

        Returns:
            rgb (..., 3) in [0, 1] and sigma (...) >= 0, per metre.
        """
        raise NotImplementedError

    def background(self, dirs: torch.Tensor) -> torch.Tensor | None:
        """Colour (..., 3) in [0, 1] seen along unit directions (..., 3) beyond the field, or None."""
        return None

    def density(self, xyz: torch.Tensor) -> torch.Tensor:
        """sigma (...) >= 0 per metre at world points (..., 3)."""
        dirs = torch.zeros_like(xyz)
        dirs[..., 2] = 1.0
        return self.query(xyz, dirs)[1]

    def color(self, xyz: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """rgb (..., 3) in [0, 1] at world points (..., 3) seen along unit dirs (..., 3)."""
        return self.query(xyz, dirs)[0]

    def render_rays(self, origins: torch.Tensor, dirs: torch.Tensor, near=None, far=None,
                    num_samples: int = 192) -> dict:
        """Render rays with the field's own sampling, composited with its background.

        The default: ``num_samples`` uniform samples in [near, far] metres along unit ``dirs``
        (far defaults to 10 m), :func:`volume_render`, then ``(1 - opacity) * background``.

        Args:
            origins: (R, 3) world, metres. dirs: (R, 3) unit directions.
            near, far: floats or (R,) metres along the ray.

        Returns:
            dict ``color`` (R, 3), ``depth`` (R,) metres along the ray (not divided by
            opacity), ``opacity`` (R,).
        """
        near = self.near if near is None else near
        far = 10.0 if far is None else far
        r = origins.shape[0]
        near_t = torch.as_tensor(near, dtype=origins.dtype, device=origins.device).expand(r)
        far_t = torch.as_tensor(far, dtype=origins.dtype, device=origins.device).expand(r)
        s = torch.linspace(0, 1, num_samples + 1, device=origins.device)[:-1]
        t = near_t[:, None] + (far_t - near_t)[:, None] * s
        pts = origins[:, None] + t[..., None] * dirs[:, None]
        rgb, sigma = self.query(pts, dirs[:, None].expand_as(pts))
        out = volume_render(rgb, sigma, t, far_t)
        bg = self.background(dirs)
        if bg is not None:
            out["color"] = out["color"] + (1 - out["opacity"])[:, None] * bg
        return out

    def config(self) -> dict:
        """JSON-able constructor keyword arguments (for saving)."""
        raise NotImplementedError


# ----------------------------------------------------------------------------- trilinear gather
def gather_rows(grid: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``grid[idx]`` for a (V, C) grid and (P, K) indices -> (P, K, C), the same values.

    ``index_select`` of whole rows is faster than advanced indexing on CPU (the whole gather,
    forward and backward, 1.3-1.4x: ``benchmarks/fit_speed.py``)."""
    return torch.index_select(grid, 0, idx.reshape(-1)).reshape(*idx.shape, grid.shape[1])


def _pair_view(x: torch.Tensor) -> torch.Tensor:
    """A contiguous real (M, C) tensor with C even as complex (M, C / 2) (two channels per
    element; complex addition adds each part on its own, so sums are bit for bit those of
    the real channels), or ``x`` itself where there is no such view."""
    if x.shape[-1] % 2 or x.dtype not in (torch.float32, torch.float64) or \
            not x.is_contiguous() or x.device.type != "cpu":     # measured on CPU only
        return x
    return x.view(torch.complex64 if x.dtype == torch.float32 else torch.complex128)


class _Gather(torch.autograd.Function):
    """out (P, C) = sum_c w[:, c] * grid[idx[:, c]]; backward scatters with index_add_.

    The weights' gradient (``sum_ch grad_out * grid[idx]``, (P, K)) is computed only when the
    weights require it (the points move: pose refinement, test-time alignment); the grid's
    only when the grid requires it (not when a frozen field is aligned to a frame)."""

    @staticmethod
    def forward(ctx, grid, idx, w):
        ctx.num_rows = grid.shape[0]
        if grid.shape[1] == 1:
            rows = grid[:, 0][idx].unsqueeze(-1)
            out = (rows[..., 0] * w).sum(dim=1, keepdim=True)
        else:
            rows = gather_rows(grid, idx)
            out = (rows * w.unsqueeze(-1)).sum(dim=1)
        # the gathered rows (P, K, C) are what the weights' gradient reads: kept rather than
        # gathered again (the gather is the step's most expensive operation)
        ctx.save_for_backward(idx, w, rows if ctx.needs_input_grad[2] else None)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        idx, w, rows = ctx.saved_tensors
        grad = grad_w = None
        c = grad_out.shape[1]
        if ctx.needs_input_grad[0]:
            grad = torch.zeros(ctx.num_rows, c, dtype=grad_out.dtype, device=grad_out.device)
            contrib = (w.unsqueeze(-1) * grad_out.unsqueeze(1)).reshape(-1, c)
            # the same additions in the same order, two channels at a time (fewer, wider
            # elements)
            _pair_view(grad).index_add_(0, idx.reshape(-1), _pair_view(contrib))
        if ctx.needs_input_grad[2]:
            grad_w = (rows * grad_out.unsqueeze(1)).sum(dim=-1)
        return grad, None, grad_w


def trilinear_corners(g: torch.Tensor, res: int) -> tuple[torch.Tensor, torch.Tensor]:
    """8-corner indices (P, 8) into a flattened res^3 grid and weights (P, 8) for grid coords.

    ``g`` (P, 3) are continuous vertex coordinates in [0, res - 1] (x, y, z order; flat index
    ``(x * res + y) * res + z``).
    """
    g = g.clamp(0, res - 1 - 1e-4)
    i0 = g.floor()
    f = g - i0
    i0 = i0.long()
    base = (i0[:, 0] * res + i0[:, 1]) * res + i0[:, 2]
    offs = torch.tensor([(a * res + b) * res + c for a in (0, 1) for b in (0, 1) for c in (0, 1)],
                        device=g.device)
    idx = base[:, None] + offs
    fx, fy, fz = f.unbind(1)
    wx, wy, wz = (1 - fx, fx), (1 - fy, fy), (1 - fz, fz)
    # (wx * wy) * wz per corner, in the corners' order, on whole columns (1.8x faster than one
    # broadcast product over (P, 2, 2, 2), the same numbers: benchmarks/fit_speed.py)
    wxy = [a * b for a in wx for b in wy]
    w = torch.stack([ab * c for ab in wxy for c in wz], dim=1)
    return idx, w


def gather(grid: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of ``grid`` (V, C) at precomputed corners -> (P, C)."""
    return _Gather.apply(grid, idx, w)


# ----------------------------------------------------------------------------- grid field

class GridField(RadianceField):
    """Dense density + direct RGB grids over a warped, contracted space, with a background map.

    Space: ``u = (x - center) / half_extent`` (inner box = |u|_inf <= 1). With
    ``d = |u|_inf`` the warped coordinate is ``w = f u`` inside and
    ``w = u (1 - (1 - f) / d) / d`` outside (f = ``inner_fraction``), so the inner box spans
    ``[-f, f]`` and infinity maps to ``|w|_inf = 1``. A grid of ``res^3`` vertices covers
    ``[-1, 1]^3`` of ``w``. Density: ``softplus(interp(raw)) / density_unit`` per metre (raw
    densities are per inner cell, so a surface needs raw ~ 5, not ~ 100s); colour:
    ``sigmoid(interp(raw_rgb))`` (view-independent). Background: ``sigmoid`` of an
    equirectangular map (``bg_res`` x 2 ``bg_res``) by direction (world +y up).

    Args:
        center, half_extent: (3,) inner box, world metres.
        res: grid vertices per axis.
        inner_fraction: share of each axis given to the inner box.
        bg_res: rows of the background map.
        init_sigma: initial opacity of one cell (the density starts at the value giving this
            opacity over each cell's metric size). A too transparent start (1e-4) lets the
            background map explain the images first, and geometry forms late (README,
            "Measurements behind the defaults").
        occ_threshold: a cell is skipped when the opacity of its densest corner over the cell
            is below ``min(occ_threshold, mean opacity)``. Hidden cells behind surfaces stay
            occupied but cost nothing after early termination.
        far: how far the outer shell is sampled, in units of the inner half extent.
        samples_per_voxel: samples per ray per grid cell across the inner box (and across the
            outer shell), before empty-space skipping; the counts grow with ``res``.
        samples_front: samples between the camera and the inner box.
        cull_transmittance: samples behind the point where a nearest-vertex estimate of the
            transmittance falls below this are dropped (early ray termination).
    """

    def __init__(self, center, half_extent, res: int = 128, inner_fraction: float = 0.75,
                 bg_res: int = 16, init_sigma: float = 1e-2, far: float = 64.0,
                 samples_per_voxel: float = 1.5, samples_front: int = 8,
                 occ_threshold: float = 5e-3, cull_transmittance: float = 1e-3):
        super().__init__()
        self.res = int(res)
        self.inner_fraction = float(inner_fraction)
        self.bg_res = int(bg_res)
        self.init_sigma = float(init_sigma)
        self.far_scale = float(far)
        self.samples_per_voxel = float(samples_per_voxel)
        self.samples_front = int(samples_front)
        self.cull_transmittance = float(cull_transmittance)
        self.occ_threshold = float(occ_threshold)
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32).reshape(3))
        self.register_buffer("half_extent",
                             torch.as_tensor(half_extent, dtype=torch.float32).reshape(3))
        r3 = self.res ** 3
        # one (res^3, 4) grid: raw density (per cell, softplus) then raw rgb (sigmoid)
        self.grid = nn.Parameter(torch.cat([self._initial_density(self.res),
                                            torch.zeros(r3, 3)], dim=1))
        self.bg_map = nn.Parameter(torch.zeros(1, 3, self.bg_res, 2 * self.bg_res))
        self.register_buffer("occupancy", torch.ones((self.res - 1) ** 3, dtype=torch.bool))

    # ------------------------------------------------------------------ config / persistence
    def config(self) -> dict:
        return {"center": [float(v) for v in self.center], "half_extent":
                [float(v) for v in self.half_extent], "res": self.res,
                "inner_fraction": self.inner_fraction, "bg_res": self.bg_res,
                "init_sigma": self.init_sigma, "far": self.far_scale,
                "samples_per_voxel": self.samples_per_voxel, "samples_front": self.samples_front,
                "occ_threshold": self.occ_threshold,
                "cull_transmittance": self.cull_transmittance}

    @property
    def bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Inner box (lo (3,), hi (3,)), world metres."""
        return self.center - self.half_extent, self.center + self.half_extent

    # ------------------------------------------------------------------ space
    def warp(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (P, 3) -> warped contracted coordinates (P, 3) in [-1, 1]."""
        u = (xyz - self.center) / self.half_extent
        d = u.abs().amax(dim=-1, keepdim=True).clamp_min(1e-6)
        f = self.inner_fraction
        scale = torch.where(d <= 1, torch.full_like(d, f), (1 - (1 - f) / d) / d)
        return u * scale

    def grid_coords(self, xyz: torch.Tensor) -> torch.Tensor:
        """World points (P, 3) -> continuous vertex coordinates (P, 3) in [0, res - 1]."""
        return (self.warp(xyz) + 1) * (0.5 * (self.res - 1))

    def occupied(self, g: torch.Tensor) -> torch.Tensor:
        """Occupancy (P,) bool of the cells holding grid coords ``g`` (P, 3)."""
        rc = self.res - 1
        c = g.long().clamp_(0, rc - 1)
        return self.occupancy[(c[:, 0] * rc + c[:, 1]) * rc + c[:, 2]]

    # ------------------------------------------------------------------ queries
    @property
    def density_unit(self) -> float:
        """Metres per density unit of the grid: the inner cell size (raw densities are per cell)."""
        return float(self.half_extent.mean()) * 2.0 / ((self.res - 1) * self.inner_fraction)

    @property
    def density_grid(self) -> torch.Tensor:
        """(res^3, 1) view of the raw density channel."""
        return self.grid[:, :1]

    @property
    def rgb_grid(self) -> torch.Tensor:
        """(res^3, 3) view of the raw colour channels."""
        return self.grid[:, 1:]

    def _both_from(self, idx, w):
        v = gather(self.grid, idx, w)
        return torch.sigmoid(v[:, 1:]), F.softplus(v[:, 0]) / self.density_unit

    def _sigma_from(self, idx, w):
        if torch.is_grad_enabled() and self.grid.requires_grad:
            v = gather(self.grid[:, :1].contiguous(), idx, w)[:, 0]
        else:  # no copy of the channel
            v = (self.grid.detach()[:, 0][idx] * w).sum(dim=1)
        return F.softplus(v) / self.density_unit

    def _rgb_from(self, idx, w):
        if torch.is_grad_enabled() and self.grid.requires_grad:
            v = gather(self.grid[:, 1:].contiguous(), idx, w)
        else:
            v = (gather_rows(self.grid.detach(), idx)[..., 1:] * w.unsqueeze(-1)).sum(dim=1)
        return torch.sigmoid(v)

    def query(self, xyz, dirs):
        shape = xyz.shape[:-1]
        idx, w = trilinear_corners(self.grid_coords(xyz.reshape(-1, 3)), self.res)
        rgb, sigma = self._both_from(idx, w)
        return rgb.reshape(*shape, 3), sigma.reshape(shape)

    def density(self, xyz):
        shape = xyz.shape[:-1]
        idx, w = trilinear_corners(self.grid_coords(xyz.reshape(-1, 3)), self.res)
        return self._sigma_from(idx, w).reshape(shape)

    def color(self, xyz, dirs):
        shape = xyz.shape[:-1]
        idx, w = trilinear_corners(self.grid_coords(xyz.reshape(-1, 3)), self.res)
        return self._rgb_from(idx, w).reshape(*shape, 3)

    def background(self, dirs):
        shape = dirs.shape[:-1]
        d = dirs.reshape(-1, 3)
        az = torch.atan2(d[:, 2], d[:, 0]) / math.pi                  # [-1, 1]
        el = -torch.asin(d[:, 1].clamp(-1, 1)) / (math.pi / 2)       # up -> -1 (top row)
        grid = torch.stack([az, el], dim=-1).reshape(1, 1, -1, 2)
        col = F.grid_sample(self.bg_map, grid, mode="bilinear", padding_mode="border",
                            align_corners=False)
        return torch.sigmoid(col.reshape(3, -1).t()).reshape(*shape, 3)

    # ------------------------------------------------------------------ sampling + render
    def sample_t(self, origins, dirs, near):
        """Sample distances (R, N) metres along unit rays, and where each ray's last segment ends.

        Pieces: ``samples_front`` uniform from near to the inner-box entry,
        ``samples_per_voxel * res * inner_fraction`` uniform across the box,
        ``samples_per_voxel * res * (1 - inner_fraction)`` from the exit (or near, for rays missing the
        box) outwards, uniform in 1 / (t - t_exit + L) (L = mean half extent), up to
        ``far * L`` beyond the exit.
        """
        u_o = (origins - self.center) / self.half_extent
        u_d = dirs / self.half_extent
        inv = 1.0 / torch.where(u_d.abs() < 1e-9, torch.full_like(u_d, 1e-9), u_d)
        t1 = (-1 - u_o) * inv
        t2 = (1 - u_o) * inv
        t_in = torch.minimum(t1, t2).amax(dim=-1)
        t_out = torch.maximum(t1, t2).amin(dim=-1)
        hit = t_out > torch.maximum(t_in, near)
        a = torch.where(hit, torch.maximum(t_in, near), near)
        b = torch.where(hit, t_out, near)
        dev = origins.device
        nf = self.samples_front
        ni = max(8, int(math.ceil(self.samples_per_voxel * self.res * self.inner_fraction)))
        no = max(8, int(math.ceil(self.samples_per_voxel * self.res * (1 - self.inner_fraction))))
        sf = torch.arange(nf, device=dev, dtype=origins.dtype) / nf
        si = torch.arange(ni, device=dev, dtype=origins.dtype) / ni
        so = torch.arange(no, device=dev, dtype=origins.dtype) / no
        length = float(self.half_extent.mean())
        t_front = near[:, None] + (a - near)[:, None] * sf
        t_inner = a[:, None] + (b - a)[:, None] * si
        # s/(1-s) spacing, s in [0, smax]: t = b + L s / (1 - s)
        smax = self.far_scale / (1 + self.far_scale)
        so = so * smax
        t_outer = b[:, None] + length * (so / (1 - so))
        t = torch.cat([t_front, t_inner, t_outer], dim=1)
        t_far = b + length * self.far_scale
        return t, t_far

    def render_rays(self, origins, dirs, near=None, far=None, num_samples=None,
                    return_extras: bool = False):
        """Occupancy-skipping render of unit rays (R, 3), composited with the background.

        Samples come from :meth:`sample_t`; samples in empty occupancy cells are dropped
        (density 0), and so are samples behind the point where a nearest-vertex estimate of
        the transmittance falls below ``cull_transmittance``. ``far`` is ignored (the outer shell reaches
        infinity; the background map lies beyond). Returns ``color`` (R, 3), ``depth`` (R,)
        metres along the ray (not divided by opacity), ``opacity`` (R,).

        Rays that require gradients (``origins`` or ``dirs``, e.g. corrected by
        :class:`~nerflocbench.nerf.pose_refine.PoseCorrections`) get them through the kept
        samples' positions (trilinear weights) and the background's direction; the samples'
        depths and which are kept are decided on the detached rays.
        """
        r = origins.shape[0]
        near_v = self.near if near is None else near
        near_t = torch.as_tensor(near_v, dtype=origins.dtype, device=origins.device).expand(r)
        near_t = near_t.contiguous()
        # rays that require gradients (pose refinement): the samples' depths and which samples
        # are kept come from the rays as they are; the points then move with the rays
        ray_grad = torch.is_grad_enabled() and (origins.requires_grad or dirs.requires_grad)
        o_fix, d_fix = (origins.detach(), dirs.detach()) if ray_grad else (origins, dirs)
        t, t_far = self.sample_t(o_fix, d_fix, near_t)
        n = t.shape[1]
        delta = torch.cat([t[:, 1:] - t[:, :-1], (t_far - t[:, -1])[:, None]], dim=1)
        with torch.no_grad():
            pts = o_fix[:, None, :] + t[..., None] * d_fix[:, None, :]
            g = self.grid_coords(pts.reshape(-1, 3))
            mask = self.occupied(g) & (delta.reshape(-1) > 0)
            if self.cull_transmittance > 0:
                # early termination from a cheap nearest-vertex density estimate
                sel0 = mask.nonzero()[:, 0]
                gi = g[sel0].round().long()
                rv = self.res
                raw = self.grid.detach()[(gi[:, 0] * rv + gi[:, 1]) * rv + gi[:, 2], 0]
                sd0 = torch.zeros(r * n, dtype=raw.dtype, device=raw.device)
                sd0[sel0] = F.softplus(raw) / self.density_unit * delta.reshape(-1)[sel0]
                before = torch.cumsum(sd0.reshape(r, n), dim=1) - sd0.reshape(r, n)
                mask &= (before.reshape(-1) < -math.log(self.cull_transmittance))
            sel = mask.nonzero()[:, 0]
            if not ray_grad:
                idx, w = trilinear_corners(g[sel], self.res)
        if ray_grad:
            ray = sel // n
            p_sel = origins[ray] + t.reshape(-1)[sel, None] * dirs[ray]
            idx, w = trilinear_corners(self.grid_coords(p_sel), self.res)
        rgb, sigma = self._both_from(idx, w)
        out = composite_selected(sigma, rgb, sel, delta, t, self.background(dirs))
        weights = out.pop("weights")
        if return_extras:
            out.update(weights=weights, t=t, num_samples=int(sel.numel()))
        return out

    # ------------------------------------------------------------------ training helpers
    @torch.no_grad()
    def _initial_density(self, res: int) -> torch.Tensor:
        """Raw density (res^3, 1) giving every vertex an opacity ``init_sigma`` over its cell."""
        size = self.cell_sizes(res, vertices=True)
        unit = float(self.half_extent.mean()) * 2.0 / ((res - 1) * self.inner_fraction)
        sigma = -math.log1p(-self.init_sigma) / size * unit  # per grid unit
        raw = sigma + torch.log(-torch.expm1(-sigma))  # inverse softplus
        return raw.reshape(-1, 1)

    @torch.no_grad()
    def cell_sizes(self, res: int | None = None, vertices: bool = False) -> torch.Tensor:
        """Approximate metric size of each cell ((res-1)^3 flattened; res^3 at the vertices
        with ``vertices=True``) along a radial ray, metres."""
        res = self.res if res is None else res
        rc = res - 1
        if vertices:
            c = torch.linspace(-1, 1, res, device=self.center.device)
        else:
            c = (torch.arange(rc, dtype=torch.float32, device=self.center.device) + 0.5) / rc * 2 - 1
        cx, cy, cz = torch.meshgrid(c, c, c, indexing="ij")
        rho = torch.stack([cx, cy, cz]).abs().amax(dim=0).reshape(-1)
        f = self.inner_fraction
        dw = 2.0 / rc
        s = float(self.half_extent.mean())
        d = ((1 - f) / (1 - rho).clamp_min(1e-3)).clamp_min(1.0)
        return torch.where(rho <= f, torch.full_like(rho, s * dw / f), s * dw * d * d / (1 - f))

    @torch.no_grad()
    def update_occupancy(self, threshold: float | None = None) -> float:
        """Recompute the occupancy grid from the density grid; returns the occupied fraction.

        A cell is occupied when the alpha of its largest corner density over the cell's metric
        size exceeds ``min(threshold, mean alpha)`` (so it can never prune everything).
        """
        th = self.occ_threshold if threshold is None else threshold
        r = self.res
        raw = self.grid.detach()[:, 0].reshape(1, 1, r, r, r)
        mx = F.max_pool3d(raw, kernel_size=2, stride=1).reshape(-1)
        sigma = F.softplus(mx) / self.density_unit
        alpha = 1 - torch.exp(-sigma * self.cell_sizes())
        th = min(th, float(alpha.mean()))
        self.occupancy = alpha >= th
        return float(self.occupancy.float().mean())

    @torch.no_grad()
    def upsample(self, res: int) -> None:
        """Grow the grids to ``res`` vertices per axis (trilinear, corners aligned)."""
        old = self.res

        def up(p, c):
            v = p.detach().reshape(old, old, old, c).permute(3, 0, 1, 2)[None]
            v = F.interpolate(v, size=(res, res, res), mode="trilinear", align_corners=True)
            return nn.Parameter(v[0].permute(1, 2, 3, 0).reshape(-1, c).contiguous())

        old_unit = self.density_unit
        self.grid = up(self.grid, 4)
        self.res = int(res)
        # keep sigma per metre: raw densities are per cell, cells shrink by old/new
        with torch.no_grad():
            sig = F.softplus(self.grid[:, 0]) * (self.density_unit / old_unit)
            self.grid[:, 0] = sig + torch.log(-torch.expm1(-sig.clamp_min(1e-30)))
        self.occupancy = torch.ones((self.res - 1) ** 3, dtype=torch.bool,
                                    device=self.grid.device)

    def total_variation(self) -> torch.Tensor:
        """Mean squared difference of neighbouring density vertices (a TV regulariser)."""
        r = self.res
        v = self.grid[:, 0].reshape(r, r, r)
        return ((v[1:] - v[:-1]).pow(2).mean() + (v[:, 1:] - v[:, :-1]).pow(2).mean()
                + (v[:, :, 1:] - v[:, :, :-1]).pow(2).mean())


#: name -> class, for :func:`~nerflocbench.nerf.storage.load_field`
FIELD_TYPES: dict[str, type] = {"GridField": GridField}


def register_field(cls: type) -> type:
    """Register a :class:`RadianceField` subclass so saved fields of it can be loaded."""
    FIELD_TYPES[cls.__name__] = cls
    return cls


def field_config_json(field: RadianceField) -> str:
    """``{"type": class name, "config": field.config()}`` as JSON."""
    return json.dumps({"type": type(field).__name__, "config": field.config()})
