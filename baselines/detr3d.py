"""DETR3D-style baseline (Wang et al., CoRL 2021) on the rendered views of a NeRF.

Method ``detr3d``. Input per stream s: ``{s}_rgb`` (C) and, with D in the modality,
``{s}_depth`` / ``{s}_opacity`` as two more image channels (depth normalised to the sample
range); ``{s}_K``; optional ``{s}_cam_to_ref`` (B, 4, 4) (identity when absent: the coarse view
shares the fine pose). Every stream is a camera with its own K and camera-to-reference
transform; any number of cameras works.

    backbone  a small CNN shared by all cameras, three stride-2 stages (1/2, 1/4, 1/8), with a
              feature pyramid (1x1 laterals to d, top-down nearest upsampling + add, 3x3
              smoothing): L = 3 levels of d channels.
    queries   J = ``num_queries`` learned query embeddings and learned reference points
              r in logit space: the normalised-frame point is ``lo + (hi - lo) sigmoid(r)``
              with lo = (-1, -1, -0.5), hi = (1, 1, 0.5) (x, y over the frustum's width, z over
              the sampled depth range), mapped to metres with the view's t range
              (:func:`nerflocbench.detection.frame.denormalise`).
    layer     self-attention over the queries (query position = MLP of the reference point),
              then feature sampling: the reference point is projected into every camera
              (:func:`.common.project`), features are bilinearly sampled (``grid_sample``) at
              every level and combined with per-query, per-level sigmoid weights (predicted
              from the query), averaged over the cameras in which the point is visible (in front
              of the camera, inside the image; zero when in none), projected, added to the
              query (residual, LayerNorm), then an FFN.
    refine    after every layer the heads predict the box; its centre is the reference point
              plus an offset in logit space; it becomes the next layer's reference point,
              DETACHED (as DETR3D).
    heads     class logits (C + 1); centre offset + log size + 6D rotation (BoxHead-style)
              -> 8 corners of a true box, normalised frame.
    crop      (``crop_refine`` > 0 and X in the modality, as NeRF-Loc's and 3DETR's) the shared
              second stage :class:`nerflocbench.model.crop.CropCascade` after the last layer:
              the likeliest boxes measured again from the opacity of the samples X around
              each; its earlier stages come back as ``aux_corners``.
    loss      the shared Hungarian set criterion on every layer's output (DETR3D's auxiliary
              losses: each layer matched separately, the terms summed; ``loss`` below, used by
              the trainer through its method-loss hook). Inference uses the last layer.

Single view = ``--streams fine`` (one camera); multi-view = ``--streams both`` (fine + coarse).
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
from nerflocbench.model.heads import BoxHead
from nerflocbench.model.tokens import mlp
from nerflocbench.detection.frame import denormalise
from nerflocbench.detection.losses import SetCriterion

from .common import BaselineConfig, box_corners, cam_to_ref, project

#: DETR3D's own option, tiny and full (:data:`.common.BASELINE_SIZES`): ``channels`` the image
#: CNN's widths per pyramid level.
TINY = {"channels": [16, 32, 64]}
FULL = {"channels": [32, 64, 128]}


@dataclass(frozen=True, kw_only=True)
class DETR3DConfig(BaselineConfig):
    """detr3d's options, typed: the shared ones (:class:`~.common.BaselineConfig`; the crop
    refiners' width ``proj_hidden`` defaults to 2 ``d_model``), the transformer decoder's (it
    has no encoder) and its own (:data:`TINY` / :data:`FULL`; None: the size preset's)."""

    NAME: ClassVar[str] = "detr3d"

    #: Attention heads of the decoder layers.
    num_heads: int = 4
    #: Decoder layers (each samples the cameras and refines the reference points).
    dec_layers: int = 2
    #: Feed-forward width of the decoder layers; None: 2 ``d_model``.
    ff_dim: int | None = None
    #: Dropout probability of the decoder layers.
    dropout: float = 0.0
    #: The image CNN's widths per pyramid level.
    channels: list[int] | None = None


#: Every model option detr3d reads (the method table names the config; the trainer refuses
#: an override outside them): the fields of :class:`DETR3DConfig`.
OPTIONS = frozenset(DETR3DConfig.option_names())
REF_LO = (-1.0, -1.0, -0.5)
REF_HI = (1.0, 1.0, 0.5)


def image_input(batch: dict, stream: str, modality: tuple[str, ...]) -> torch.Tensor:
    """(B, Cin, H, W) image channels of a stream: rgb (C) and normalised depth + opacity (D)."""
    chans = []
    if "C" in modality:
        chans.append(batch[f"{stream}_rgb"].float().permute(0, 3, 1, 2))
    if "D" in modality:
        t = batch["t"].float()
        a = batch[f"{stream}_opacity"].float()
        d = (batch[f"{stream}_depth"].float() - a * t[:, :1, None]) / \
            (t[:, -1:, None] - t[:, :1, None]).clamp_min(1e-6)
        chans += [d[:, None], a[:, None]]
    return torch.cat(chans, dim=1)


def _conv(cin, cout, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.GroupNorm(1, cout), nn.ReLU())


class PyramidCNN(nn.Module):
    """(B, Cin, H, W) -> list of L = len(channels) maps (B, d, H / 2^l, W / 2^l), l = 1..L."""

    def __init__(self, cin: int, channels: list[int], d: int):
        super().__init__()
        stages, prev = [], cin
        for c in channels:
            stages.append(nn.Sequential(_conv(prev, c, 2), _conv(c, c)))
            prev = c
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList(nn.Conv2d(c, d, 1) for c in channels)
        self.smooth = nn.ModuleList(nn.Conv2d(d, d, 3, 1, 1) for _ in channels)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = []
        for s in self.stages:
            x = s(x)
            feats.append(x)
        out = [None] * len(feats)
        top = self.lateral[-1](feats[-1])
        out[-1] = top
        for i in range(len(feats) - 2, -1, -1):
            top = self.lateral[i](feats[i]) + F.interpolate(top, size=feats[i].shape[-2:],
                                                            mode="nearest")
            out[i] = top
        return [sm(o) for sm, o in zip(self.smooth, out)]


def sample_features(levels: list[torch.Tensor], uv: torch.Tensor, height: int,
                    width: int) -> torch.Tensor:
    """Bilinear features at pixel positions of the full image.

    Args:
        levels: L maps (B, d, h_l, w_l) covering the whole H x W image;
        uv: (B, J, 2) pixels (centres at +0.5) of the full image.

    Returns:
        (B, J, L, d); zero outside the image (``padding_mode="zeros"``).
    """
    grid = torch.stack([2 * uv[..., 0] / width - 1, 2 * uv[..., 1] / height - 1], dim=-1)
    out = [F.grid_sample(f, grid[:, :, None, :], mode="bilinear", padding_mode="zeros",
                         align_corners=False)[..., 0].transpose(1, 2) for f in levels]
    return torch.stack(out, dim=2)


class DETR3DLayer(nn.Module):
    """One decoder layer: self-attention, multi-camera feature sampling, FFN."""

    def __init__(self, d: int, heads: int, ff: int, drop: float, num_levels: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(d, heads, dropout=drop, batch_first=True)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.level_weights = nn.Linear(d, num_levels)
        self.out = nn.Linear(d, d)
        self.ref_pos = mlp([3, d, d])
        self.ffn = mlp([d, ff, d])
        self.drop = nn.Dropout(drop)

    def forward(self, q, ref_norm, ref_metres, cams, height, width):
        """q (B, J, d); ref_norm / ref_metres (B, J, 3); cams: list of (levels, K (B, 3, 3),
        ref_to_cam (B, 4, 4)). Returns (B, J, d)."""
        pos = self.ref_pos(ref_norm)
        a = q + pos
        q = self.norm1(q + self.drop(self.attn(a, a, q, need_weights=False)[0]))
        lw = torch.sigmoid(self.level_weights(q + pos))                   # (B, J, L)
        total = q.new_zeros(q.shape)
        count = q.new_zeros(q.shape[:2])
        for levels, kmat, ref_to_cam in cams:
            uv, vis = project(ref_metres, kmat, ref_to_cam, height, width)
            f = (sample_features(levels, uv, height, width) * lw[..., None]).sum(2)
            total = total + f * vis[..., None]
            count = count + vis.float()
        feat = total / count.clamp_min(1.0)[..., None]
        q = self.norm2(q + self.drop(self.out(feat)) + pos)
        return self.norm3(q + self.drop(self.ffn(q)))


def _inv_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


class DETR3D(nn.Module):
    """forward(batch) -> {"logits": (B, J, C+1), "corners": (B, J, 8, 3) normalised,
    "references": (B, layers + 1, J, 3) normalised reference points (initial + refined),
    "aux": the earlier layers' {"logits", "corners"}}, and with the crop stage "aux_corners"
    (the last layer's boxes and every step's but the final one)."""

    def __init__(self, config: DETR3DConfig, info: dict):
        super().__init__()
        check_dimensions(dict(info), "detr3d model options")  # (the config bounds its own)
        self.modality = parse_modality(config.modality)
        if not {"C", "D"} & set(self.modality):
            raise ValueError("detr3d needs rendered images (modality with C and / or D)")
        self.streams = config.stream_names
        o = config.own_options(TINY, FULL)
        d = int(config.d_model)
        heads = int(config.num_heads)
        ff = int(2 * d if config.ff_dim is None else config.ff_dim)
        drop = float(config.dropout)
        cin = 3 * ("C" in self.modality) + 2 * ("D" in self.modality)
        self.backbone = PyramidCNN(cin, list(o["channels"]), d)
        nq = int(config.num_queries)
        self.query = nn.Parameter(torch.randn(nq, d) * 0.1)
        self.ref_logits = nn.Parameter(torch.randn(nq, 3) * 0.8)
        self.layers = nn.ModuleList(DETR3DLayer(d, heads, ff, drop, len(o["channels"]))
                                    for _ in range(int(config.dec_layers)))
        self.class_heads = nn.ModuleList(nn.Linear(d, int(info.get("num_classes", 9)) + 1)
                                         for _ in self.layers)
        self.box_heads = nn.ModuleList(BoxHead(d) for _ in self.layers)
        self.criterion = SetCriterion(num_classes=int(info.get("num_classes", 9)))
        hidden = 2 * d if config.proj_hidden is None else config.proj_hidden
        self.refiners = crop_cascade(config.crop_options(), self.streams,
                                     int(info.get("num_classes", 9)), int(hidden))
        self.register_buffer("lo", torch.tensor(REF_LO), persistent=False)
        self.register_buffer("hi", torch.tensor(REF_HI), persistent=False)

    def to_norm(self, logits: torch.Tensor) -> torch.Tensor:
        """Reference logits (..., 3) -> normalised-frame points (..., 3)."""
        return self.lo + (self.hi - self.lo) * torch.sigmoid(logits)

    def cameras(self, batch: dict):
        cams = []
        for s in self.streams:
            levels = self.backbone(image_input(batch, s, self.modality))
            cams.append((levels, batch[f"{s}_K"].float(), torch.linalg.inv(cam_to_ref(batch, s))))
        return cams

    def forward(self, batch: dict) -> dict:
        t = batch["t"].float()
        s0 = self.streams[0]
        key = f"{s0}_rgb" if "C" in self.modality else f"{s0}_depth"
        height, width = batch[key].shape[1:3]
        cams = self.cameras(batch)
        b = t.shape[0]
        q = self.query[None].expand(b, -1, -1)
        ref = self.ref_logits[None].expand(b, -1, -1)
        refs = [self.to_norm(ref).detach()]
        logits = corners = None
        aux = []
        for layer, ch, bh in zip(self.layers, self.class_heads, self.box_heads):
            ref_norm = self.to_norm(ref)
            q = layer(q, ref_norm, denormalise(ref_norm, t), cams, height, width)
            offset, size, rot = bh.parts(q)
            new_ref = ref + offset
            centre = self.to_norm(new_ref)
            if logits is not None:
                aux.append({"logits": logits, "corners": corners})
            logits, corners = ch(q), box_corners(centre, size, rot)
            ref = new_ref.detach()
            refs.append(centre.detach())
        out = {"references": torch.stack(refs, 1), "aux": aux}
        if self.refiners is not None:
            corners, logits, out["aux_corners"] = self.refiners(corners, logits, batch)
        out["logits"], out["corners"] = logits, corners
        return out

    def loss(self, batch: dict, outputs: dict, targets: list[dict]) -> dict:
        """Set criterion of the last layer plus that of every earlier layer (``aux``)."""
        out = self.criterion(outputs, targets)
        total = out["loss"]
        for a in outputs.get("aux", []):
            total = total + self.criterion(a, targets)["loss"]
        return {**out, "loss": total}


def build_detr3d(options: dict, info: dict) -> DETR3D:
    """The trainer's build function: ``options`` (the run's model options detr3d reads, a
    key outside :class:`DETR3DConfig` a one-line error) and the benchmark's ``info``."""
    return DETR3D(DETR3DConfig.from_options(options), info)
