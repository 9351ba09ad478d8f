"""A second stage that re-measures each predicted box from the samples around it (``crop_refine``).

The first stage predicts a box per token from the token's features; its centre is only as good
as the cell the token pools, and it hardly sees a box's yaw (its boxes hedged with square
footprints), while the opacity on a gravity-aligned grid around an object shows both (the
measurements are in the README, "Choices, measured"). This stage reads that grid around each
first-stage box:

1. a ``res^3`` grid over a cube centred on the box's centre (no gradient into the first
   stage), with sides along e1 (the camera's x made horizontal), the capture's up and
   e2 = e1 x up, half side ``scale`` x the box's largest half size and at least
   ``min_half_m`` metres;
2. at each point every stream's opacity alpha = 1 - exp(-sigma dt) (the samples X, as in
   :func:`.tokens.pixel_features`), read by trilinear interpolation in the stream's (row,
   column, sample) grid (pixel centres at +0.5, sample k at depth ``t_k``; zero outside its
   frustum or range): :func:`sample_volume`;
3. an MLP of these numbers, the first stage's class probabilities and the log half side
   predicts the box anew, relative to the cube: a centre shift along (e1, up, e2) in units of
   the half side, log half sizes relative to half the half side, and a yaw (cos, sin) about
   up: an upright box (:func:`.heads.upright_rotation`).

Everything it reads is relative to the cube, so the same object makes the same input
wherever it is in the view. ``steps`` > 1 repeats the stage with its own weights on the new
box (a cascade). The criterion trains every stage (``aux_corners``).

Shapes: corners (B, J, 8, 3) in the normalised frame of
:func:`nerflocbench.detection.frame.reference_frame`, Objectron order; ``{s}_samples``
(B, H, W, N, 4) (rgb, sigma 1/m), ``{s}_K`` (B, 3, 3) pixels, ``t`` (B, N) metres (camera
depths, equally spaced), ``up`` (B, 3).
"""

from __future__ import annotations

import torch
from torch import nn

from nerflocbench.dataset.torch_dataset import parse_modality
from nerflocbench.detection.frame import denormalise, reference_frame
from nerflocbench.geometry.boxes import box_axes, corners_from_axes

from .heads import upright_rotation
from .tokens import mlp, view_up


def stream_volume(batch: dict, stream: str, alpha_only: bool = False) -> torch.Tensor:
    """A stream's samples as the volume :func:`sample_volume` reads: (B, 4, N, H, W) rgb and
    alpha = 1 - exp(-sigma dt), or (B, 1, N, H, W) alpha alone with ``alpha_only``. It depends
    on the batch only, so a caller that reads the same batch several times (the cascade's
    steps) computes it once."""
    s = batch[f"{stream}_samples"].float()                      # (B, H, W, N, 4)
    t = batch["t"].float()
    n = s.shape[3]
    dt = (t[:, 1] - t[:, 0]) if n > 1 else torch.ones_like(t[:, 0])
    alpha = 1.0 - torch.exp(-s[..., 3] * dt[:, None, None, None])
    vol = alpha[..., None] if alpha_only else torch.cat([s[..., :3], alpha[..., None]], dim=-1)
    return vol.permute(0, 4, 3, 1, 2)                            # (B, 4 or 1, N, H, W)


def sample_volume(batch: dict, stream: str, points: torch.Tensor,
                  alpha_only: bool = False, volume: torch.Tensor | None = None) -> torch.Tensor:
    """Trilinear read of a stream's samples at camera-frame points.

    Args:
        batch: holds ``{stream}_samples`` (B, H, W, N, 4), ``{stream}_K`` (B, 3, 3), ``t``
            (B, N) metres.
        points: (B, P, 3) metres, camera frame.
        volume: :func:`stream_volume` of the same batch, stream and ``alpha_only``, if the
            caller has it (None: computed here).

    Returns:
        (B, P, 4): rgb in [0, 1] and alpha = 1 - exp(-sigma dt) ((B, P, 1), alpha alone, with
        ``alpha_only``); zero where a point is behind the camera, outside the image or
        outside the sampled depths.
    """
    vol = stream_volume(batch, stream, alpha_only) if volume is None else volume
    t = batch["t"].float()
    k = batch[f"{stream}_K"].float()
    n, h, w = vol.shape[2:]
    dt = (t[:, 1] - t[:, 0]) if n > 1 else torch.ones_like(t[:, 0])
    x, y, z = points.unbind(-1)
    zs = z.clamp_min(1e-6)
    u = k[:, None, 0, 0] * x / zs + k[:, None, 0, 2]             # pixels, centres at +0.5
    v = k[:, None, 1, 1] * y / zs + k[:, None, 1, 2]
    kk = (z - t[:, :1]) / dt[:, None]                            # sample index
    grid = torch.stack([2.0 * u / w - 1.0, 2.0 * v / h - 1.0, 2.0 * (kk + 0.5) / n - 1.0], -1)
    grid = torch.where((z > 0)[..., None], grid, torch.full_like(grid, 3.0))  # behind: outside
    out = nn.functional.grid_sample(vol, grid[:, :, None, None, :], mode="bilinear",
                                    padding_mode="zeros", align_corners=False)
    return out[:, :, :, 0, 0].transpose(1, 2)                   # (B, P, 4)


class CropRefiner(nn.Module):
    """One refinement step: (corners (B, J, 8, 3) normalised, class probabilities (B, J, C),
    batch) -> refined corners (B, J, 8, 3) normalised, upright (see the module docstring)."""

    def __init__(self, streams: tuple[str, ...], num_classes: int, res: int = 8,
                 scale: float = 1.3, min_half_m: float = 0.15, hidden: int = 128,
                 classify: bool = False):
        super().__init__()
        self.streams, self.res = tuple(streams), int(res)
        self.scale, self.min_half_m = float(scale), float(min_half_m)
        lin = (torch.arange(self.res, dtype=torch.float32) + 0.5) / self.res * 2.0 - 1.0
        g = torch.stack(torch.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(-1, 3)
        self.register_buffer("grid", g, persistent=False)        # (P, 3) in [-1, 1]
        in_dim = self.res ** 3 * len(self.streams) + num_classes + 1
        self.classify = bool(classify)
        self.net = mlp([in_dim, hidden, hidden, 3 + 3 + 2 + (num_classes + 1) * self.classify])
        with torch.no_grad():
            self.net[-1].weight.mul_(0.01)
            self.net[-1].bias.zero_()
            self.net[-1].bias[6] = 1.0                             # yaw 0 to start

    def crop(self, corners: torch.Tensor, batch: dict):
        """Where the step reads: centre (B, J, 3) normalised, frame (B, 3, 3) rows e1, up, e2
        (camera frame), half side ``crop`` (B, J) normalised and ``half_m`` (B, J) metres, and
        the grid points (B, J, P, 3) metres, camera frame."""
        b, j = corners.shape[:2]
        t = batch["t"]
        _, scale = reference_frame(t)                              # (B,) metres per unit
        centre, _, half = box_axes(corners.detach())              # normalised
        half_m = (half.amax(-1) * scale[:, None] * self.scale).clamp_min(self.min_half_m)
        crop = half_m / scale[:, None]
        up = nn.functional.normalize(view_up(batch), dim=-1)       # (B, 3)
        yaw0 = torch.tensor([1.0, 0.0], dtype=up.dtype, device=up.device).expand(b, 2)
        frame = upright_rotation(yaw0, up).transpose(-1, -2)       # rows: e1, up, e2
        local = self.grid.to(corners)[None, None] * crop[..., None, None]   # (B, J, P, 3)
        pts = centre[:, :, None, :] + local @ frame[:, None]       # normalised, camera frame
        pts_m = denormalise(pts.reshape(b, -1, 3), t).reshape(b, j, -1, 3)
        return centre, frame, crop, half_m, pts_m

    def forward(self, corners: torch.Tensor, probs: torch.Tensor, batch: dict,
                volumes: dict | None = None):
        """-> refined corners (B, J, 8, 3), and with ``classify`` a correction (B, J, C + 1)
        of the class logits (else None). ``volumes``: stream -> its alpha
        :func:`stream_volume` of ``batch``, when the caller has computed them."""
        b, j = corners.shape[:2]
        centre, frame, crop, half_m, pts_m = self.crop(corners, batch)
        volumes = volumes or {}
        feats = [sample_volume(batch, s, pts_m.reshape(b, -1, 3), alpha_only=True,
                               volume=volumes.get(s)).reshape(b, j, -1)
                 for s in self.streams]                            # alpha, (B, J, P) each
        x = torch.cat(feats + [probs.detach(), torch.log(half_m)[..., None]], dim=-1)
        out = self.net(x)                                          # (B, J, 8)
        shift = (out[..., :3] * crop[..., None])[..., None, :]     # along e1, up, e2
        new_centre = centre + (shift * frame[:, None]).sum(-2)
        new_half = crop[..., None] * torch.exp(out[..., 3:6].clamp(-5.0, 2.0)) * 0.5
        up = frame[:, 1]
        rot = upright_rotation(out[..., 6:8], up[:, None].expand(-1, j, -1))  # (B, J, 3, 3)
        boxes = corners_from_axes(new_centre, rot.transpose(-1, -2), new_half)
        return boxes, (out[..., 8:] if self.classify else None)


def refine_top(refiner: CropRefiner, corners: torch.Tensor, logits: torch.Tensor, batch: dict,
               top: int, volumes: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Refine the ``top`` predictions of each view most likely to be objects (1 - p(no
    object), ties by index) and keep the others: corners (B, J, 8, 3) and logits (B, J, C + 1)
    -> the same, refined where chosen. Only boxes that are trained (matched ones become the
    likeliest as training goes) or reported (decoding keeps the best-scored) need the second
    look; the rest would cost it for nothing."""
    probs = logits.detach().softmax(-1)
    b, j = corners.shape[:2]
    m = min(int(top), j)
    idx = torch.topk(1.0 - probs[..., -1], m, dim=1, sorted=True).indices  # (B, M)
    sel = torch.gather(corners, 1, idx[..., None, None].expand(-1, -1, 8, 3))
    p = torch.gather(probs[..., :-1], 1, idx[..., None].expand(-1, -1, probs.shape[-1] - 1))
    boxes, dlogits = refiner(sel, p, batch, volumes)
    corners = corners.scatter(1, idx[..., None, None].expand(-1, -1, 8, 3), boxes)
    if dlogits is not None:
        ix = idx[..., None].expand(-1, -1, logits.shape[-1])
        logits = logits.scatter(1, ix, torch.gather(logits, 1, ix) + dlogits)
    return corners, logits


class CropCascade(nn.ModuleList):
    """``steps`` refinement steps (each its own :class:`CropRefiner`, module ``i`` of the list)
    applied in turn to the ``top`` likeliest predictions of a view: the second stage any method
    that reads the samples X may put after its own heads (NeRF-Loc's ``crop_refine``, the
    3DETR-, DETR3D- and CDPN-style baselines').

    forward(corners (B, J, 8, 3) normalised, logits (B, J, C + 1), batch) -> (corners, logits,
    aux) with ``aux`` the list of the earlier stages' corners (first stage first), which the
    shared criterion trains as ``aux_corners`` with the final stage's matches."""

    def __init__(self, streams: tuple[str, ...], num_classes: int, res: int = 8, steps: int = 1,
                 top: int = 32, scale: float = 1.3, min_half_m: float = 0.15,
                 hidden: int = 128, classify: bool = False, min_half_next: float | None = None):
        if res < 1 or steps < 1 or top < 1:
            raise ValueError(f"crop refinement needs res, steps and top >= 1, got {res}, "
                             f"{steps}, {top}")
        later = min_half_m if min_half_next is None else min_half_next
        super().__init__(CropRefiner(streams, num_classes, res, scale,
                                     min_half_m if i == 0 else later, hidden, classify)
                         for i in range(int(steps)))
        self.top = int(top)

    def forward(self, corners: torch.Tensor, logits: torch.Tensor, batch: dict):
        # every step reads the same opacity volumes: computed once (no gradient flows to them)
        volumes = {s: stream_volume(batch, s, alpha_only=True) for s in self[0].streams}
        aux = []
        for step in self:
            aux.append(corners)
            corners, logits = refine_top(step, corners, logits, batch, self.top, volumes)
        return corners, logits, aux


#: The options of the cascade other than its grid side ``crop_refine`` -> the
#: :class:`CropCascade` arguments they set (an option left out keeps that argument's default).
CASCADE_ARGS = {"crop_steps": "steps", "crop_top": "top", "crop_scale": "scale",
                "crop_min": "min_half_m", "crop_classify": "classify",
                "crop_min_next": "min_half_next"}
#: Every option :func:`crop_cascade` reads (with ``modality``): what a method that puts the
#: cascade after its heads declares.
CROP_OPTIONS = frozenset({"crop_refine", *CASCADE_ARGS})


def crop_cascade(options: dict, streams: tuple[str, ...], num_classes: int,
                 hidden: int) -> CropCascade | None:
    """The cascade a method's options ask for (``crop_refine`` = grid side, 0: none; the
    others: :data:`CASCADE_ARGS`, ``crop_min`` in metres), or None. Without the samples X in
    ``options["modality"]`` there is nothing to read: None."""
    res = int(options.get("crop_refine", 0))
    if res <= 0 or "X" not in parse_modality(options.get("modality", "X")):
        return None
    return CropCascade(streams, num_classes, res, hidden=hidden,
                       **{arg: options[key] for key, arg in CASCADE_ARGS.items() if key in options})
