"""Compositing samples along rays: the NeRF paper's volume rendering, and the grid field's
compositing of the samples it evaluated.

Below both the fields (:mod:`.field`) and the render paths (:mod:`.render`), which use it.
Parameters ``t`` are distances along the ray (the camera depth for the toolkit's rays, see
:mod:`.render`), densities per metre, colours in [0, 1].
"""

from __future__ import annotations

import torch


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


def composite_selected(sigma: torch.Tensor, rgb: torch.Tensor, sel: torch.Tensor,
                       delta: torch.Tensor, t: torch.Tensor, background: torch.Tensor) -> dict:
    """The grid field's compositing of the samples it evaluated.

    Args:
        sigma: (S,) density (1/m) and rgb (S, 3) of the selected samples; sel (S,) their flat
            indices into the (R, N) samples of the rays; delta (R, N) segment lengths and t
            (R, N) depths (metres); background (R, 3) the colour behind each ray.

    Returns:
        ``{"color": (R, 3), "depth": (R,), "opacity": (R,), "weights": (R, N)}``; unselected
        samples are empty.
    """
    r, n = delta.shape
    sd_sel = sigma * delta.reshape(-1)[sel]
    sd = torch.zeros(r * n, dtype=sd_sel.dtype, device=sd_sel.device).index_put(
        (sel,), sd_sel).reshape(r, n)
    acc = torch.cumsum(sd, dim=1)
    trans = torch.exp(-(acc - sd))
    weights = trans * (1 - torch.exp(-sd))
    w_sel = weights.reshape(-1)[sel]
    color = torch.zeros(r, 3, dtype=rgb.dtype, device=rgb.device).index_add(
        0, sel // n, w_sel[:, None] * rgb)
    opacity = weights.sum(dim=1)
    depth = (weights * t).sum(dim=1)
    color = color + torch.exp(-acc[:, -1])[:, None] * background
    return {"color": color, "depth": depth, "opacity": opacity, "weights": weights}
