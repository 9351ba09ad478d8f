"""3DETR-style baseline (Misra et al., ICCV 2021) on a point cloud taken from the NeRF samples.

Method ``3detr``. Input: modality X (``{s}_samples``), ``{s}_K``, ``t``.

    points    per stream s: every sample ``t_k d`` (camera frame, metres, d = K^-1[u, v, 1])
              with its rendering weight w_k = T_k (1 - exp(-sigma_k delta_k)) (see
              :func:`.common.render_weights`) and colour; the ``top_k_factor * num_points``
              samples of largest weight, FPS to ``num_points``; streams are moved into the
              reference (fine) camera frame and concatenated, then FPS to ``num_points``;
              coordinates normalised with :func:`nerflocbench.detection.frame.normalise`.
              Point features: rgb and w (4).
    pre-enc   one PointNet++ set abstraction (FPS to ``sa_points`` centres, ball query radius
              ``sa_radius`` (normalised units), ``sa_samples`` neighbours, shared MLP, max-pool).
    encoder   transformer encoder over the ``sa_points`` features (no positional encoding,
              as 3DETR's plain encoder; positions enter through the set abstraction).
    queries   FPS over the encoded points' positions -> J = ``num_queries`` query points;
              query embedding = MLP(random Fourier features of the query point).
    decoder   transformer decoder: target = query embeddings, memory = encoder output plus the
              Fourier encoding of each encoded point's position.
    heads     class logits (C + 1) and, BoxHead-style, a centre offset relative to the query
              point, a log size and a 6D rotation -> 8 corners of a true box (normalised).
    refine    (``crop_refine`` > 0, as NeRF-Loc's) the shared second stage
              :class:`nerflocbench.model.crop.CropCascade`: the likeliest boxes measured again
              from a gravity-aligned opacity grid around each; the earlier stages' boxes are
              returned as ``aux_corners``.
    loss      the shared Hungarian set criterion (final decoder layer only; 3DETR's auxiliary
              per-layer losses are not used; every refinement stage is trained).

Single view = ``--streams fine`` (fine samples only); multi-view = ``--streams both`` (fine and
coarse point clouds merged in the fine camera frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from nerflocbench.dataset.torch_dataset import parse_modality
from nerflocbench.limits import check_dimensions
from nerflocbench.model.crop import crop_cascade
from nerflocbench.model.heads import BoxHead
from nerflocbench.model.tokens import mlp
from nerflocbench.detection.frame import normalise

from .common import (BaselineConfig, FourierPositions, SetAbstraction, box_corners, cam_to_ref,
                     farthest_point_sample, gather_points, nerf_point_cloud)

#: 3detr's own options, tiny sizes and full ones (:data:`.common.BASELINE_SIZES`):
#: ``num_points`` points of the cloud (after FPS), ``top_k_factor`` candidates per point
#: (the samples of largest weight FPS starts from), ``sa_points`` set abstraction centres,
#: ``sa_radius`` its ball query radius (normalised units), ``sa_samples`` neighbours per
#: centre, ``fourier_sigma`` the standard deviation of the random Fourier features of
#: positions. The tiny cloud is the 256 samples of largest weight per stream
#: (``top_k_factor`` 1: no spreading FPS before the merge): on the demo's small scenes the
#: heaviest samples already cover every object, and skipping the FPS pass saves its time (the
#: comparison: docs/MEASUREMENTS.md, "3DETR's tiny point cloud").
TINY = {"num_points": 256, "top_k_factor": 1, "sa_points": 64, "sa_radius": 0.15,
        "sa_samples": 16, "fourier_sigma": 1.0}
FULL = {"num_points": 2048, "top_k_factor": 4, "sa_points": 512, "sa_radius": 0.1,
        "sa_samples": 32, "fourier_sigma": 1.0}


@dataclass(frozen=True, kw_only=True)
class ThreeDETRConfig(BaselineConfig):
    """3detr's options, typed: the shared ones (:class:`~.common.BaselineConfig`; the crop
    refiners' width ``proj_hidden`` defaults to 2 ``d_model``), the transformer's and its own
    (:data:`TINY` / :data:`FULL`; None: the size preset's)."""

    NAME: ClassVar[str] = "3detr"

    #: Attention heads of the encoder and decoder layers.
    num_heads: int = 4
    #: Transformer encoder layers.
    enc_layers: int = 2
    #: Transformer decoder layers.
    dec_layers: int = 2
    #: Feed-forward width of the transformer layers; None: 2 ``d_model``.
    ff_dim: int | None = None
    #: Dropout probability of the transformer layers.
    dropout: float = 0.0
    #: Points of the cloud after farthest-point sampling.
    num_points: int | None = None
    #: Candidates per point: the ``top_k_factor * num_points`` samples of largest weight.
    top_k_factor: int | None = None
    #: Set abstraction centres.
    sa_points: int | None = None
    #: Ball query radius of the set abstraction, normalised units.
    sa_radius: float | None = None
    #: Neighbours per set abstraction centre.
    sa_samples: int | None = None
    #: Standard deviation of the random Fourier features of positions (1 / normalised units).
    fourier_sigma: float | None = None


#: Every model option 3detr reads (the method table names the config; the trainer refuses an
#: override outside them): the fields of :class:`ThreeDETRConfig`.
OPTIONS = frozenset(ThreeDETRConfig.option_names())


class ThreeDETR(nn.Module):
    """forward(batch) -> {"logits": (B, J, C+1), "corners": (B, J, 8, 3) normalised,
    "query_xyz": (B, J, 3) normalised, "points": (B, P, 3) normalised}, and with the crop
    stage "aux_corners" (the heads' boxes and every step's but the final one)."""

    def __init__(self, config: ThreeDETRConfig, info: dict):
        super().__init__()
        check_dimensions(dict(info), "3detr model options")  # (the config bounds its own)
        if "X" not in parse_modality(config.modality):
            raise ValueError("3detr needs the samples (modality with X)")
        self.streams = config.stream_names
        o = config.own_options(TINY, FULL)
        self.num_points, self.top_k = int(o["num_points"]), int(o["num_points"] * o["top_k_factor"])
        d = int(config.d_model)
        heads = int(config.num_heads)
        ff = int(2 * d if config.ff_dim is None else config.ff_dim)
        drop = float(config.dropout)
        self.num_queries = int(config.num_queries)
        self.sa = SetAbstraction(4, [d // 2, d // 2, d], int(o["sa_points"]),
                                 float(o["sa_radius"]), int(o["sa_samples"]))
        enc = nn.TransformerEncoderLayer(d, heads, ff, drop, batch_first=True)
        self.encoder = nn.TransformerEncoder(enc, int(config.enc_layers),
                                             enable_nested_tensor=False)
        self.pos = FourierPositions(d, float(o["fourier_sigma"]))
        self.query_mlp = mlp([d, d, d])
        dec = nn.TransformerDecoderLayer(d, heads, ff, drop, batch_first=True)
        self.decoder = nn.TransformerDecoder(dec, int(config.dec_layers),
                                             norm=nn.LayerNorm(d))
        self.class_head = nn.Linear(d, int(info.get("num_classes", 9)) + 1)
        self.box_head = BoxHead(d)
        hidden = 2 * d if config.proj_hidden is None else config.proj_hidden
        self.refiners = crop_cascade(config.crop_options(), self.streams,
                                     int(info.get("num_classes", 9)), int(hidden))

    def point_cloud(self, batch: dict):
        """Merged cloud: xyz (B, P, 3) normalised, features (B, P, 4) (rgb, weight)."""
        xyz, feats = [], []
        for s in self.streams:
            p, rgb, w = nerf_point_cloud(batch[f"{s}_samples"].float(), batch["t"].float(),
                                         batch[f"{s}_K"], self.top_k, self.num_points,
                                         cam_to_ref(batch, s))
            xyz.append(p)
            feats.append(torch.cat([rgb, w[..., None]], dim=-1))
        xyz, feats = torch.cat(xyz, 1), torch.cat(feats, 1)
        if len(self.streams) > 1:
            idx = farthest_point_sample(xyz, self.num_points)
            xyz, feats = gather_points(xyz, idx), gather_points(feats, idx)
        return normalise(xyz, batch["t"]), feats

    def forward(self, batch: dict) -> dict:
        xyz, feats = self.point_cloud(batch)
        cen, h = self.sa(xyz, feats)                               # (B, M, 3), (B, M, d)
        mem = self.encoder(h)
        q_idx = farthest_point_sample(cen, min(self.num_queries, cen.shape[1]))
        q_xyz = gather_points(cen, q_idx)                          # (B, J, 3)
        tgt = self.query_mlp(self.pos(q_xyz))
        out = self.decoder(tgt, mem + self.pos(cen))
        centre, size, rot = self.box_head.parts(out)
        corners = box_corners(q_xyz + centre, size, rot)
        res = {"logits": self.class_head(out), "query_xyz": q_xyz, "points": xyz}
        if self.refiners is not None:
            corners, res["logits"], res["aux_corners"] = self.refiners(corners, res["logits"],
                                                                       batch)
        res["corners"] = corners
        return res


def build_3detr(options: dict, info: dict) -> ThreeDETR:
    """The trainer's build function: ``options`` (the run's model options 3detr reads, a
    key outside :class:`ThreeDETRConfig` a one-line error) and the benchmark's ``info``."""
    return ThreeDETR(ThreeDETRConfig.from_options(options), info)
