"""Box heads: decoder query features (B, J, d) -> corners (B, J, 8, 3) in the normalised frame.

The normalised frame is :func:`nerflocbench.training.detections.reference_frame`: metres minus
(0, 0, t_mid), divided by the sampled depth range ``t_{N-1} - t_0``.

* ``CornerHead`` (the paper's): a centre c (3) and 8 offsets o_k (8 x 3) -> corners c + o_k.
  The 8 corners are free, so an output need not be a true box (fit with ``box_from_corners``).
* ``BoxHead`` (beyond the paper): centre c (3), log size (3) and a rotation in the 6D
  representation of Zhou et al. (CVPR 2019: two 3-vectors, Gram-Schmidt to the first two
  columns of R, the third their cross product) -> corners ``c + R (size * u_k)`` with u_k the
  unit-box corners in Objectron order: every output is a true box.
"""

from __future__ import annotations

import torch
from torch import nn

from nerflocbench.geometry.boxes import UNIT_BOX_KEYPOINTS

from .tokens import mlp


def rotation_6d(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) rotation matrices (columns b1, b2, b3; det +1)."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = nn.functional.normalize(a1, dim=-1, eps=1e-8)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = nn.functional.normalize(a2, dim=-1, eps=1e-8)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


class CornerHead(nn.Module):
    """(B, J, d) -> (B, J, 8, 3): centre + per-corner offsets (normalised units)."""

    def __init__(self, d_model: int):
        super().__init__()
        self.net = mlp([d_model, d_model, d_model, 3 + 24])

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = self.net(h)
        centre = out[..., :3]
        offsets = out[..., 3:].unflatten(-1, (8, 3))
        return centre[..., None, :] + offsets


class BoxHead(nn.Module):
    """(B, J, d) -> (B, J, 8, 3) corners of true boxes (centre, size, 6D rotation)."""

    def __init__(self, d_model: int, init_size: float = 0.25):
        super().__init__()
        self.net = mlp([d_model, d_model, d_model, 3 + 3 + 6])
        self.log_init = float(torch.log(torch.tensor(init_size)))
        self.register_buffer("unit", torch.tensor(UNIT_BOX_KEYPOINTS[1:], dtype=torch.float32),
                             persistent=False)
        with torch.no_grad():  # start near the identity rotation
            self.net[-1].bias[6:] = torch.tensor([1.0, 0, 0, 0, 1.0, 0])

    def parts(self, h: torch.Tensor, size_prior: torch.Tensor | None = None):
        """centre (B, J, 3), size (B, J, 3) (full edges), rotation (B, J, 3, 3); normalised.
        ``size_prior`` (B, J, 3): a log size the predicted log size is relative to."""
        out = self.net(h)
        centre = out[..., :3]
        log_size = out[..., 3:6] + self.log_init
        if size_prior is not None:
            log_size = log_size + size_prior
        size = torch.exp(log_size.clamp(-8.0, 4.0))
        return centre, size, rotation_6d(out[..., 6:])

    def forward(self, h: torch.Tensor, size_prior: torch.Tensor | None = None) -> torch.Tensor:
        centre, size, rot = self.parts(h, size_prior)
        local = size[..., None, :] * self.unit.to(h.dtype)     # (B, J, 8, 3)
        return local @ rot.transpose(-1, -2) + centre[..., None, :]
