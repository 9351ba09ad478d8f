"""The chunked query and render path of one view, and rendering a view's image or pixels.

The compositing itself (``volume_render``, as the NeRF paper writes it) is
:mod:`.compositing`'s.

Conventions: world frame of the clip, metres. Rays of a view come from
:func:`nerflocbench.geometry.cameras.camera_rays`: pixel centres, directions with a unit
camera-z component, so the ray parameter ``t`` *is* the camera depth z of the point
``o + t d`` and the metric length of a parameter step ``dt`` is ``dt * |d|`` (``ray_norm``).
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import torch
import torch.nn.functional as F

from ..geometry.cameras import camera_rays, invert_pose
from .compositing import composite_selected, volume_render
from .field import GridField, RadianceField

#: Default density below which :func:`render_view` does not evaluate a sample's colour (stored
#: as 0), per metre. A sample with sigma < 0.01 /m over a 5 cm segment has opacity < 5e-4.
DEFAULT_SKIP_SIGMA = 1e-2


def _box_slab(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Ray/box intersection (slab method): entry and exit parameters (...,), inf-safe."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        t1 = (lo - origins) * inv
        t2 = (hi - origins) * inv
    t_in = np.minimum(t1, t2).max(axis=-1)
    t_out = np.maximum(t1, t2).min(axis=-1)
    return t_in, t_out


def near_far_for_view(bounds, cam_to_world, k, height: int, width: int, min_near: float = 0.05
                      ) -> tuple[float, float]:
    """Camera-depth range in which the scene bounds are seen from a view.

    Every pixel-centre ray (unit camera-z directions) is intersected with the box
    ``bounds = (lo (3,), hi (3,))`` (world, metres); ``near`` is the smallest entry depth and
    ``far`` the largest exit depth over the rays that hit it, ``near`` clipped to
    ``>= min_near``. Depths are camera z in metres (= the ray parameter of unit-z rays). A view
    that sees none of the box gets the depth range of the box corners (clipped the same way).

    Args:
        bounds: (lo (3,), hi (3,)) world box, metres (see :func:`~nerflocbench.nerf.bounds.scene_bounds`).
        cam_to_world: (4, 4) OpenCV camera -> world.
        k: (3, 3) intrinsics of an image ``height`` x ``width``.

    Returns:
        (near, far) floats, metres of camera depth, ``min_near <= near < far``.
    """
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    c2w = np.asarray(cam_to_world, dtype=np.float64)
    o, d = camera_rays(np.asarray(k, dtype=np.float64), height, width, c2w)
    t_in, t_out = _box_slab(o, d, lo, hi)
    hit = t_out > np.maximum(t_in, min_near)
    if hit.any():
        near = float(np.maximum(t_in[hit], min_near).min())
        far = float(t_out[hit].max())
    else:
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        z = (corners @ invert_pose(c2w)[:3, :3].T + invert_pose(c2w)[:3, 3])[:, 2]
        near, far = max(float(z.min()), min_near), max(float(z.max()), min_near)
    if far <= near:
        far = near + 1e-3
    return near, far


@torch.no_grad()
def render_view_reference(field, k, cam_to_world, height: int, width: int, t, far, *,
                          chunk: int = 1 << 18, skip_sigma: float = DEFAULT_SKIP_SIGMA,
                          render_color: bool = True, device=None) -> dict:
    """What :func:`render_view` computes, written plainly (any field; the specification the
    fast path is tested against). Query a field on the samples of one view, and render it,
    in chunks.

    Rays: :func:`~nerflocbench.geometry.cameras.camera_rays` (pixel centres, unit camera-z
    directions ``d``), so sample k of pixel (i, j) is the world point ``o + t_k d`` at camera
    depth ``t_k`` metres.

    What is computed:

    - ``samples[..., 3]``: the field's density sigma (per metre) at every sample.
    - ``samples[..., :3]``: the field's colour at the sample (view direction ``d / |d|``), only
      where ``sigma > skip_sigma`` (default 0.01 /m, i.e. opacity < 5e-4 over 5 cm); 0 elsewhere.
    - ``depth``, ``opacity``: :func:`volume_render` of exactly these N samples with
      ``delta_k = (t_{k+1} - t_k) |d|`` and the last segment ending at ``far``; ``depth`` is
      camera depth in metres, not divided by ``opacity``. No background.
    - ``color``: the field's *own* full render of each ray (``field.render_rays`` from the
      field's near, with its own sampling, e.g. occupancy-guided in the default grid field, and
      composited with its background), not a render of the N samples above.

    Memory is bounded by ``chunk`` points at a time (about 100 bytes per point in flight).

    Args:
        field: a :class:`~nerflocbench.nerf.field.RadianceField`.
        k: (3, 3) intrinsics for an image ``height`` x ``width`` (pixels).
        cam_to_world: (4, 4) OpenCV camera -> world, metres.
        t: (N,) increasing camera depths, metres.
        far: float, camera depth where the last segment ends (metres).

    Returns:
        dict of float32 numpy arrays: ``samples`` (H, W, N, 4) rgb + sigma, ``color`` (H, W, 3),
        ``depth`` (H, W), ``opacity`` (H, W).
    """
    if device is None:
        try:
            device = next(field.parameters()).device
        except (StopIteration, AttributeError):
            device = torch.device("cpu")
    k_t = torch.as_tensor(np.asarray(k, dtype=np.float64), dtype=torch.float64)
    c2w_t = torch.as_tensor(np.asarray(cam_to_world, dtype=np.float64), dtype=torch.float64)
    o, d = camera_rays(k_t, height, width, c2w_t)
    o = o.reshape(-1, 3).float().to(device)
    d = d.reshape(-1, 3).float().to(device)
    norm = d.norm(dim=-1)
    udir = d / norm[:, None]
    t_s = torch.as_tensor(np.asarray(t, dtype=np.float32), device=device)
    n = t_s.shape[0]
    num_rays = o.shape[0]
    samples = torch.zeros(num_rays, n, 4, dtype=torch.float32)
    depth = torch.zeros(num_rays)
    opacity = torch.zeros(num_rays)
    rays_per_chunk = max(1, chunk // n)
    for s in range(0, num_rays, rays_per_chunk):
        e = min(num_rays, s + rays_per_chunk)
        pts = o[s:e, None, :] + t_s[None, :, None] * d[s:e, None, :]
        sig = field.density(pts.reshape(-1, 3)).reshape(e - s, n)
        rgb = torch.zeros(e - s, n, 3, device=device)
        keep = sig > skip_sigma
        if keep.any():
            dirs = udir[s:e, None, :].expand(-1, n, -1)
            rgb[keep] = field.color(pts[keep], dirs[keep]).to(rgb.dtype)
        out = volume_render(rgb, sig, t_s, float(far), norm[s:e])
        samples[s:e, :, :3] = rgb.float().cpu()
        samples[s:e, :, 3] = sig.float().cpu()
        depth[s:e] = out["depth"].float().cpu()
        opacity[s:e] = out["opacity"].float().cpu()
    color = torch.zeros(num_rays, 3)
    if render_color:
        ray_chunk = max(1, chunk // 64)
        for s in range(0, num_rays, ray_chunk):
            e = min(num_rays, s + ray_chunk)
            color[s:e] = field.render_rays(o[s:e], udir[s:e])["color"].float().cpu()
    return {
        "samples": samples.reshape(height, width, n, 4).numpy(),
        "color": color.reshape(height, width, 3).numpy(),
        "depth": depth.reshape(height, width).numpy(),
        "opacity": opacity.reshape(height, width).numpy(),
    }


# ----------------------------------------------------------------------------- fast path
#: Rays per chunk of the fast path: with the grid field's few hundred samples a ray, tensors
#: of a few MB, which the allocator reuses (larger ones are mapped and page-faulted afresh
#: each chunk, which makes larger chunks slower: docs/MEASUREMENTS.md, "Render chunk size").
FAST_RAYS_PER_CHUNK = 1024
#: Cell indices below this are computed in float32 (exact: integers below 2^24).
FLOAT_INDEX_LIMIT = 2 ** 24


def run_chunks(fn, starts) -> list:
    """``[fn(s) for s in starts]``, on ``torch.get_num_threads()`` Python threads whose torch
    operations each run on one thread, under ``torch.no_grad()``.

    The thread policy of the fast path: its chunks are independent and their operations
    small (a few MB each), and OpenMP's intra-op threads wait for each other at the end of
    every operation, which on a machine busy with other work costs far more than it gains
    (``benchmarks/threads.py``). Python threads over whole chunks never wait for
    each other (torch releases the GIL inside operations): on a busy machine they cost what
    one thread does, on idle CPUs they add up. Every chunk is computed exactly as on one
    thread, so results do not depend on the thread count. Intra-op threads are set to 1 for
    the call and restored after it.
    """
    starts = list(starts)
    threads = torch.get_num_threads()
    workers = min(threads, len(starts))
    if workers <= 1:
        with torch.no_grad():
            return [fn(s) for s in starts]
    from concurrent.futures import ThreadPoolExecutor

    def call(s):
        with torch.no_grad():  # grad mode is per thread
            return fn(s)

    torch.set_num_threads(1)
    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(call, starts))
    finally:
        torch.set_num_threads(threads)


class GridTables:
    """What the fast path reads of a :class:`~nerflocbench.nerf.field.GridField`, built once
    per state of its grid and occupancy (:func:`grid_tables` keeps one per field).

    - ``volume``: (1, 4, Z, Y, X) raw density + raw rgb for ``F.grid_sample`` (trilinear, the
      same interpolation as the field's gather up to float32 rounding), indexed by the warped
      coordinates (x, y, z) themselves (``align_corners=True`` maps [-1, 1] to the vertices).
    - ``raw_density``: (res^3,) the raw density channel, contiguous (the nearest-vertex
      estimate of the field's early ray termination, exactly as it reads it).
    - ``cell_bound``: ((res-1)^3,) per occupancy cell, sigma per metre of its densest corner
      (an upper bound of any sample's nearest-vertex estimate in it), -1 where the cell is
      empty.
    """

    def __init__(self, field):
        res = field.res
        grid = field.grid.detach()
        self.res = res
        self.density_unit = field.density_unit
        # channels-last strides (the 4 values of a vertex side by side): 1.3x faster sampling
        self.volume = grid.reshape(res, res, res, 4).permute(2, 1, 0, 3).contiguous().permute(
            3, 0, 1, 2)[None]
        self.raw_density = grid[:, 0].contiguous()
        mx = F.max_pool3d(self.raw_density.reshape(1, 1, res, res, res), kernel_size=2,
                          stride=1).reshape(-1)
        bound = torch.nan_to_num(F.softplus(mx) / self.density_unit, nan=math.inf)
        self.cell_bound = torch.where(field.occupancy.to(bound.device), bound,
                                      torch.full_like(bound, -1.0))
        # the field's clamp of grid coordinates (res - 1 - 1e-4), in warped units
        self.w_max = (res - 1 - 1e-4) / (0.5 * (res - 1)) - 1.0
        self._key = _tables_key(field)

    def trilinear(self, w: torch.Tensor) -> torch.Tensor:
        """Raw (4, P) density + rgb at warped points ``w`` (P, 3) (clamped like the field)."""
        w = w.clamp(-1.0, self.w_max)
        out = F.grid_sample(self.volume, w.reshape(1, 1, 1, -1, 3), mode="bilinear",
                            padding_mode="border", align_corners=True)
        return out.reshape(4, -1)


def _tables_key(field):
    return (field.res, weakref.ref(field.grid), field.grid._version,
            weakref.ref(field.occupancy), field.occupancy._version, field.grid.device)


def _same_key(a, b) -> bool:
    return (a[0] == b[0] and a[1]() is not None and a[1]() is b[1]() and a[2] == b[2]
            and a[3]() is not None and a[3]() is b[3]() and a[4] == b[4] and a[5] == b[5])


_TABLES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def grid_tables(field) -> GridTables | None:
    """The fast path's :class:`GridTables` of ``field``, or None when the field is not a plain
    :class:`~nerflocbench.nerf.field.GridField` (a subclass may sample or query otherwise:
    it gets the reference path). Rebuilt whenever the grid or the occupancy changed (a
    new tensor, or an in-place update: their version counters)."""
    if type(field) is not GridField:
        return None
    key = _tables_key(field)
    tables = _TABLES.get(field)
    if tables is None or not _same_key(tables._key, key):
        tables = GridTables(field)
        _TABLES[field] = tables
    return tables


def warp_planes(field, origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``field.warp(origins[:, None] + t[..., None] * dirs[:, None])`` of a grid field, bit for
    bit (the same float operations on every element), as three planes (3, R, N).

    ``t``: (R, N), or (N,) shared by the R rays. One plane per coordinate keeps every
    operation contiguous (the field's (P, 3) layout reduces over a size-3 axis and strides
    through columns; ``benchmarks/build.py --compare`` times the fast path against the
    reference).
    """
    f = field.inner_fraction
    u = [(origins[:, k:k + 1] + t * dirs[:, k:k + 1] - field.center[k]) / field.half_extent[k]
         for k in range(3)]
    d = torch.maximum(torch.maximum(u[0].abs(), u[1].abs()), u[2].abs()).clamp_min(1e-6)
    scale = torch.where(d <= 1, torch.full_like(d, f), (1 - (1 - f) / d) / d)
    return torch.stack([uk * scale for uk in u])


def _grid_render_rays(field, tables: GridTables, origins: torch.Tensor, dirs: torch.Tensor
                      ) -> dict:
    """:meth:`GridField.render_rays <nerflocbench.nerf.field.GridField.render_rays>` (from the
    field's near, no gradients) on one chunk of unit rays, computed faster.

    The same samples (``field.sample_t``); the same occupancy decisions (every sample's grid
    coordinates come from the field's own ``warp`` and formula: additions, products and
    quotients only, so the same bits); the same early termination (the field's nearest-vertex
    estimate and cut, evaluated only on the rays whose upper bound from ``cell_bound`` could
    reach the cut: on the others it cannot cut anything); the same compositing. What differs
    is the trilinear interpolation of the kept samples, ``F.grid_sample``'s instead of the
    field's 8-corner gather: equal up to float32 rounding.
    """
    r = origins.shape[0]
    near_t = torch.full((r,), float(field.near), dtype=origins.dtype, device=origins.device)
    t, t_far = field.sample_t(origins, dirs, near_t)
    n = t.shape[1]
    delta = torch.cat([t[:, 1:] - t[:, :-1], (t_far - t[:, -1])[:, None]], dim=1)
    dflat = delta.reshape(-1)
    w = warp_planes(field, origins, dirs, t)       # (3, r, n): field.warp of every sample
    g = (w + 1) * (0.5 * (field.res - 1))          # field.grid_coords, bit for bit
    rc = field.res - 1
    # field.occupied's cell index of g.long().clamp(0, rc - 1); in float32 where every
    # index is an integer below 2^24, so that every step is exact (4% faster than int64)
    if rc ** 3 < FLOAT_INDEX_LIMIT:
        c = g.clamp(0, rc - 1).floor_()
        cell = ((c[0] * rc + c[1]) * rc + c[2]).reshape(-1).long()
    else:
        c = g.long().clamp_(0, rc - 1)
        cell = ((c[0] * rc + c[1]) * rc + c[2]).reshape(-1)
    bound = tables.cell_bound[cell]
    mask = (bound >= 0) & (dflat > 0)
    if field.cull_transmittance > 0:
        limit = -math.log(field.cull_transmittance)
        # bound -1 (empty) -> 0; zero-length segments add 0
        ub = (bound.clamp_min(0) * dflat).reshape(r, n).sum(dim=1, dtype=torch.float64)
        rows = (~(ub < 0.99 * limit)).nonzero()[:, 0]
        if rows.numel():
            # the field's own estimate, on the rays whose bound could reach the cut
            m_rows = mask.reshape(r, n)[rows].reshape(-1)
            d_rows = delta[rows].reshape(-1)
            sel0 = m_rows.nonzero()[:, 0]
            gi = g[:, rows].reshape(3, -1)[:, sel0].round().long()
            rv = field.res
            raw = tables.raw_density[(gi[0] * rv + gi[1]) * rv + gi[2]]
            sd0 = torch.zeros(rows.numel() * n, dtype=raw.dtype, device=raw.device)
            sd0[sel0] = F.softplus(raw) / field.density_unit * d_rows[sel0]
            sd0 = sd0.reshape(-1, n)
            before = torch.cumsum(sd0, dim=1) - sd0
            m_rows &= (before.reshape(-1) < limit)
            mask = mask.reshape(r, n)
            mask[rows] = m_rows.reshape(-1, n)
            mask = mask.reshape(-1)
    sel = mask.nonzero()[:, 0]
    v = tables.trilinear(w.reshape(3, -1).t()[sel])
    rgb = torch.sigmoid(v[1:]).t()
    sigma = F.softplus(v[0]) / field.density_unit
    out = composite_selected(sigma, rgb, sel, delta, t, field.background(dirs))
    del out["weights"]
    return out


@torch.no_grad()
def render_rays(field, origins: torch.Tensor, dirs: torch.Tensor, *,
                rays_per_chunk: int = FAST_RAYS_PER_CHUNK) -> dict:
    """``field.render_rays(origins, dirs)`` (from the field's near, no gradients), in chunks of
    ``rays_per_chunk`` rays; a plain :class:`~nerflocbench.nerf.field.GridField` takes the
    fast path (:func:`_grid_render_rays`: equal to its own render up to float32 rounding of
    the trilinear interpolation), any other field its own ``render_rays``.

    Returns ``color`` (R, 3), ``depth`` (R,) (not divided by opacity), ``opacity`` (R,) on the
    rays' device. Results do not depend on the thread count (:func:`run_chunks`); another
    ``rays_per_chunk`` may move the last bit (torch's vectorised kernels round the tail of a
    tensor otherwise).
    """
    tables = grid_tables(field)
    step = max(1, int(rays_per_chunk))
    starts = range(0, origins.shape[0], step)
    if not starts:
        z = origins.new_zeros(0)
        return {"color": origins.new_zeros(0, 3), "depth": z, "opacity": z}

    def chunk(s):
        o, d = origins[s:s + step], dirs[s:s + step]
        out = field.render_rays(o, d) if tables is None else _grid_render_rays(field, tables, o, d)
        return {key: out[key] for key in ("color", "depth", "opacity")}

    # other fields keep torch's own intra-op threads (their operations are few and large)
    outs = run_chunks(chunk, starts) if tables is not None else [chunk(s) for s in starts]
    return {key: torch.cat([o[key] for o in outs]) for key in ("color", "depth", "opacity")}


def _depth_opacity(sigma: torch.Tensor, t: torch.Tensor, far: float, norm: torch.Tensor):
    """``depth`` and ``opacity`` of :func:`volume_render` (same formula, no colour)."""
    far_t = torch.full_like(sigma[:, :1], far)
    delta = torch.cat([(t[1:] - t[:-1]).expand(sigma.shape[0], -1), far_t - t[-1:]], dim=-1)
    delta = delta.clamp_min(0) * norm[:, None]
    sd = sigma * delta
    acc = torch.cumsum(sd, dim=-1)
    weights = torch.exp(-(acc - sd)) * (1.0 - torch.exp(-sd))
    return (weights * t).sum(dim=-1), weights.sum(dim=-1)


@torch.no_grad()
def render_view(field, k, cam_to_world, height: int, width: int, t, far, *, chunk: int = 1 << 16,
                skip_sigma: float = DEFAULT_SKIP_SIGMA, render_color: bool = True,
                device=None) -> dict:
    """Query a field on the samples of one view, and render it, in chunks: what
    :func:`render_view_reference` specifies (samples, depth, opacity, the field's own colour
    render), computed faster where the field allows it.

    A plain :class:`~nerflocbench.nerf.field.GridField` takes the fast path: one trilinear
    query (``F.grid_sample`` of density and colour together) per sample, the colour render by
    :func:`render_rays`; every output equals :func:`render_view_reference`'s up to float32
    rounding, and which samples keep their colour is decided exactly as there (densities within
    0.1 % of ``skip_sigma`` are recomputed with the field's own ``density``). Any other field
    gets :func:`render_view_reference`. The result does not depend on the thread count
    (:func:`run_chunks`); another ``chunk`` may move the last bit.

    Memory is bounded by ``chunk`` points at a time (about 100 bytes per point in flight).

    Args:
        field: a :class:`~nerflocbench.nerf.field.RadianceField`.
        k: (3, 3) intrinsics for an image ``height`` x ``width`` (pixels).
        cam_to_world: (4, 4) OpenCV camera -> world, metres.
        t: (N,) increasing camera depths, metres.
        far: float, camera depth where the last segment ends (metres).

    Returns:
        dict of float32 numpy arrays: ``samples`` (H, W, N, 4) rgb + sigma, ``color`` (H, W, 3),
        ``depth`` (H, W), ``opacity`` (H, W).
    """
    tables = grid_tables(field)
    if tables is None:
        return render_view_reference(field, k, cam_to_world, height, width, t, far, chunk=chunk,
                                     skip_sigma=skip_sigma, render_color=render_color,
                                     device=device)
    device = field.grid.device if device is None else device
    k_t = torch.as_tensor(np.asarray(k, dtype=np.float64), dtype=torch.float64)
    c2w_t = torch.as_tensor(np.asarray(cam_to_world, dtype=np.float64), dtype=torch.float64)
    o, d = camera_rays(k_t, height, width, c2w_t)
    o = o.reshape(-1, 3).float().to(device)
    d = d.reshape(-1, 3).float().to(device)
    norm = d.norm(dim=-1)
    udir = d / norm[:, None]
    t_s = torch.as_tensor(np.asarray(t, dtype=np.float32), device=device)
    n = t_s.shape[0]
    num_rays = o.shape[0]
    samples = torch.zeros(num_rays, n, 4, dtype=torch.float32)
    depth = torch.zeros(num_rays)
    opacity = torch.zeros(num_rays)
    unit = field.density_unit
    band = 1e-3 * skip_sigma
    rays_per_chunk = max(1, chunk // n)

    def sample_chunk(s):
        e = min(num_rays, s + rays_per_chunk)
        w = warp_planes(field, o[s:e], d[s:e], t_s)
        v = tables.trilinear(w.reshape(3, -1).t())
        sig = F.softplus(v[0]) / unit
        close = ((sig - skip_sigma).abs() <= band).nonzero()[:, 0]
        if close.numel():  # the colour-skip decision exactly as the field's own density makes it
            ray, j = close // n, close % n
            pts = o[s:e][ray] + t_s[j][:, None] * d[s:e][ray]
            sig[close] = field.density(pts).to(sig.dtype)
        rgb = torch.sigmoid(v[1:])
        rgb = torch.where(sig > skip_sigma, rgb, torch.zeros((), dtype=rgb.dtype,
                                                             device=rgb.device))
        dep, op = _depth_opacity(sig.reshape(e - s, n), t_s, float(far), norm[s:e])
        out = samples[s:e]
        out[..., :3] = rgb.reshape(3, e - s, n).permute(1, 2, 0).cpu()
        out[..., 3] = sig.reshape(e - s, n).cpu()
        depth[s:e] = dep.cpu()
        opacity[s:e] = op.cpu()

    run_chunks(sample_chunk, range(0, num_rays, rays_per_chunk))
    color = torch.zeros(num_rays, 3)
    if render_color:
        color = render_rays(field, o, udir, rays_per_chunk=max(1, chunk // 64))["color"]
        color = color.float().cpu()
    return {
        "samples": samples.reshape(height, width, n, 4).numpy(),
        "color": color.reshape(height, width, 3).numpy(),
        "depth": depth.reshape(height, width).numpy(),
        "opacity": opacity.reshape(height, width).numpy(),
    }


def view_rays(k, c2w, height, width):
    """Unit-direction rays of a view: origins (H*W, 3), dirs (H*W, 3) float32, and |d_z=1|."""
    o, d = camera_rays(np.asarray(k, np.float64), height, width, np.asarray(c2w, np.float64))
    norm = np.linalg.norm(d, axis=-1)
    return (o.reshape(-1, 3).astype(np.float32), (d / norm[..., None]).reshape(-1, 3)
            .astype(np.float32), norm.reshape(-1).astype(np.float32))


@torch.no_grad()
def render_image(field: RadianceField, k, c2w, height: int, width: int, chunk: int | None = None,
                 device=None, pixels=None) -> dict:
    """Render a view with ``field.render_rays`` (the default grid field: its fast equivalent,
    :func:`~nerflocbench.nerf.render.render_rays`, equal up to float32 rounding):
    ``color`` (H, W, 3), ``depth`` (H, W) camera depth in metres of the expected visible
    surface (depth / opacity), ``opacity`` (H, W); float32 numpy.

    ``pixels``: flat pixel indices (P,) into the H x W image; only those rays are rendered and
    the arrays are (P, 3), (P,), (P,). ``chunk``: rays a chunk (default: the fast path's)."""
    device = device or next(field.parameters()).device
    o, d, norm = view_rays(k, c2w, height, width)
    if pixels is not None:
        pixels = np.asarray(pixels, dtype=np.int64)
        o, d, norm = o[pixels], d[pixels], norm[pixels]
    o, d = torch.from_numpy(o).to(device), torch.from_numpy(d).to(device)
    if chunk is None:  # other fields: the chunk they were always rendered in
        chunk = FAST_RAYS_PER_CHUNK if grid_tables(field) is not None else 16384
    out = render_rays(field, o, d, rays_per_chunk=chunk)
    col = out["color"].float().cpu().clamp(0, 1).numpy()
    op = out["opacity"].float().cpu().numpy()
    dep = out["depth"].float().cpu().numpy() / np.maximum(op, 1e-6) / norm
    if pixels is None:
        col, op, dep = (col.reshape(height, width, 3), op.reshape(height, width),
                        dep.reshape(height, width))
    return {"color": col, "depth": dep, "opacity": op}
