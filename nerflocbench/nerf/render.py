"""Volume rendering as the NeRF paper writes it, and the chunked query/render path of one view.

Conventions: world frame of the clip, metres. Rays of a view come from
:func:`nerflocbench.geometry.cameras.camera_rays`: pixel centres, directions with a unit
camera-z component, so the ray parameter ``t`` *is* the camera depth z of the point
``o + t d`` and the metric length of a parameter step ``dt`` is ``dt * |d|`` (``ray_norm``).
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry.cameras import camera_rays, invert_pose

#: Default density below which :func:`render_view` does not evaluate a sample's colour (stored
#: as 0), per metre. A sample with sigma < 0.01 /m over a 5 cm segment has opacity < 5e-4.
DEFAULT_SKIP_SIGMA = 1e-2


def volume_render(rgb: torch.Tensor, sigma: torch.Tensor, t: torch.Tensor, far, ray_norm=1.0
                  ) -> dict:
    """Composite samples along rays exactly as the NeRF paper writes it.

    With ``delta_k = (t_{k+1} - t_k) * ray_norm`` (the last segment ends at ``far``:
    ``delta_N = (far - t_N) * ray_norm``), metres::

        T_k = exp(-sum_{k' < k} sigma_k' delta_k')
        w_k = T_k (1 - exp(-sigma_k delta_k))
        color = sum_k w_k c_k,  depth = sum_k w_k t_k,  opacity = sum_k w_k

    ``depth`` is *not* divided by ``opacity`` (it is in the units of ``t``); divide yourself
    where you need the expected depth of the visible surface only. Negative segment lengths
    (``far < t_N`` or unsorted ``t``) are clamped to 0. No background is added.

    Args:
        rgb: (..., N, 3) colours in [0, 1].
        sigma: (..., N) densities >= 0, per metre.
        t: (..., N) or (N,) sample parameters, increasing along each ray.
        far: (...) tensor or float, parameter where the last segment ends.
        ray_norm: (...) tensor or float, metres per unit of ``t`` (``|d|``; 1 for unit rays).

    Returns:
        dict with ``color`` (..., 3), ``depth`` (...), ``opacity`` (...), ``weights`` (..., N).
    """
    t = torch.as_tensor(t, dtype=sigma.dtype, device=sigma.device)
    t = t.expand(sigma.shape)
    far_t = torch.as_tensor(far, dtype=sigma.dtype, device=sigma.device)
    far_t = far_t.expand(sigma.shape[:-1]).unsqueeze(-1)
    norm = torch.as_tensor(ray_norm, dtype=sigma.dtype, device=sigma.device)
    norm = norm.expand(sigma.shape[:-1]).unsqueeze(-1)
    delta = torch.cat([t[..., 1:] - t[..., :-1], far_t - t[..., -1:]], dim=-1)
    delta = delta.clamp_min(0) * norm
    sd = sigma * delta
    # exclusive cumulative sum: optical depth before sample k
    acc = torch.cumsum(sd, dim=-1)
    trans = torch.exp(-(acc - sd))
    weights = trans * (1.0 - torch.exp(-sd))
    return {
        "color": (weights.unsqueeze(-1) * rgb).sum(dim=-2),
        "depth": (weights * t).sum(dim=-1),
        "opacity": weights.sum(dim=-1),
        "weights": weights,
    }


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
def render_view(field, k, cam_to_world, height: int, width: int, t, far, *, chunk: int = 1 << 18,
                skip_sigma: float = DEFAULT_SKIP_SIGMA, render_color: bool = True,
                device=None) -> dict:
    """Query a field on the samples of one view, and render it, in chunks.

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
