"""Shared pieces of the baselines: rays, rendering weights, NeRF point clouds, farthest-point
sampling, ball query, PointNet++ set abstraction, Fourier encodings, cameras.

Conventions (see :mod:`nerflocbench.dataset.torch_dataset`): cameras are OpenCV (x right, y
down, z forward); pixel (row i, column j) has its centre at ``(u, v) = (j + 0.5, i + 0.5)``;
``t`` (B, N) are the sample *camera depths* (z, metres), so the k-th sample of the ray through
pixel (u, v) is ``t_k d`` with ``d = K^{-1} [u, v, 1]^T`` (unit z, ``|d| >= 1``).

Views and the reference camera. Every method predicts boxes in the camera frame of the fine
view (the reference camera, whose normalised frame :mod:`nerflocbench.detection.frame`
defines). A stream ``s`` may carry ``{s}_cam_to_ref`` (B, 4, 4), the rigid transform from its
camera frame to the reference camera frame; without it the identity is used (the coarse view
of a benchmark shares the fine view's pose, with focal f / 1.5).

Everything here is plain, vectorised torch (loops only over FPS iterations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Mapping

import numpy as np
import torch
from torch import nn

from nerflocbench.dataset.torch_dataset import STREAM_CHOICES
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.geometry.boxes import corners_from_box
from nerflocbench.limits import check_dimensions
from nerflocbench.model.crop import CASCADE_ARGS


def box_corners(centre: torch.Tensor, size: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """Corners (..., 8, 3) = centre + R (size * u_k); centre, size (full edges) (..., 3), rot
    (..., 3, 3) (columns = local axes in the frame of ``centre``); any consistent units.
    The baselines' argument order for :func:`~nerflocbench.geometry.boxes.corners_from_box`,
    the one home of box keypoints (its centre keypoint dropped)."""
    return corners_from_box(rot, centre, size)[..., 1:, :]


def pixel_rays(kmat: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(B, H, W, 3) ray directions ``K^{-1} [u, v, 1]`` through pixel centres (unit z).

    Args:
        kmat: (B, 3, 3) intrinsics, pixels.
    """
    dev, dt = kmat.device, kmat.dtype
    u = torch.arange(width, device=dev, dtype=dt) + 0.5
    v = torch.arange(height, device=dev, dtype=dt) + 0.5
    fx, fy = kmat[:, 0, 0, None, None], kmat[:, 1, 1, None, None]
    cx, cy = kmat[:, 0, 2, None, None], kmat[:, 1, 2, None, None]
    x = (u[None, None, :] - cx) / fx                      # (B, 1, W)
    y = (v[None, :, None] - cy) / fy                      # (B, H, 1)
    x, y = torch.broadcast_tensors(x, y)
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def render_weights(sigma: torch.Tensor, t: torch.Tensor, ray_norm: torch.Tensor) -> torch.Tensor:
    """Volume-rendering weights ``w_k = T_k (1 - exp(-sigma_k delta_k))``.

    ``delta_k = (t_{k+1} - t_k) |d|`` metres, the last segment ending at
    ``far = t_N + (t_N - t_{N-1})`` (so ``delta_N = (t_N - t_{N-1}) |d|``), and
    ``T_k = exp(-sum_{j<k} sigma_j delta_j)`` (exclusive cumulative sum, exact).

    Args:
        sigma: (B, ..., N) densities, 1/m.
        t: (B, N) sample camera depths, metres (N >= 2).
        ray_norm: (B, ...) ``|d|`` of each ray (metres per unit of t).

    Returns:
        (B, ..., N) weights in [0, 1], summing to at most 1 along N.
    """
    dt = torch.cat([t[:, 1:] - t[:, :-1], t[:, -1:] - t[:, -2:-1]], dim=-1).clamp_min(0)
    shape = (t.shape[0],) + (1,) * (sigma.dim() - 2) + (t.shape[1],)
    delta = dt.view(shape) * ray_norm[..., None]
    sd = sigma.clamp_min(0) * delta
    acc = torch.cumsum(sd, dim=-1) - sd                   # sum_{j<k}
    return torch.exp(-acc) * (1.0 - torch.exp(-sd))


def nerf_point_cloud(samples: torch.Tensor, t: torch.Tensor, kmat: torch.Tensor,
                     num_top: int, num_points: int,
                     cam_to_ref: torch.Tensor | None = None):
    """A point cloud from a view's NeRF samples: the ``num_top`` samples of largest rendering
    weight, then farthest-point sampling down to ``num_points``.

    Args:
        samples: (B, H, W, N, 4) rgb in [0, 1] and sigma (1/m).
        t: (B, N) sample depths, metres; kmat: (B, 3, 3).
        cam_to_ref: optional (B, 4, 4) camera -> reference camera transform.

    Returns:
        xyz (B, P, 3) metres in the reference camera frame, rgb (B, P, 3), weight (B, P);
        P = num_points (<= num_top <= H W N).
    """
    b, h, w, n, _ = samples.shape
    dirs = pixel_rays(kmat.float(), h, w)                 # (B, H, W, 3)
    wts = render_weights(samples[..., 3], t, dirs.norm(dim=-1))   # (B, H, W, N)
    pts = dirs[:, :, :, None, :] * t[:, None, None, :, None]      # (B, H, W, N, 3)
    pts, rgb, wts = pts.reshape(b, -1, 3), samples[..., :3].reshape(b, -1, 3), wts.reshape(b, -1)
    k = min(num_top, wts.shape[1])
    top = torch.topk(wts, k, dim=1).indices               # (B, k)
    pts, rgb, wts = _gather(pts, top), _gather(rgb, top), wts.gather(1, top)
    idx = farthest_point_sample(pts, min(num_points, k))
    pts, rgb, wts = _gather(pts, idx), _gather(rgb, idx), wts.gather(1, idx)
    if cam_to_ref is not None:
        pts = transform_points(cam_to_ref, pts)
    return pts, rgb, wts


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, P, F), idx (B, ...) -> (B, ..., F)."""
    flat = idx.reshape(idx.shape[0], -1)
    out = x.gather(1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.view(*idx.shape, x.shape[-1])


gather_points = _gather


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Farthest-point sampling: (B, P, 3) -> (B, m) indices.

    Starts at point 0; each step adds the point whose squared distance to the chosen set,
    ``(dx^2 + dy^2) + dz^2``, is largest (ties to the lowest index). Deterministic. On the
    CPU the loop runs in numpy (:func:`_fps_numpy`, faster there: its m steps are a few
    small operations each, where a torch call costs more than the work); elsewhere in torch
    (:func:`_fps_torch`). Both give the same indices bit for bit."""
    if xyz.device.type == "cpu" and m > 0 and xyz.dtype in (torch.float32, torch.float64):
        return _fps_numpy(xyz, m)
    return _fps_torch(xyz, m)


def _fps_torch(xyz: torch.Tensor, m: int) -> torch.Tensor:
    b, p, _ = xyz.shape
    idx = torch.zeros(b, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, p), float("inf"), dtype=xyz.dtype, device=xyz.device)
    cur = torch.zeros(b, dtype=torch.long, device=xyz.device)
    ar = torch.arange(b, device=xyz.device)
    with torch.no_grad():
        for i in range(m):
            idx[:, i] = cur
            d = ((xyz - xyz[ar, cur][:, None, :]) ** 2).sum(-1)
            dist = torch.minimum(dist, d)
            cur = dist.argmax(dim=1)
    return idx


def _fps_numpy(xyz: torch.Tensor, m: int) -> torch.Tensor:
    x = xyz.detach().contiguous().numpy()
    b, p, _ = x.shape
    idx = np.zeros((b, m), dtype=np.int64)
    dist = np.full((b, p), np.inf, dtype=x.dtype)
    cur = np.zeros(b, dtype=np.int64)
    ar = np.arange(b)
    for i in range(m):
        idx[:, i] = cur
        diff = x - x[ar, cur][:, None, :]
        diff *= diff
        d = diff[..., 0] + diff[..., 1]          # the order of torch's sum over the 3 axes
        d += diff[..., 2]
        np.minimum(dist, d, out=dist)
        cur = dist.argmax(axis=1)                # the first of equal maxima, as torch's
    return torch.from_numpy(idx)


def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int):
    """The (up to) k nearest points within ``radius`` of every centre.

    Args:
        xyz: (B, P, 3); centres: (B, M, 3), same units as ``radius``.

    Returns:
        idx (B, M, k) int64 into P (sorted by distance; slots without a point repeat the
        nearest point), valid (B, M, k) bool (the slot holds a distinct point within radius).
        A centre with no point within the radius gets its nearest point, marked invalid.
    """
    d2 = torch.cdist(centres, xyz) ** 2                   # (B, M, P)
    k = min(k, xyz.shape[1])
    dk, idx = torch.topk(d2, k, dim=-1, largest=False)
    valid = dk <= radius * radius
    idx = torch.where(valid, idx, idx[..., :1].expand_as(idx))
    return idx, valid


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: FPS centres, ball query, shared MLP on
    ``[(x_j - c) / r, f_j]``, max-pool over each ball's valid points.

    forward(xyz (B, P, 3), feats (B, P, F)) -> (centres (B, M, 3), features (B, M, D)).
    """

    def __init__(self, in_dim: int, dims: list[int], num_centres: int, radius: float,
                 num_samples: int):
        super().__init__()
        self.num_centres, self.radius, self.num_samples = num_centres, radius, num_samples
        layers: list[nn.Module] = []
        prev = in_dim + 3
        for d in dims:
            layers += [nn.Linear(prev, d), nn.LayerNorm(d), nn.ReLU()]
            prev = d
        self.mlp = nn.Sequential(*layers)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor):
        centre_idx = farthest_point_sample(xyz, min(self.num_centres, xyz.shape[1]))
        centres = _gather(xyz, centre_idx)                           # (B, M, 3)
        idx, valid = ball_query(xyz, centres, self.radius, self.num_samples)
        rel = (_gather(xyz, idx) - centres[:, :, None, :]) / self.radius  # (B, M, k, 3)
        h = self.mlp(torch.cat([rel, _gather(feats, idx)], dim=-1))      # (B, M, k, D)
        valid = valid.clone()
        valid[..., 0] = True                        # the nearest point always counts
        h = h.masked_fill(~valid[..., None], float("-inf")).amax(dim=2)
        return centres, h


class FourierPositions(nn.Module):
    """Random Fourier features of 3D positions (as 3DETR): ``[sin 2pi xB, cos 2pi xB]`` with a
    fixed Gaussian B (3, d/2), std ``sigma`` (1 / normalised units), then a linear map.

    forward(xyz (..., 3) normalised) -> (..., d).
    """

    def __init__(self, d: int, sigma: float = 1.0, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("b", torch.randn(3, d // 2, generator=g) * sigma)
        self.proj = nn.Linear(2 * (d // 2), d)

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        ang = 2 * math.pi * xyz @ self.b
        return self.proj(torch.cat([ang.sin(), ang.cos()], dim=-1))


def transform_points(mat: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) rigid transforms applied to (B, ..., 3) points."""
    b = pts.shape[0]
    flat = pts.reshape(b, -1, 3)
    out = flat @ mat[:, :3, :3].transpose(1, 2) + mat[:, None, :3, 3]
    return out.view(pts.shape)


def cam_to_ref(batch: dict, stream: str) -> torch.Tensor:
    """(B, 4, 4) camera -> reference transform of a stream (identity if the batch has none)."""
    key = f"{stream}_cam_to_ref"
    if key in batch:
        return batch[key].float()
    b = batch["t"].shape[0]
    return torch.eye(4, device=batch["t"].device).expand(b, 4, 4)


def project(points: torch.Tensor, kmat: torch.Tensor, ref_to_cam: torch.Tensor,
            height: int, width: int, eps: float = 1e-3):
    """Project reference-frame points into a camera.

    Args:
        points: (B, J, 3) metres, reference camera frame; kmat: (B, 3, 3);
        ref_to_cam: (B, 4, 4) reference -> this camera.

    Returns:
        uv (B, J, 2) pixels (centres at +0.5), visible (B, J) bool: z > eps and
        0 <= u <= W, 0 <= v <= H.
    """
    p = transform_points(ref_to_cam, points)
    z = p[..., 2]
    zs = torch.where(z > eps, z, torch.full_like(z, eps))
    u = kmat[:, None, 0, 0] * p[..., 0] / zs + kmat[:, None, 0, 2]
    v = kmat[:, None, 1, 1] * p[..., 1] / zs + kmat[:, None, 1, 2]
    vis = (z > eps) & (u >= 0) & (u <= width) & (v >= 0) & (v <= height)
    return torch.stack([u, v], dim=-1), vis


def backproject_depth(depth: torch.Tensor, opacity: torch.Tensor, kmat: torch.Tensor,
                      min_opacity: float = 0.5):
    """Camera points of the rendered surface: ``(D / A) K^{-1} [u, v, 1]``.

    Args:
        depth: (B, H, W) rendered depth, metres, NOT divided by the opacity;
        opacity: (B, H, W) A in [0, 1]; kmat: (B, 3, 3).

    Returns:
        points (B, H, W, 3) metres, valid (B, H, W) bool (A > min_opacity).
    """
    b, h, w = depth.shape
    valid = opacity > min_opacity
    z = depth / opacity.clamp_min(1e-6)
    return pixel_rays(kmat.float(), h, w) * z[..., None], valid


#: The named sizes of a baseline's own options (point counts, radii, CNN widths: each
#: method's ``TINY`` and ``FULL``), chosen by the model option ``baseline_sizes`` that the
#: trainer's presets set (``tiny``: "tiny", ``default``: "full").
BASELINE_SIZES = ("tiny", "full")
#: ``d_model`` below which a config without ``baseline_sizes`` (a checkpoint written before
#: the option) takes the tiny sizes, as such checkpoints were built.
TINY_BELOW_D_MODEL = 128


@dataclass(frozen=True, kw_only=True)
class BaselineConfig:
    """The typed options every baseline reads; each method's config adds its own fields.

    Built from a run's model options by :meth:`from_options` (a key that is no field is a
    one-line error); the dimensions are bounded on construction
    (:func:`nerflocbench.limits.check_dimensions`), before any network is allocated. The
    method's own options default to None: the value of its size preset
    (:meth:`own_options`)."""

    #: Name in error messages ("<name> model options: ...").
    NAME: ClassVar[str] = "baseline"

    #: Inputs read from each view, ``+``-joined: ``X`` the NeRF samples, ``C`` the rendered
    #: colour, ``D`` the rendered depth and opacity (set by ``--modality``).
    modality: str = "X+C+D"
    #: The views: ``fine`` (single view), ``coarse``, or ``both`` (multi-view; set by
    #: ``--streams``, :data:`~nerflocbench.dataset.torch_dataset.STREAM_CHOICES`).
    streams: str = "both"
    #: Feature width (the transformer's d, channels of the heads); without
    #: ``baseline_sizes`` it also picks the sizes (:data:`TINY_BELOW_D_MODEL`).
    d_model: int = 64
    #: Boxes predicted per view (queries, or heatmap peaks for cdpn).
    num_queries: int = 12
    #: Width of the crop refiners' hidden layers; None: the method's default.
    proj_hidden: int | None = None
    #: Grid side of the crop refinement stage (:func:`nerflocbench.model.crop.crop_cascade`);
    #: 0: no stage.
    crop_refine: int = 0
    #: Refinement steps of the stage; None: the cascade's default (for all ``crop_*`` below).
    crop_steps: int | None = None
    #: Likeliest boxes refined per view.
    crop_top: int | None = None
    #: Crop cube side as a multiple of the box's.
    crop_scale: float | None = None
    #: Smallest crop half side of the first step, metres.
    crop_min: float | None = None
    #: Whether the stage corrects the classes too.
    crop_classify: bool | None = None
    #: Smallest crop half side of the steps after the first, metres.
    crop_min_next: float | None = None
    #: The size preset of the method's own options, one of :data:`BASELINE_SIZES`; None (a
    #: checkpoint written before the option): ``tiny`` when ``d_model`` <
    #: :data:`TINY_BELOW_D_MODEL`, else ``full``.
    baseline_sizes: str | None = None

    def __post_init__(self):
        check_dimensions(self.given(), f"{self.NAME} model options")   # before any allocation
        if self.baseline_sizes is not None and self.baseline_sizes not in BASELINE_SIZES:
            raise NerfLocBenchError(f"{self.NAME} model options: baseline_sizes must be one of "
                                    f"{', '.join(BASELINE_SIZES)}, got {self.baseline_sizes!r}")

    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """Every model option the method reads: the fields."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> BaselineConfig:
        """The config of a run's model options (those the method reads); a key that is no
        field is a one-line :class:`NerfLocBenchError`."""
        known = cls.option_names()
        unknown = [k for k in options if k not in known]
        if unknown:
            raise NerfLocBenchError(f"{cls.NAME} model options: unknown option(s) "
                                    f"{', '.join(map(repr, unknown))}; known: {', '.join(known)}")
        return cls(**options)

    def given(self) -> dict:
        """The fields that are set (not None), as a dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) is not None}

    @property
    def stream_names(self) -> tuple[str, ...]:
        """The streams read: single view = ``fine``; multi-view = ``both`` (fine + coarse)."""
        return STREAM_CHOICES[self.streams]

    def sizes(self) -> str:
        """The size preset in force (``baseline_sizes``, else by ``d_model``)."""
        by_width = "tiny" if int(self.d_model) < TINY_BELOW_D_MODEL else "full"
        return self.baseline_sizes or by_width

    def own_options(self, tiny: Mapping[str, Any], full: Mapping[str, Any]) -> dict:
        """The method's own options (the keys of ``tiny``): each field that is set, else the
        value of the size preset (:meth:`sizes`: ``tiny`` or ``full``)."""
        base = tiny if self.sizes() == "tiny" else full
        return {k: base[k] if getattr(self, k) is None else getattr(self, k) for k in base}

    def crop_options(self) -> dict:
        """What :func:`nerflocbench.model.crop.crop_cascade` reads: ``modality``,
        ``crop_refine`` and the ``crop_*`` options that are set."""
        return {"modality": self.modality, "crop_refine": self.crop_refine,
                **{k: getattr(self, k) for k in CASCADE_ARGS if getattr(self, k) is not None}}
