"""Box heads: decoder query features (B, J, d) -> corners (B, J, 8, 3) in the normalised frame.

The normalised frame is :func:`nerflocbench.detection.frame.reference_frame`: metres minus
(0, 0, t_mid), divided by the sampled depth range ``t_{N-1} - t_0``.

* ``CornerHead`` (the paper's): a centre c (3) and 8 offsets o_k (8 x 3) -> corners c + o_k.
  The 8 corners are free, so an output need not be a true box (fit with ``box_from_corners``).
* ``BoxHead`` (beyond the paper): centre c (3), log size (3) and a rotation in the 6D
  representation of Zhou et al. (CVPR 2019: two 3-vectors, Gram-Schmidt to the first two
  columns of R, the third their cross product) -> corners ``c + R (size * u_k)`` with u_k the
  unit-box corners in Objectron order: every output is a true box. With ``upright`` the
  rotation is a yaw about the view's up direction instead (the box's y axis is the capture's
  up, as for gravity-aligned Objectron boxes): :func:`upright_rotation`.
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


def upright_rotation(yaw: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """(..., 2) yaw vectors (cos, sin up to scale) and (..., 3) unit up directions -> (..., 3, 3)
    rotations whose second column (the box's y) is ``up``.

    The yaw is measured in the plane orthogonal to ``up`` from e1, the camera's x axis projected
    onto that plane (e2 = e1 x up completes it); the box x axis is cos e1 + sin e2 and its z axis
    x cross y. Defined wherever up is not the camera's x axis (then e1 falls back to camera z).
    """
    up = nn.functional.normalize(up, dim=-1, eps=1e-8)
    ex = torch.zeros_like(up)
    ex[..., 0] = 1.0
    ez = torch.zeros_like(up)
    ez[..., 2] = 1.0
    ref = torch.where((up[..., :1].abs() > 0.99), ez, ex)
    e1 = nn.functional.normalize(ref - (ref * up).sum(-1, keepdim=True) * up, dim=-1, eps=1e-8)
    e2 = torch.linalg.cross(e1, up, dim=-1)
    cs = nn.functional.normalize(yaw, dim=-1, eps=1e-8)
    bx = cs[..., :1] * e1 + cs[..., 1:] * e2
    bz = torch.linalg.cross(bx, up, dim=-1)
    return torch.stack([bx, up, bz], dim=-1)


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

    def __init__(self, d_model: int, init_size: float = 0.25, upright: bool = False):
        super().__init__()
        self.upright = bool(upright)
        self.net = mlp([d_model, d_model, d_model, 3 + 3 + (2 if self.upright else 6)])
        self.log_init = float(torch.log(torch.tensor(init_size, device="cpu")))
        self.register_buffer("unit", torch.tensor(UNIT_BOX_KEYPOINTS[1:], dtype=torch.float32),
                             persistent=False)
        with torch.no_grad():  # start near the identity rotation (upright: yaw 0)
            self.net[-1].bias[6:] = torch.tensor([1.0, 0] if self.upright
                                                 else [1.0, 0, 0, 0, 1.0, 0])

    def parts(self, h: torch.Tensor, size_prior: torch.Tensor | None = None,
              up: torch.Tensor | None = None):
        """centre (B, J, 3), size (B, J, 3) (full edges), rotation (B, J, 3, 3); normalised.
        ``size_prior`` (B, J, 3): a log size the predicted log size is relative to; ``up``
        (B, 3) unit, camera frame: needed by an upright head."""
        out = self.net(h)
        centre = out[..., :3]
        log_size = out[..., 3:6] + self.log_init
        if size_prior is not None:
            log_size = log_size + size_prior
        size = torch.exp(log_size.clamp(-8.0, 4.0))
        if self.upright:
            if up is None:
                raise ValueError("an upright box head needs the view's up direction")
            rot = upright_rotation(out[..., 6:], up[:, None, :].expand(-1, h.shape[1], -1))
        else:
            rot = rotation_6d(out[..., 6:])
        return centre, size, rot

    def forward(self, h: torch.Tensor, size_prior: torch.Tensor | None = None,
                up: torch.Tensor | None = None) -> torch.Tensor:
        centre, size, rot = self.parts(h, size_prior, up)
        local = size[..., None, :] * self.unit.to(h.dtype)     # (B, J, 8, 3)
        return local @ rot.transpose(-1, -2) + centre[..., None, :]
