"""The NeRF-Loc network: fine / coarse token streams, fusion, DETR-style decoder, heads.

    tokens  I^F = l^F(fine view),  I^C = l^C(coarse view)       (B, L, d) each, see .tokens
            (depth slices, ray-bundle patches, or spatial cells with 3D encodings)
    encode  I^F <- E^F(I^F),       I^C <- E^C(I^C)              transformer encoders
    fuse    attention: Ī = I^F + g(I^F, I^C), g = cross-attention (queries I^F, keys and
                       values I^C);
            mlp:       Ī = I^F + MLP([I^F ; I^C]) token by token (2-layer MLP); the two
                       sets are aligned by construction: with depth slices token k of either
                       stream is the plane t_k (both streams share t; the last token is the
                       C/D image token of each), with patches token i is the same (row,
                       column) cell of the common H x W ray grid;
            single stream (``streams`` fine or coarse): Ī = that stream's encoded tokens.
    decode  queries (the paper's): J learned queries attend to Ī (transformer decoder)
            (B, J, d), trained with Hungarian matching;
            dense (spatial or patch tokens): every fused token is a prediction (J = L) whose
            box is relative to its cell centre (a patch's: its centre ray at the middle of
            the range), the "anchors" of the output; trained one-to-many
            by location (detection.matcher.anchor_match) and de-duplicated at decoding
            (training.detections.suppress_duplicates), as CenterNet / FCOS do.
    heads   class logits (B, J, C + 1), index C = no object; corners (B, J, 8, 3) normalised
            (see .heads and nerflocbench.detection.frame.reference_frame).
    refine  (``crop_refine`` > 0, with X) the likeliest boxes are measured again from an
            opacity grid around each, gravity aligned, ``crop_steps`` times (.crop); the
            earlier stages' boxes are returned as ``aux_corners`` and trained too.

Every attention layer is ``batch_first=True`` and fed (B, L, d): attention runs over the L
tokens of ONE view, never across the views of a batch (the released NeRF-Loc code fed (B, L, d)
to batch_first=False layers and so attended across views). There is no batch normalisation, so
in eval mode a view's output does not depend on the rest of its batch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import torch
from torch import nn

from nerflocbench.dataset.torch_dataset import STREAM_CHOICES, parse_modality
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.detection.frame import reference_frame
from nerflocbench.limits import check_dimensions

from .crop import crop_cascade
from .heads import BoxHead, CornerHead
from .tokens import PatchTokenizer, SliceTokenizer, SpatialTokenizer, mlp

#: The fields of :class:`NeRFLocConfig` that the benchmark sets (the trainer's ``info``: the
#: views' N samples per ray, H x W rays, and the class count), not a method option.
INFO_FIELDS = ("num_samples", "height", "width", "num_classes")


@dataclass(frozen=True)
class NeRFLocConfig:
    """Architecture options of NeRF-Loc (JSON-able; stored in checkpoints).

    The defaults are the paper's network and ARE the trainer's ``default`` preset (which
    is derived from them; the ``tiny`` preset overrides some). ``num_samples``, ``height`` and
    ``width`` (N, H, W) and ``num_classes`` come from the benchmark (:data:`INFO_FIELDS`);
    ``modality``, ``streams``, ``fusion`` and ``head`` from the run (``TrainConfig``).
    :meth:`from_dict` refuses a key that is not a field.
    """

    #: Inputs read from each view, ``+``-joined: ``X`` the NeRF samples (rgb, sigma) along
    #: each ray, ``C`` the rendered colour, ``D`` the rendered depth and opacity.
    modality: str = "X"
    #: Views used: ``both`` (fine and coarse, fused), ``fine`` or ``coarse`` alone.
    streams: str = "both"
    #: How the coarse stream's tokens enter the fine stream's (two streams only):
    #: ``attention`` (cross-attention, the paper's) or ``mlp`` (token-by-token 2-layer MLP).
    fusion: str = "attention"
    #: Box output: ``corners`` (8 free corners) or ``box`` (centre, log half sizes, 6D
    #: rotation: always a true box).
    head: str = "corners"
    #: Input tokens: ``auto`` (``slice`` with X, else ``patch``), ``slice`` (one per sample
    #: depth), ``patch`` (ray bundles of ``patch`` x ``patch`` rays) or ``spatial`` (cells of
    #: ``patch`` x ``patch`` rays x ``depth_group`` samples, with 3D positions); without X
    #: every choice is ``patch``.
    tokens: str = "auto"
    #: Decoder: ``queries`` (``num_queries`` learned queries, Hungarian-matched, the paper's)
    #: or ``dense`` (every spatial / patch token predicts one box relative to its cell centre).
    decoder: str = "queries"
    #: Side of a patch or spatial cell, in rays.
    patch: int = 10
    #: Samples along the ray per spatial token (``spatial`` tokens).
    depth_group: int = 8
    #: Average-pool factor over the H x W rays of a depth-slice token (``slice`` tokens).
    slice_pool: int = 6
    #: The tokens' positional encoding also holds the view's up direction (the batch's ``up``;
    #: needs shard schema 2 or later).
    up: bool = True
    #: Box head: log sizes relative to a learned per-class size (weighted by the predicted
    #: class probabilities).
    class_sizes: bool = False
    #: With ``class_sizes``: the learned class sizes are in metres (divided by each view's
    #: depth range), not normalised units.
    metric_sizes: bool = False
    #: Box head: the rotation is a yaw about the view's up direction (box y = up).
    upright: bool = False
    #: Crop refinement: side of the grid of samples (``crop_refine``^3) read around each box
    #: (:mod:`.crop`, needs X); 0: no refinement.
    crop_refine: int = 0
    #: Crop half side: this factor times the box's largest half size ...
    crop_scale: float = 1.3
    #: ... and at least this many metres.
    crop_min: float = 0.15
    #: ... in the steps after the first, at least this many metres (None: ``crop_min``); the
    #: first step's box can be far off, later ones are near their object.
    crop_min_next: float | None = None
    #: Refinement steps in turn, each with its own weights.
    crop_steps: int = 1
    #: Predictions refined per view (the likeliest ones).
    crop_top: int = 32
    #: The refinement also corrects the class logits.
    crop_classify: bool = False
    #: Token width d of the encoders, fusion and decoder.
    d_model: int = 256
    #: Attention heads of every attention layer (divides ``d_model``).
    num_heads: int = 8
    #: Transformer encoder layers per stream.
    enc_layers: int = 4
    #: Transformer decoder layers (``queries`` decoder).
    dec_layers: int = 4
    #: Hidden width of the transformer layers' feed-forward blocks.
    ff_dim: int = 1024
    #: Dropout probability of the transformer and fusion attention layers.
    dropout: float = 0.1
    #: Hidden width of the token projections (and of the crop refiners).
    proj_hidden: int = 256
    #: Learned queries J, the predictions per view (``queries`` decoder).
    num_queries: int = 100
    #: Object classes C (the logits have C + 1, the last is "no object"); from the benchmark.
    num_classes: int = 9
    #: Samples per ray N of the views; from the benchmark.
    num_samples: int = 64
    #: Rows of rays H of the views; from the benchmark.
    height: int = 240
    #: Columns of rays W of the views; from the benchmark.
    width: int = 180

    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """The fields a method's options set: all but :data:`INFO_FIELDS`."""
        return tuple(f.name for f in fields(cls) if f.name not in INFO_FIELDS)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "NeRF-Loc options") -> NeRFLocConfig:
        """The config of a JSON dict (a checkpoint's options with the benchmark's ``info``);
        missing fields keep their defaults, a key that is no field is a one-line
        :class:`~nerflocbench.errors.NerfLocBenchError` starting with ``where``."""
        known = [f.name for f in fields(cls)]
        unknown = [k for k in d if k not in known]
        if unknown:
            raise NerfLocBenchError(f"{where}: unknown NeRF-Loc option(s) "
                                    f"{', '.join(map(repr, unknown))}; known: {', '.join(known)}")
        return cls(**d)

    def to_dict(self) -> dict:
        """Every field (options and benchmark info) as a JSON dict."""
        return asdict(self)

    def options(self) -> dict:
        """The method options of this config (:meth:`option_names`), as a JSON dict."""
        return {k: getattr(self, k) for k in self.option_names()}


def _encoder(cfg: NeRFLocConfig) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.num_heads, cfg.ff_dim, cfg.dropout,
                                       batch_first=True)
    return nn.TransformerEncoder(layer, cfg.enc_layers, enable_nested_tensor=False)


class NeRFLoc(nn.Module):
    """forward(batch) -> {"logits": (B, J, C+1), "corners": (B, J, 8, 3) normalised}, and
    with the dense decoder "anchors" (B, J, 3) normalised (J = L tokens).

    ``batch`` holds, per used stream s, ``{s}_samples`` (B, H, W, N, 4) float32 (X),
    ``{s}_rgb`` (B, H, W, 3) (C), ``{s}_depth`` / ``{s}_opacity`` (B, H, W) (D), ``{s}_K``
    (B, 3, 3), and ``t`` (B, N) metres.
    """

    def __init__(self, cfg: NeRFLocConfig):
        super().__init__()
        check_dimensions(cfg.to_dict(), "nerfloc model options")   # before any allocation
        self.cfg = cfg
        self.modality = parse_modality(cfg.modality)
        if cfg.streams not in STREAM_CHOICES:
            raise ValueError(f"streams must be both, fine or coarse, got {cfg.streams!r}")
        if cfg.fusion not in ("attention", "mlp"):
            raise ValueError(f"fusion must be attention or mlp, got {cfg.fusion!r}")
        if cfg.head not in ("corners", "box"):
            raise ValueError(f"head must be corners or box, got {cfg.head!r}")
        if cfg.decoder not in ("queries", "dense"):
            raise ValueError(f"decoder must be queries or dense, got {cfg.decoder!r}")
        self.streams = STREAM_CHOICES[cfg.streams]
        self.token_kind = cfg.tokens
        if cfg.tokens == "auto":
            self.token_kind = "slice" if "X" in self.modality else "patch"
        elif cfg.tokens in ("slice", "spatial") and "X" not in self.modality:
            self.token_kind = "patch"      # both cut the samples X; renders alone are patches
        d = cfg.d_model
        self.tokenizers = nn.ModuleDict()
        self.encoders = nn.ModuleDict()
        for s in self.streams:
            if self.token_kind == "patch":
                tok = PatchTokenizer(s, self.modality, cfg.num_samples, cfg.patch, d,
                                     cfg.proj_hidden, use_up=cfg.up)
            elif self.token_kind == "slice":
                tok = SliceTokenizer(s, self.modality, cfg.num_samples, cfg.height, cfg.width,
                                     cfg.slice_pool, d, cfg.proj_hidden, use_up=cfg.up)
            elif self.token_kind == "spatial":
                tok = SpatialTokenizer(s, self.modality, cfg.num_samples, cfg.patch,
                                       cfg.depth_group, d, cfg.proj_hidden, use_up=cfg.up)
            else:
                raise ValueError(f"tokens must be patch, slice or spatial, got {cfg.tokens!r}")
            self.tokenizers[s] = tok
            self.encoders[s] = _encoder(cfg)
        if len(self.streams) == 2:
            if cfg.fusion == "attention":
                self.fuse_norm_q = nn.LayerNorm(d)
                self.fuse_norm_kv = nn.LayerNorm(d)
                self.fuse_attn = nn.MultiheadAttention(d, cfg.num_heads, dropout=cfg.dropout,
                                                       batch_first=True)
            else:
                self.fuse_mlp = mlp([2 * d, d, d])
        self.dense = cfg.decoder == "dense"
        if self.dense and self.token_kind == "slice":
            raise ValueError("the dense decoder needs spatial or patch tokens (their centres "
                             "are its anchors), not depth slices")
        if not self.dense:
            dec_layer = nn.TransformerDecoderLayer(d, cfg.num_heads, cfg.ff_dim, cfg.dropout,
                                                   batch_first=True)
            self.decoder = nn.TransformerDecoder(dec_layer, cfg.dec_layers,
                                                 norm=nn.LayerNorm(d))
            self.queries = nn.Parameter(torch.randn(cfg.num_queries, d) * 0.1)
        self.class_head = nn.Linear(d, cfg.num_classes + 1)
        if cfg.upright and cfg.head != "box":
            raise ValueError("upright boxes need the box head")
        self.box_head = CornerHead(d) if cfg.head == "corners" else BoxHead(d, upright=cfg.upright)
        if cfg.class_sizes and cfg.head == "box":   # one learned log size per object class
            self.class_log_size = nn.Parameter(torch.zeros(cfg.num_classes, 3))
        # (the cascade reads the samples X: a modality without them has no second stage, as
        # it has patch tokens instead of spatial cells; the ablation table says so)
        refiners = crop_cascade(cfg.to_dict(), self.streams, cfg.num_classes, cfg.proj_hidden)
        if refiners is not None:
            self.refiners = refiners
        if self.token_kind == "spatial" and not self.dense:
            # reference points: attention-weighted cell centres
            self.ref_q, self.ref_k = nn.Linear(d, d), nn.Linear(d, d)

    @property
    def required_streams(self) -> tuple[str, ...]:
        return self.streams

    def encode(self, batch: dict) -> torch.Tensor:
        """Fused tokens Ī (B, L, d)."""
        enc = {s: self.encoders[s](self.tokenizers[s](batch)) for s in self.streams}
        if len(self.streams) == 1:
            return enc[self.streams[0]]
        fine, coarse = enc["fine"], enc["coarse"]
        if self.cfg.fusion == "attention":
            g, _ = self.fuse_attn(self.fuse_norm_q(fine), self.fuse_norm_kv(coarse),
                                  self.fuse_norm_kv(coarse), need_weights=False)
            return fine + g
        if fine.shape != coarse.shape:
            raise ValueError(f"mlp fusion needs the same token grid for both streams, got "
                             f"{tuple(fine.shape)} and {tuple(coarse.shape)}")
        return fine + self.fuse_mlp(torch.cat([fine, coarse], dim=-1))

    def forward(self, batch: dict) -> dict:
        memory = self.encode(batch)
        if self.dense:
            h = memory                                             # (B, L, d), J = L
        else:
            tgt = self.queries[None].expand(memory.shape[0], -1, -1)
            h = self.decoder(tgt, memory)                          # (B, J, d)
        logits = self.class_head(h)
        if hasattr(self, "class_log_size"):
            # the size a query's class suggests (its probabilities over the object classes,
            # no gradient into them: a size error never changes the class), refined by the
            # head. The no-object class is left out: it has no size (no box is ever trained
            # with it), and mixing it in pulled the boxes of every low-confidence prediction
            # towards a size no object has.
            probs = logits.detach()[..., :-1].softmax(-1)              # (B, J, C)
            prior = probs @ self.class_log_size                        # (B, J, 3)
            if self.cfg.metric_sizes:   # learned sizes in metres; the frame's unit is the range
                prior = prior - torch.log(reference_frame(batch["t"])[1])[:, None, None]
            corners = self.box_head(h, prior, batch.get("up") if self.cfg.upright else None)
        elif self.cfg.head == "box":
            corners = self.box_head(h, None, batch.get("up") if self.cfg.upright else None)
        else:
            corners = self.box_head(h)
        out = {"logits": logits}
        if self.dense:
            anchors = self.tokenizers[self.streams[0]].positions   # (B, L, 3)
            corners = corners + anchors[:, :, None, :]
            out["anchors"] = anchors
        elif self.token_kind == "spatial":
            corners = corners + self.reference_points(h, memory)[:, :, None, :]
        if hasattr(self, "refiners"):
            corners, out["logits"], out["aux_corners"] = self.refiners(corners, logits, batch)
        out["corners"] = corners
        return out

    def reference_points(self, h: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """(B, J, 3) normalised: per query, the softmax(q k^T / sqrt(d))-weighted mean of the
        fine stream's cell centres (spatial tokens; fused memory is token-aligned with the fine
        stream). The box head predicts corners relative to it, so a query that attends to an
        object's cells follows the object wherever it is."""
        pos = self.tokenizers[self.streams[0]].positions           # (B, L, 3)
        att = self.ref_q(h) @ self.ref_k(memory).transpose(1, 2) / h.shape[-1] ** 0.5
        return att.softmax(-1) @ pos


def build_nerfloc(options: Mapping[str, Any], info: Mapping[str, Any]) -> NeRFLoc:
    """The trainer's build function: ``options`` (NeRFLocConfig option fields: the preset's
    with the run's), ``info`` (from the benchmark: :data:`INFO_FIELDS`, which win over the
    same keys in ``options``). A key that is no NeRFLocConfig field is a one-line error."""
    return NeRFLoc(NeRFLocConfig.from_dict({**options, **info}, "nerfloc model options"))
