"""CDPN-style baseline (Li et al., ICCV 2019, "CDPN: Coordinates-based Disentangled Pose
Network") on the rendered views of a NeRF, made multi-object with CenterNet-style centres.

Method ``cdpn``. Needs modality D (the fit back-projects the NeRF depth); network input is the
rendered colour (C) and, with D, the depth normalised to the sample range and the opacity.

Network (per view, no batch norm): a small U-Net (three resolutions, skip connections) and
1x1 heads at full resolution, per pixel:

    heat    (C)  class heatmap of projected box centres (sigmoid), CenterNet peaks;
    offset  (2)  sub-pixel offset (pixels) from the peak pixel's centre to the projected centre;
    depth   (1)  the box centre's camera depth in the normalised frame, (z - t_mid) / (t range)
                 (CDPN's scale-invariant depth: independent of the image scale / focal);
    coords  (3)  object-frame coordinates of the surface seen by the pixel, normalised by the
                 box size, 0.5 tanh -> [-0.5, 0.5]^3;
    mask    (1)  object mask logit (any object);
    vote    (2)  vector from the pixel to its instance's projected centre (units of W), used
                 to group mask pixels into instances.

Inference (eval mode), per view: peaks = local maxima (3x3) of the heatmap, the top J =
``num_queries`` over classes and pixels. Translation (SITE): the peak pixel centre plus the
predicted offset is the projected centre (u, v), its depth z from the depth head; the centre is
``z K^{-1} [u, v, 1]``. Rotation and size: the pixels of the instance (mask > 0.5, opacity
> 0.5, voted centre within ``vote_radius`` pixels of the peak, owned by the highest-scoring
such peak) give pairs (q_i predicted coordinates, p_i = (D / A) K^{-1}[u, v, 1] back-projected
NeRF depth); :func:`fit_scaled_rotation` solves ``p = R diag(s) q + c`` for R and s with
c fixed to the SITE centre (a free c leaves the scale along a box axis unobservable when
the visible surface is one face; with c known the centre-to-face distance fixes it); the fit
runs on weighted moments (:func:`moments`, :func:`fit_from_moments`), so J peaks cost
O(J H W) without copying pixels. With fewer than 4 pixels: R = I and s = 0.25 t-range.
Outputs ``{"logits": (B, J', C+1), "corners": (B, J', 8, 3)}`` normalised with J' = J x
(number of streams): logits put log(score) on the peak's class, log(1 - score) on no-object
and -30 elsewhere, so the softmax gives back the heatmap score.

Training (``loss``, used by the trainer's method-loss hook instead of the set criterion):
dense targets from the gt boxes rendered into each view (:func:`dense_targets`): a pixel
belongs to a box when its back-projected NeRF surface point lies inside the box grown by one
metric sample spacing (nearest box if several); its target coordinates are the point in the
box frame divided by the box size, clamped to [-0.5, 0.5]. Losses (each weight 1): CenterNet
focal loss on the heatmap (Gaussian targets, sigma = max(1, r / 3) px with r the projected mean
half size), L1 on offset and centre depth at the gt peak pixels, L1 on coordinates and votes on
gt mask pixels, BCE on the mask.

Second stage: with the samples X in the modality and ``crop_refine`` > 0 (the tiny preset's),
the fitted boxes go through the crop refinement shared with NeRF-Loc and the other baselines
(:mod:`nerflocbench.model.crop`), in training too; the fit gives them no gradient, so the set
criterion on the stage's boxes (its earlier stages as ``aux_corners``) is added to the dense
losses and trains the stage alone.

Single view = ``--streams fine``; multi-view = ``--streams both``: the network runs on the fine
and the coarse view, dense losses on both, and the detections of both views (moved into the fine
camera frame with ``{s}_cam_to_ref``, identity by default) are concatenated, then duplicates
across views are suppressed (:func:`cross_view_suppression`, a fast NMS on centre distance).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from nerflocbench.dataset.torch_dataset import parse_modality
from nerflocbench.limits import check_dimensions
from nerflocbench.model.crop import crop_cascade
from nerflocbench.detection.frame import normalise, reference_frame
from nerflocbench.detection.losses import SetCriterion, targets_from_batch
from nerflocbench.geometry.boxes import box_axes

from .common import (BaselineConfig, backproject_depth, box_corners, cam_to_ref, pixel_rays,
                     transform_points)
from .detr3d import image_input

#: CDPN's own options, tiny sizes and full ones (:data:`.common.BASELINE_SIZES`):
#: ``channels`` the U-Net's widths per level, ``vote_radius`` how near a pixel's voted centre
#: must be to a peak to join its instance (a fraction of the view's larger side, at least 2
#: pixels), ``fit_iters`` iterations of the scaled-rotation fit.
TINY = {"channels": [16, 32, 64], "vote_radius": 0.1, "fit_iters": 10}
FULL = {"channels": [32, 64, 128], "vote_radius": 0.1, "fit_iters": 10}


@dataclass(frozen=True, kw_only=True)
class CDPNConfig(BaselineConfig):
    """cdpn's options, typed: the shared ones (:class:`~.common.BaselineConfig`: ``d_model``
    only picks the sizes of a config without ``baseline_sizes``, ``num_queries`` is the
    heatmap peaks kept per view, the crop refiners' width ``proj_hidden`` defaults to 128)
    and its own (:data:`TINY` / :data:`FULL`; None: the size preset's)."""

    NAME: ClassVar[str] = "cdpn"

    #: The U-Net's widths per level.
    channels: list[int] | None = None
    #: How near a pixel's voted centre must be to a peak to join its instance, a fraction of
    #: the view's larger side (at least 2 pixels).
    vote_radius: float | None = None
    #: Iterations of the scaled-rotation fit.
    fit_iters: int | None = None


#: Every model option cdpn reads (the method table names the config; the trainer refuses an
#: override outside them): the fields of :class:`CDPNConfig`.
OPTIONS = frozenset(CDPNConfig.option_names())
_HEADS = {"heat": None, "offset": 2, "depth": 1, "coords": 3, "mask": 1, "vote": 2}


def fit_scaled_rotation(q: torch.Tensor, p: torch.Tensor, w: torch.Tensor, iters: int = 10,
                        centre: torch.Tensor | None = None, eps: float = 1e-9):
    """Weighted least squares ``min sum_i w_i |p_i - R diag(s) q_i - c|^2`` over a rotation
    R, per-axis scales s > 0 and a translation c (Umeyama with an anisotropic scale).

    Derivation. For fixed R, s the optimal c is ``p_bar - R S q_bar`` (weighted means), so the
    problem reduces to centred points P_i, Q_i. (1) Initialisation: the unconstrained affine
    solution ``A = (sum w P Q^T)(sum w Q Q^T)^{-1}`` equals R S in the noiseless case; its
    column norms give s and the rotation nearest to ``A S^{-1}`` (SVD, det +1) gives R, so the
    fit is exact for noiseless, non-degenerate data. (2) Block-coordinate descent, ``iters``
    rounds, each not increasing the objective: for fixed S, R = U diag(1, 1, det(U V^T)) V^T
    from the SVD ``U Sigma V^T`` of ``sum w P (S Q)^T`` (orthogonal Procrustes); for fixed R,
    with P' = R^T P the objective separates per axis a and ``s_a = sum w P'_a Q_a /
    sum w Q_a^2`` (clamped to >= eps).

    With ``centre`` given, c is fixed to it (CDPN's disentanglement: translation from SITE) and
    the same steps run on ``P = p - centre`` and the UNcentred ``Q = q``. This matters for
    boxes: the visible surface is often close to one face (q_z nearly constant), so with a
    free c that axis' scale is unobservable, while with a known centre the distance from the
    centre to the face fixes it.

    Args:
        q: (M, P, 3) object coordinates (normalised by box size, unitless);
        p: (M, P, 3) camera points, metres; w: (M, P) non-negative weights;
        centre: optional (M, 3) known c, metres.

    Returns:
        R (M, 3, 3) object -> camera rotation (columns = box axes), s (M, 3) full edge lengths
        (metres), c (M, 3) the box centre (metres).
    """
    rot, s, c = fit_from_moments(*moments(q, p, w[..., None, :]), iters=iters,
                                 centre=None if centre is None else centre[..., None, :],
                                 eps=eps)
    return rot[..., 0, :, :], s[..., 0, :], c[..., 0, :]


def moments(q: torch.Tensor, p: torch.Tensor, w: torch.Tensor):
    """Weighted moments of correspondences, all that :func:`fit_from_moments` needs.

    Args:
        q, p: (..., P, 3); w: (..., J, P) weights of J point sets over the same P points.

    Returns:
        W (..., J), sum_w q (..., J, 3), sum_w p (..., J, 3), sum_w p q^T (..., J, 3, 3),
        sum_w q q^T (..., J, 3, 3).
    """
    return (w.sum(-1), torch.einsum("...jp,...pi->...ji", w, q),
            torch.einsum("...jp,...pi->...ji", w, p),
            torch.einsum("...jp,...pi,...pk->...jik", w, p, q),
            torch.einsum("...jp,...pi,...pk->...jik", w, q, q))


def fit_from_moments(wsum, sq, sp, cpq, cqq, iters: int = 10,
                     centre: torch.Tensor | None = None, eps: float = 1e-9):
    """:func:`fit_scaled_rotation` from the moments of :func:`moments` (leading dims (...)).

    Centred moments: ``C_pq = sum w P Q^T = sum w p q^T - W p_bar q_bar^T`` (and C_qq alike);
    with a known centre c: ``C_pq = sum w p q^T - c (sum w q)^T``, ``C_qq = sum w q q^T``.
    The steps of :func:`fit_scaled_rotation` only need them: A = C_pq C_qq^{-1};
    Procrustes on ``C_pq S``; ``s_a = (R^T C_pq)_aa / (C_qq)_aa``.
    Returns R (..., 3, 3), s (..., 3), c (..., 3).
    """
    wsum = wsum.clamp_min(eps)[..., None]
    if centre is None:
        qm, pm = sq / wsum, sp / wsum
        cpq = cpq - wsum[..., None] * pm[..., :, None] * qm[..., None, :]
        cqq = cqq - wsum[..., None] * qm[..., :, None] * qm[..., None, :]
    else:
        qm, pm = torch.zeros_like(centre), centre
        cpq = cpq - centre[..., :, None] * sq[..., None, :]
    eye = torch.eye(3, dtype=cqq.dtype, device=cqq.device)
    a = cpq @ torch.linalg.inv(cqq + eps * eye)
    s = a.norm(dim=-2).clamp_min(eps)                                   # column norms
    rot = _nearest_rotation(a / s[..., None, :])
    diag_qq = torch.diagonal(cqq, dim1=-2, dim2=-1).clamp_min(eps)
    for _ in range(iters):
        rot = _nearest_rotation(cpq * s[..., None, :])
        s = (torch.diagonal(rot.transpose(-1, -2) @ cpq, dim1=-2, dim2=-1) / diag_qq
             ).clamp_min(eps)
    c = pm - (rot @ (s * qm)[..., None])[..., 0]
    return rot, s, c


def _nearest_rotation(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> the rotation maximising tr(R^T m): U diag(1, 1, det(U V^T)) V^T."""
    u, _, vh = torch.linalg.svd(m)
    d = torch.linalg.det(u @ vh)
    fix = torch.ones(m.shape[:-1], dtype=m.dtype, device=m.device)
    fix[..., 2] = torch.where(d < 0, -1.0, 1.0).to(m.dtype)
    return (u * fix[..., None, :]) @ vh


@torch.no_grad()
def cross_view_suppression(logits: torch.Tensor, corners: torch.Tensor,
                           frac: float = 0.5) -> torch.Tensor:
    """Fast NMS over the detections of all views (multi-view mode): a detection is suppressed
    (no-object logit 0, class logits -30) when a higher-scoring detection of the same class has
    its centre closer than ``frac`` x the smaller of the two half-diagonals.

    Args:
        logits: (B, J, C+1); corners: (B, J, 8, 3) normalised. Returns new logits (B, J, C+1).
    """
    prob = logits.softmax(-1)[..., :-1]
    score, cls = prob.max(-1)                                            # (B, J)
    centre = corners.mean(-2)
    half_diag = (corners - centre[..., None, :]).norm(dim=-1).mean(-1)   # (B, J)
    dist = torch.cdist(centre, centre)
    near = dist < frac * torch.minimum(half_diag[:, :, None], half_diag[:, None, :])
    same = cls[:, :, None] == cls[:, None, :]
    idx = torch.arange(score.shape[1], device=score.device)
    higher = (score[:, None, :] > score[:, :, None]) | \
        ((score[:, None, :] == score[:, :, None]) & (idx[None, None, :] < idx[None, :, None]))
    drop = (near & same & higher).any(-1)                                # (B, J)
    out = logits.clone()
    out[drop] = -30.0
    out[..., -1] = torch.where(drop, torch.zeros_like(out[..., -1]), out[..., -1])
    return out


def _conv(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1), nn.GroupNorm(1, cout), nn.ReLU(),
                         nn.Conv2d(cout, cout, 3, 1, 1), nn.GroupNorm(1, cout), nn.ReLU())


class UNet(nn.Module):
    """(B, Cin, H, W) -> (B, c0, H, W): three resolutions (1, 1/2, 1/4) with skips."""

    def __init__(self, cin: int, channels: list[int]):
        super().__init__()
        c0, c1, c2 = channels
        self.e0, self.e1, self.e2 = _conv(cin, c0), _conv(c0, c1), _conv(c1, c2)
        self.d1, self.d0 = _conv(c2 + c1, c1), _conv(c1 + c0, c0)

    def forward(self, x):
        f0 = self.e0(x)
        f1 = self.e1(F.max_pool2d(f0, 2, ceil_mode=True))
        f2 = self.e2(F.max_pool2d(f1, 2, ceil_mode=True))
        u1 = self.d1(torch.cat([F.interpolate(f2, size=f1.shape[-2:], mode="bilinear",
                                              align_corners=False), f1], 1))
        return self.d0(torch.cat([F.interpolate(u1, size=f0.shape[-2:], mode="bilinear",
                                                align_corners=False), f0], 1))


def dense_targets(batch: dict, stream: str, num_classes: int, cam_from_ref: torch.Tensor):
    """Per-pixel training targets of one view from its gt boxes (see the module docstring).

    Returns a dict: ``heat`` (B, C, H, W) in [0, 1]; ``mask`` (B, H, W) bool; ``coords``
    (B, H, W, 3) in [-0.5, 0.5]; ``vote`` (B, H, W, 2) (units of W); per box (B, O):
    ``peak`` bool (centre in front and inside the image, real box, known class), ``peak_idx``
    int64 flat pixel index, ``offset`` (B, O, 2) pixels, ``depth`` (B, O) normalised.
    """
    depth, opa = batch[f"{stream}_depth"].float(), batch[f"{stream}_opacity"].float()
    kmat, t = batch[f"{stream}_K"].float(), batch["t"].float()
    b, h, w = depth.shape
    pts, valid = backproject_depth(depth, opa, kmat)                      # (B, H, W, 3)
    corners = transform_points(cam_from_ref, batch["gt_corners"][..., 1:, :].float())
    centre, axes, half = box_axes(corners)                                # (B, O, 3 | 3x3 | 3)
    cls = batch["gt_category_id"]
    real = batch["gt_mask"] & (cls >= 0) & (cls < num_classes)
    local = torch.einsum("bhwk,boak->bohwa", pts, axes) - \
        torch.einsum("bok,boak->boa", centre, axes)[:, :, None, None]     # (B, O, H, W, 3)
    rays = pixel_rays(kmat, h, w)
    spacing = (t[:, 1] - t[:, 0])[:, None, None] * rays.norm(dim=-1)      # (B, H, W) metres
    excess = (local.abs() - half[:, :, None, None]).amax(-1)              # (B, O, H, W)
    inside = (excess <= spacing[:, None]) & valid[:, None] & real[:, :, None, None]
    excess = excess.masked_fill(~inside, float("inf"))
    best = excess.argmin(1)                                               # (B, H, W)
    mask = inside.any(1)
    sel = best[:, None, :, :, None].expand(-1, 1, -1, -1, 3)
    q = local / (2 * half[:, :, None, None]).clamp_min(1e-6)
    coords = q.gather(1, sel)[:, 0].clamp(-0.5, 0.5)
    # projected centres
    z = centre[..., 2]
    zs = torch.where(z > 1e-3, z, torch.ones_like(z))
    u = kmat[:, None, 0, 0] * centre[..., 0] / zs + kmat[:, None, 0, 2]
    v = kmat[:, None, 1, 1] * centre[..., 1] / zs + kmat[:, None, 1, 2]
    peak = real & (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    px, py = u.floor().clamp(0, w - 1), v.floor().clamp(0, h - 1)
    uu = torch.arange(w, device=depth.device, dtype=torch.float32) + 0.5
    vv = torch.arange(h, device=depth.device, dtype=torch.float32) + 0.5
    radius = kmat[:, None, 0, 0] * half.mean(-1) / zs
    sig = (radius / 3).clamp_min(1.0)
    g = torch.exp(-((uu[None, None, None, :] - (px + 0.5)[..., None, None]) ** 2 +
                    (vv[None, None, :, None] - (py + 0.5)[..., None, None]) ** 2) /
                  (2 * sig[..., None, None] ** 2)) * peak[..., None, None]   # (B, O, H, W)
    onehot = F.one_hot(cls.clamp(0, num_classes - 1), num_classes).float() * peak[..., None]
    heat = (g[:, :, None] * onehot[..., None, None]).amax(1)              # (B, C, H, W)
    vote_u = torch.gather(u[:, :, None, None].expand(-1, -1, h, w), 1, best[:, None])[:, 0]
    vote_v = torch.gather(v[:, :, None, None].expand(-1, -1, h, w), 1, best[:, None])[:, 0]
    vote = torch.stack([vote_u - uu[None, None, :], vote_v - vv[None, :, None]], -1) / w
    origin, scale = reference_frame(t)
    return {"heat": heat, "mask": mask, "coords": coords, "vote": vote, "peak": peak,
            "peak_idx": (py * w + px).long(),
            "offset": torch.stack([u - px - 0.5, v - py - 0.5], -1),
            "depth": (z - origin[:, None, 2]) / scale[:, None]}


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), summed / number of peaks."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1 - 1e-6
    lpos = -((1 - p) ** 2 * torch.log(p))[pos].sum()
    lneg = -(((1 - target) ** 4) * p ** 2 * torch.log(1 - p))[~pos].sum()
    return (lpos + lneg) / pos.sum().clamp_min(1)


class CDPN(nn.Module):
    """forward(batch): in training mode ``{"dense": {stream: maps}}``; in eval mode also
    ``"logits"`` (B, J', C+1) and ``"corners"`` (B, J', 8, 3) normalised (module docstring).

    Dense maps per stream: ``heat`` (B, C, H, W) logits, ``offset`` (B, 2, H, W) pixels,
    ``depth`` (B, 1, H, W) normalised, ``coords`` (B, 3, H, W) in [-0.5, 0.5], ``mask``
    (B, 1, H, W) logits, ``vote`` (B, 2, H, W) units of W.
    """

    def __init__(self, config: CDPNConfig, info: dict):
        super().__init__()
        check_dimensions(dict(info), "cdpn model options")  # (the config bounds its own)
        self.modality = parse_modality(config.modality)
        if "D" not in self.modality:
            raise ValueError("cdpn needs the rendered depth (modality with D)")
        self.streams = config.stream_names
        o = config.own_options(TINY, FULL)
        self.num_classes = int(info.get("num_classes", 9))
        self.num_peaks = int(config.num_queries)
        self.vote_radius, self.fit_iters = float(o["vote_radius"]), int(o["fit_iters"])
        cin = 3 * ("C" in self.modality) + 2
        ch = list(o["channels"])
        self.net = UNet(cin, ch)
        self.heads = nn.ModuleDict({
            k: nn.Sequential(nn.Conv2d(ch[0], ch[0], 3, 1, 1), nn.ReLU(),
                             nn.Conv2d(ch[0], n or self.num_classes, 1))
            for k, n in _HEADS.items()})
        with torch.no_grad():
            self.heads["heat"][-1].bias.fill_(-2.19)   # CenterNet's prior of 0.1
        # the shared second stage (model/crop.py) after the fit, when the modality has X; its
        # input boxes carry no gradient (the fit is not differentiable, and the stage detaches
        # them anyway), so it is trained by the set criterion on its own output beside the
        # dense losses (the trainer puts the run's criterion in place of this default one)
        hidden = 128 if config.proj_hidden is None else config.proj_hidden
        self.refiners = crop_cascade(config.crop_options(), self.streams, self.num_classes,
                                     int(hidden))
        if self.refiners is not None:
            self.criterion = SetCriterion(num_classes=self.num_classes)

    def dense(self, batch: dict, stream: str) -> dict:
        f = self.net(image_input(batch, stream, self.modality))
        out = {k: head(f) for k, head in self.heads.items()}
        out["coords"] = 0.5 * torch.tanh(out["coords"])
        return out

    def forward(self, batch: dict) -> dict:
        dense = {s: self.dense(batch, s) for s in self.streams}
        out: dict = {"dense": dense}
        if not self.training or self.refiners is not None:
            logits, corners = zip(*(self.detect(batch, s, dense[s]) for s in self.streams))
            logits, corners = torch.cat(logits, 1), torch.cat(corners, 1)
            if self.refiners is not None:
                corners, logits, out["aux_corners"] = self.refiners(corners, logits, batch)
            if not self.training and len(self.streams) > 1:
                logits = cross_view_suppression(logits, corners)
            out["logits"], out["corners"] = logits, corners
        return out

    @torch.no_grad()
    def detect(self, batch: dict, stream: str, d: dict):
        """Peaks -> (logits (B, J, C+1), corners (B, J, 8, 3) normalised, reference frame)."""
        t, kmat = batch["t"].float(), batch[f"{stream}_K"].float()
        b, c, h, w = d["heat"].shape
        heat = torch.sigmoid(d["heat"])
        heat = heat * (heat == F.max_pool2d(heat, 3, 1, 1))
        j = min(self.num_peaks, c * h * w)
        score, flat = heat.flatten(1).topk(j, dim=1)                         # (B, J)
        cls, pix = flat // (h * w), flat % (h * w)
        py, px = (pix // w).float(), (pix % w).float()
        off = d["offset"].flatten(2).gather(2, pix[:, None].expand(-1, 2, -1))  # (B, 2, J)
        u, v = px + 0.5 + off[:, 0], py + 0.5 + off[:, 1]
        origin, scale = reference_frame(t)
        z = d["depth"].flatten(2)[:, 0].gather(1, pix) * scale[:, None] + origin[:, None, 2]
        centre = torch.stack([(u - kmat[:, None, 0, 2]) / kmat[:, None, 0, 0] * z,
                              (v - kmat[:, None, 1, 2]) / kmat[:, None, 1, 1] * z, z], -1)
        # instance pixels
        pts, valid = backproject_depth(batch[f"{stream}_depth"].float(),
                                       batch[f"{stream}_opacity"].float(), kmat)
        uu = torch.arange(w, device=t.device, dtype=torch.float32) + 0.5
        vv = torch.arange(h, device=t.device, dtype=torch.float32) + 0.5
        vote = d["vote"] * w
        vu = (uu[None, None, :] + vote[:, 0]).flatten(1)                      # (B, P)
        vvv = (vv[None, :, None] + vote[:, 1]).flatten(1)
        fg = ((d["mask"][:, 0] > 0) & valid).flatten(1)                       # (B, P)
        dist = torch.sqrt((vu[:, None] - u[..., None]) ** 2 + (vvv[:, None] - v[..., None]) ** 2)
        rad = max(2.0, self.vote_radius * max(h, w))
        within = (dist < rad) & fg[:, None]                                   # (B, J, P)
        owner = (score[..., None] * within).argmax(1)                         # (B, P)
        own = within & (owner[:, None] == torch.arange(j, device=t.device)[None, :, None])
        wts = own.double()                                                    # (B, J, P)
        q = d["coords"].flatten(2).transpose(1, 2).double()                   # (B, P, 3)
        rot, size, _ = fit_from_moments(*moments(q, pts.flatten(1, 2).double(), wts),
                                        iters=self.fit_iters, centre=centre.double())
        rot, size = rot.float(), size.float()
        ok = wts.sum(-1) >= 4
        eye = torch.eye(3, device=t.device).expand(b, j, 3, 3)
        rot = torch.where(ok[..., None, None], rot, eye)
        size = torch.where(ok[..., None], size.clamp(1e-3, 10 * float(scale.max())),
                           0.25 * scale[:, None, None].expand(-1, j, 3))
        corners = box_corners(centre, size, rot)
        corners = transform_points(cam_to_ref(batch, stream), corners)
        sc = score.clamp(1e-6, 1 - 1e-6)
        logits = torch.full((b, j, self.num_classes + 1), -30.0, device=t.device)
        logits.scatter_(2, cls[..., None], sc.log()[..., None])
        logits[..., -1] = (1 - sc).log()
        return logits, normalise(corners, t)

    def loss(self, batch: dict, outputs: dict, targets=None) -> dict:
        """CDPN's dense losses summed over the streams (see the module docstring), plus with
        the crop stage the set criterion on its boxes (``targets``: of
        :func:`~nerflocbench.detection.losses.targets_from_batch`, made here when None)."""
        total = {"loss_heat": 0.0, "loss_offset": 0.0, "loss_depth": 0.0, "loss_coords": 0.0,
                 "loss_mask": 0.0, "loss_vote": 0.0}
        for s, d in outputs["dense"].items():
            tg = dense_targets(batch, s, self.num_classes,
                               torch.linalg.inv(cam_to_ref(batch, s)))
            total["loss_heat"] = total["loss_heat"] + focal_loss(d["heat"], tg["heat"])
            pk = tg["peak"]
            npk = pk.sum().clamp_min(1)
            off = d["offset"].flatten(2).gather(2, tg["peak_idx"][:, None].expand(-1, 2, -1))
            total["loss_offset"] = total["loss_offset"] + \
                ((off.transpose(1, 2) - tg["offset"]).abs().sum(-1) * pk).sum() / npk
            dep = d["depth"].flatten(2)[:, 0].gather(1, tg["peak_idx"])
            total["loss_depth"] = total["loss_depth"] + \
                ((dep - tg["depth"]).abs() * pk).sum() / npk
            m = tg["mask"].float()
            nm = m.sum().clamp_min(1)
            total["loss_coords"] = total["loss_coords"] + \
                ((d["coords"].permute(0, 2, 3, 1) - tg["coords"]).abs().sum(-1) * m).sum() / nm
            total["loss_vote"] = total["loss_vote"] + \
                ((d["vote"].permute(0, 2, 3, 1) - tg["vote"]).abs().sum(-1) * m).sum() / nm
            total["loss_mask"] = total["loss_mask"] + \
                F.binary_cross_entropy_with_logits(d["mask"][:, 0], m)
        total["loss"] = sum(total.values())
        if self.refiners is not None:       # the crop stage: the set criterion on its boxes
            if targets is None:
                targets = targets_from_batch(batch, 0.0, self.num_classes)
            crop = self.criterion({k: outputs[k] for k in ("logits", "corners", "aux_corners")},
                                  targets)
            total["loss"] = total["loss"] + crop.pop("loss")
            total.update(crop)
        return total


def build_cdpn(options: dict, info: dict) -> CDPN:
    """The trainer's build function: ``options`` (the run's model options cdpn reads, a key
    outside :class:`CDPNConfig` a one-line error) and the benchmark's ``info``."""
    return CDPN(CDPNConfig.from_options(options), info)
