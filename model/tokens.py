"""Input adapters: how one stream of one view becomes a set of tokens.

Three tokenisers, chosen by the ``tokens`` option (``auto``, the default preset's, takes depth
slices when the modality has X and patches otherwise; the tiny preset takes spatial cells):

**Depth slices** (``SliceTokenizer``): one token per sample depth t_k. The k-th sample of every
ray (rgb and alpha, see below), average-pooled by ``slice_pool`` on H and W, is flattened
(``ceil(H/q) * ceil(W/q) * 4`` numbers, row-major, so the image position of a pixel is its place
in the vector); a 3-layer MLP maps it to d. Its positional encoding holds t_k normalised to the
sample range and the stream's intrinsics (fx / W, fy / H, cx / W, cy / H). With C and / or D
one more token holds the pooled rendered colour / depth (2-layer MLP). N (+1) tokens per
stream; the fine and coarse streams share t, so token k of both is the same depth plane (the
alignment the MLP fusion uses).

With ``use_up`` (NeRF-Loc's ``up`` option, on in both presets) the positional encoding of
every token of either kind also holds the capture's up direction in the view's camera frame
(``up``, from the capture's gravity, never the annotations): boxes stand upright in the world,
and the camera's pitch (12-45 degrees on the demo clips) is otherwise left to guess.

**Ray-bundle patches** (``PatchTokenizer``): the H x W ray grid is cut into p x p patches; a
token concatenates the per-ray features of its p*p rays (X: N * 4, C: 3, D: 2), a 3-layer MLP
maps it to d, and a positional encoding of the patch centre's ray direction ``K^{-1}[u, v, 1]``
(x/z, y/z, Fourier features) and of the sample range (log t_0, log t_{N-1}) is added.
ceil(H/p) * ceil(W/p) tokens; both streams have the same grid, so token i of either is the
same (row, column) cell. Used for modalities without X (slices need the samples).

**Spatial cells** (``SpatialTokenizer``, see its docstring): one token per 3D cell of the
view's sample grid (p x p rays x ``depth_group`` samples) with a 3D positional encoding of the
cell centre, so a token means the same wherever in the view it is.

Which tokens each preset uses was chosen by measurement (README, "Choices, measured"; the cost
of a training step per tokeniser: ``benchmarks/train_step.py``).

Per-ray features (:func:`pixel_features`):

* X: for every one of the N samples of the ray, rgb (3, in [0, 1]) and the opacity of the
  sample's segment ``alpha = 1 - exp(-sigma * dt)`` (dt = t[1] - t[0], metres), which maps
  sigma (1/m, up to 6e4) into [0, 1] the way volume rendering uses it -> N * 4 numbers;
* C: the rendered colour (3);
* D: the rendered depth normalised to the sample range, ``(D - A * t_0) / (t_{N-1} - t_0)``
  (in [0, A] since D is not divided by the opacity A), and the opacity A itself (2).

Shapes: every tokenizer maps the batch (see :mod:`nerflocbench.dataset.torch_dataset`) to
``tokens (B, L, d)``; attention later runs over L, one view at a time.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from nerflocbench.detection.frame import normalise

MODALITIES = ("X", "C", "D")


def mlp(dims: list[int], final_act: bool = False) -> nn.Sequential:
    """Linear layers ``dims[0] -> ... -> dims[-1]`` with ReLU between (len(dims) - 1 layers)."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or final_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def fourier(x: torch.Tensor, num_freqs: int) -> torch.Tensor:
    """(..., k) -> (..., k * (1 + 2 * num_freqs)): x, sin(2^i pi x), cos(2^i pi x)."""
    freqs = (2.0 ** torch.arange(num_freqs, dtype=x.dtype, device=x.device)) * math.pi
    ang = x[..., None] * freqs                                  # (..., k, F)
    return torch.cat([x, ang.sin().flatten(-2), ang.cos().flatten(-2)], dim=-1)


def pixel_features(batch: dict, stream: str, modality: tuple[str, ...]) -> torch.Tensor:
    """Per-ray input features of one stream -> (B, H, W, F) float32 (see the module docstring).

    Uses ``{stream}_samples`` (B, H, W, N, 4) for X, ``{stream}_rgb`` (B, H, W, 3) for C,
    ``{stream}_depth`` / ``{stream}_opacity`` (B, H, W) for D, and ``t`` (B, N) metres.
    """
    t = batch["t"].float()
    t0, t1 = t[:, 0], t[:, -1]
    feats = []
    if "X" in modality:
        s = batch[f"{stream}_samples"].float()                    # (B, H, W, N, 4)
        dt = (t[:, 1] - t[:, 0]) if t.shape[1] > 1 else torch.ones_like(t0)
        alpha = 1.0 - torch.exp(-s[..., 3] * dt[:, None, None, None])
        x = torch.cat([s[..., :3], alpha[..., None]], dim=-1)   # (B, H, W, N, 4)
        feats.append(x.flatten(-2))
    if "C" in modality:
        feats.append(batch[f"{stream}_rgb"].float())
    if "D" in modality:
        a = batch[f"{stream}_opacity"].float()
        d = (batch[f"{stream}_depth"].float() - a * t0[:, None, None]) / \
            (t1 - t0).clamp_min(1e-6)[:, None, None]
        feats.append(torch.stack([d, a], dim=-1))
    return torch.cat(feats, dim=-1)


def view_up(batch: dict) -> torch.Tensor:
    """(B, 3) the capture's up direction in each view's camera frame (``up`` of the batch,
    unit; see ``views/up`` of the shard schema)."""
    if "up" not in batch:
        raise ValueError("this network uses the up direction: the batch has no 'up' (build the "
                         "benchmark with shard schema 2 or later)")
    return batch["up"].float()


def feature_dim(modality: tuple[str, ...], num_samples: int) -> int:
    """F of :func:`pixel_features`: 4N [X] + 3 [C] + 2 [D]."""
    return 4 * num_samples * ("X" in modality) + 3 * ("C" in modality) + 2 * ("D" in modality)


def ray_directions(kmat: torch.Tensor, rows: int, cols: int, step: int) -> torch.Tensor:
    """Camera-frame ray directions (x/z, y/z) of the centres of a grid of step x step cells.

    Args:
        kmat: (B, 3, 3) intrinsics in pixels (pixel centres at +0.5).
        rows, cols: grid size; cell (i, j) covers pixels [i*step, (i+1)*step) x [j*step, ...).

    Returns:
        (B, rows, cols, 2) tangents of the ray angles, unitless.
    """
    dev, dt = kmat.device, kmat.dtype
    v = (torch.arange(rows, device=dev, dtype=dt) + 0.5) * step
    u = (torch.arange(cols, device=dev, dtype=dt) + 0.5) * step
    fx, fy = kmat[:, 0, 0], kmat[:, 1, 1]
    cx, cy = kmat[:, 0, 2], kmat[:, 1, 2]
    x = (u[None, :] - cx[:, None]) / fx[:, None]                 # (B, cols)
    y = (v[None, :] - cy[:, None]) / fy[:, None]                 # (B, rows)
    return torch.stack([x[:, None, :].expand(-1, rows, -1),
                        y[:, :, None].expand(-1, -1, cols)], dim=-1)


class PatchTokenizer(nn.Module):
    """Ray-bundle patch tokens of one stream: (batch) -> (B, L, d), L = ceil(H/p) * ceil(W/p).

    H and W that ``p`` does not divide are zero-padded at the bottom / right.
    """

    def __init__(self, stream: str, modality: tuple[str, ...], num_samples: int, patch: int,
                 d_model: int, hidden: int, num_freqs: int = 6, use_up: bool = False):
        super().__init__()
        self.stream, self.modality, self.patch = stream, tuple(modality), int(patch)
        in_dim = self.patch ** 2 * feature_dim(self.modality, num_samples)
        self.proj = mlp([in_dim, hidden, hidden, d_model])       # l^F or l^C: 3 layers
        self.num_freqs = num_freqs
        self.use_up = bool(use_up)
        self.pos = nn.Linear((4 + 3 * self.use_up) * (1 + 2 * num_freqs), d_model)

    def grid(self, h: int, w: int) -> tuple[int, int]:
        return -(-h // self.patch), -(-w // self.patch)

    def forward(self, batch: dict) -> torch.Tensor:
        f = pixel_features(batch, self.stream, self.modality)    # (B, H, W, F)
        b, h, w, c = f.shape
        p = self.patch
        rows, cols = self.grid(h, w)
        if rows * p != h or cols * p != w:
            f = nn.functional.pad(f, (0, 0, 0, cols * p - w, 0, rows * p - h))
        f = f.reshape(b, rows, p, cols, p, c).permute(0, 1, 3, 2, 4, 5)
        tokens = self.proj(f.reshape(b, rows * cols, p * p * c))  # (B, L, d)
        dirs = ray_directions(batch[f"{self.stream}_K"].float(), rows, cols, p)
        t = batch["t"].float()
        rng = torch.stack([t[:, 0], t[:, -1]], dim=-1).clamp_min(1e-3).log()  # (B, 2)
        pe_in = [dirs.reshape(b, rows * cols, 2), rng[:, None, :].expand(-1, rows * cols, -1)]
        if self.use_up:
            pe_in.append(view_up(batch)[:, None, :].expand(-1, rows * cols, -1))
        # anchors of a dense decoder: the patch's centre ray at the middle of the sampled range
        # (a patch has no depth of its own), normalised frame
        zmid = 0.5 * (t[:, 0] + t[:, -1])                                   # (B,)
        xy = dirs.reshape(b, rows * cols, 2) * zmid[:, None, None]
        self.positions = normalise(torch.cat([xy, zmid[:, None, None].expand(-1, rows * cols, 1)],
                                             dim=-1), t)
        return tokens + self.pos(fourier(torch.cat(pe_in, dim=-1), self.num_freqs))


class SliceTokenizer(nn.Module):
    """Depth-slice tokens: (batch) -> (B, N [+1], d). X is required.

    One token per sample depth k: the k-th sample of every ray, average-pooled to
    ``ceil(H/pool) x ceil(W/pool)`` and flattened (x 4), plus a positional encoding of t_k
    (normalised to [0, 1) over the range) and the intrinsics; with C or D one more token holds
    the pooled rendered colour / depth.
    """

    def __init__(self, stream: str, modality: tuple[str, ...], num_samples: int, height: int,
                 width: int, pool: int, d_model: int, hidden: int, num_freqs: int = 6,
                 use_up: bool = False):
        super().__init__()
        if "X" not in modality:
            raise ValueError("depth-slice tokens need the samples (X)")
        self.stream, self.modality, self.pool = stream, tuple(modality), int(pool)
        self.hp, self.wp = -(-height // pool), -(-width // pool)
        self.proj = mlp([self.hp * self.wp * 4, hidden, hidden, d_model])
        extra = 3 * ("C" in modality) + 2 * ("D" in modality)
        self.image_proj = mlp([self.hp * self.wp * extra, hidden, d_model]) if extra else None
        self.num_freqs = num_freqs
        self.use_up = bool(use_up)
        self.pos = nn.Linear((5 + 3 * self.use_up) * (1 + 2 * num_freqs), d_model)

    def forward(self, batch: dict) -> torch.Tensor:
        f = pixel_features(batch, self.stream, self.modality)    # (B, H, W, F)
        n = batch["t"].shape[1]
        h, w = f.shape[1:3]
        k = batch[f"{self.stream}_K"].float()
        intr = torch.stack([k[:, 0, 0] / w, k[:, 1, 1] / h, k[:, 0, 2] / w, k[:, 1, 2] / h], -1)
        f = nn.functional.adaptive_avg_pool2d(f.permute(0, 3, 1, 2), (self.hp, self.wp))
        f = f.permute(0, 2, 3, 1)                                 # (B, hp, wp, F)
        b = f.shape[0]
        x = f[..., :4 * n].reshape(b, self.hp * self.wp, n, 4).permute(0, 2, 1, 3)
        tokens = self.proj(x.reshape(b, n, -1))
        t = batch["t"].float()
        tn = (t - t[:, :1]) / (t[:, -1:] - t[:, :1]).clamp_min(1e-6)
        pe_in = [tn[..., None], intr[:, None, :].expand(-1, n, -1)]
        if self.use_up:
            pe_in.append(view_up(batch)[:, None, :].expand(-1, n, -1))
        tokens = tokens + self.pos(fourier(torch.cat(pe_in, dim=-1), self.num_freqs))
        if self.image_proj is not None:
            img = self.image_proj(f[..., 4 * n:].reshape(b, 1, -1))
            tokens = torch.cat([tokens, img], dim=1)
        return tokens


class SpatialTokenizer(nn.Module):
    """Spatial tokens: one per 3D cell of the view's sample grid, with a 3D positional encoding.

    The H x W x N samples are cut into cells of ``patch`` x ``patch`` rays by ``depth_group``
    consecutive samples (zero-padded at the bottom / right / far end); a token is the shared
    MLP of its cell's ``patch^2 * depth_group * 4`` sample features (rgb, alpha as in
    :func:`pixel_features`; with C / D the cell's rays' rendered colour / depth are appended),
    so the same content makes the same feature wherever it is: translation equivariant. Its
    positional encoding is that of the cell centre in the normalised camera frame of
    :func:`nerflocbench.detection.frame.reference_frame` (x = z (u - cx) / fx, y likewise,
    z = the mean depth of the cell's samples; minus (0, 0, t_mid), divided by the range), plus
    the up direction with ``use_up``. ``forward`` returns tokens (B, L, d) and stores the
    centres (B, L, 3) in ``self.positions`` for the decoder's reference points.
    L = ceil(H/p) * ceil(W/p) * ceil(N/g).
    """

    def __init__(self, stream: str, modality: tuple[str, ...], num_samples: int, patch: int,
                 depth_group: int, d_model: int, hidden: int, num_freqs: int = 6,
                 use_up: bool = False):
        super().__init__()
        if "X" not in modality:
            raise ValueError("spatial tokens need the samples (X)")
        self.stream, self.modality = stream, tuple(modality)
        self.patch, self.group = int(patch), int(depth_group)
        extra = 3 * ("C" in modality) + 2 * ("D" in modality)
        self.extra = extra
        in_dim = self.patch ** 2 * (self.group * 4 + extra)
        self.proj = mlp([in_dim, hidden, hidden, d_model])
        self.num_freqs = num_freqs
        self.use_up = bool(use_up)
        self.pos = nn.Linear((3 + 3 * self.use_up) * (1 + 2 * num_freqs), d_model)
        self.positions: torch.Tensor | None = None

    def forward(self, batch: dict) -> torch.Tensor:
        f = pixel_features(batch, self.stream, self.modality)    # (B, H, W, F)
        t = batch["t"].float()
        b, h, w, _ = f.shape
        n = t.shape[1]
        p, g = self.patch, self.group
        rows, cols, slabs = -(-h // p), -(-w // p), -(-n // g)
        x = f[..., :4 * n].reshape(b, h, w, n, 4)
        x = nn.functional.pad(x, (0, 0, 0, slabs * g - n, 0, cols * p - w, 0, rows * p - h))
        x = x.reshape(b, rows, p, cols, p, slabs, g, 4).permute(0, 1, 3, 5, 2, 4, 6, 7)
        x = x.reshape(b, rows, cols, slabs, p * p * g * 4)
        if self.extra:
            e = nn.functional.pad(f[..., 4 * n:], (0, 0, 0, cols * p - w, 0, rows * p - h))
            e = e.reshape(b, rows, p, cols, p, self.extra).permute(0, 1, 3, 2, 4, 5)
            e = e.reshape(b, rows, cols, 1, -1).expand(-1, -1, -1, slabs, -1)
            x = torch.cat([x, e], dim=-1)
        tokens = self.proj(x.reshape(b, rows * cols * slabs, -1))
        # cell centres: ray of the patch centre (clamped to the image) at the slab's mean depth
        tp = nn.functional.pad(t, (0, slabs * g - n), value=float("nan")).reshape(b, slabs, g)
        z = torch.nanmean(tp, dim=-1)                                          # (B, S)
        dirs = ray_directions(batch[f"{self.stream}_K"].float(), rows, cols, p)  # (B, R, C, 2)
        xyz = torch.cat([dirs[:, :, :, None, :] * z[:, None, None, :, None],
                         z[:, None, None, :, None].expand(-1, rows, cols, -1, -1)], dim=-1)
        pos = normalise(xyz.reshape(b, -1, 3), t)                              # (B, L, 3)
        self.positions = pos
        pe_in = [pos]
        if self.use_up:
            pe_in.append(view_up(batch)[:, None, :].expand(-1, pos.shape[1], -1))
        return tokens + self.pos(fourier(torch.cat(pe_in, dim=-1), self.num_freqs))
