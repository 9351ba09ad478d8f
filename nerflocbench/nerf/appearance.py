"""Per-frame appearance: a learned affine colour transform of each training frame's renders.

A phone changes exposure and white balance from frame to frame; a field that must reproduce
every frame's colours as they are learns their average and blurs the rest into view-dependent
noise. Each training frame ``f`` gets ``c' = A_f c + b_f`` applied to the field's rendered
colour ``c`` (3,) before the loss (3 x 3 ``A_f`` and 3 ``b_f``: exposure, white balance and a
little colour cross-talk, the sRGB tone curve's effect of a gain being close to affine). The
field keeps one appearance, the *mean* over the training frames: ``A_f = I + W_f - mean(W)``,
``b_f = v_f - mean(v)``, so renders of the field (held-out frames, shards) are in the training
frames' average exposure and white balance, and the transforms cannot drift all together
against the field's colours.

Held-out frames have no learned transform: they are scored either with the mean one (the
field as it is, :func:`~nerflocbench.nerf.heldout.evaluate_raw`) or with an affine colour
fitted on their own left half (:func:`fit_affine`, the ``aligned`` protocol of
:mod:`nerflocbench.nerf.heldout`).
"""

from __future__ import annotations

import torch
import torch.nn as nn


class AffineAppearance(nn.Module):
    """Affine colour transforms of ``num_frames`` frames (indices 0 .. num_frames - 1).

    ``weight`` (F, 3, 4) holds each frame's raw residual ``[W_f | v_f]``; the transform applied
    is the residual minus its mean over frames plus the identity (module docstring), exactly
    the identity at initialisation.
    """

    def __init__(self, num_frames: int):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(int(num_frames), 3, 4))

    def residuals(self) -> torch.Tensor:
        """(F, 3, 4) ``[A_f - I | b_f]``, mean zero over frames."""
        return self.weight - self.weight.mean(dim=0, keepdim=True)

    def transforms(self) -> torch.Tensor:
        """(F, 3, 4) ``[A_f | b_f]`` of every frame."""
        eye = torch.eye(3, 4, dtype=self.weight.dtype, device=self.weight.device)
        return self.residuals() + eye

    def forward(self, color: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        """Colours (B, 3) rendered for rays of frames (B,) (int64) -> (B, 3) ``A_f c + b_f``
        (not clamped: the loss compares them with the frame's pixels in [0, 1])."""
        r = self.residuals()[frames]
        return color + torch.einsum("bij,bj->bi", r[:, :, :3], color) + r[:, :, 3]

    def regulariser(self) -> torch.Tensor:
        """Mean squared residual (scalar): keeps each frame's transform near the mean one, so
        that only what the frames' colours really disagree on moves into the transforms."""
        return self.residuals().pow(2).mean()


def fit_affine(pred: torch.Tensor, target: torch.Tensor, ridge: float = 1e-3) -> torch.Tensor:
    """The affine colour transform (3, 4) ``[A | b]`` minimising ``|A pred + b - target|^2``
    over (P, 3) colour pairs, with a ridge of ``ridge * P`` towards the identity (a frame of
    one flat colour then keeps A near I instead of an arbitrary solution). Closed form (4 x 4
    normal equations, float64)."""
    x = torch.cat([pred, torch.ones_like(pred[:, :1])], dim=1).double()   # (P, 4)
    y = target.double()
    lam = ridge * x.shape[0]
    m0 = torch.eye(4, 3, dtype=torch.float64, device=x.device)            # [I; 0]
    a = x.t() @ x + lam * torch.eye(4, dtype=torch.float64, device=x.device)
    m = torch.linalg.solve(a, x.t() @ y + lam * m0)                         # (4, 3)
    return m.t().to(pred.dtype)


def apply_affine(transform: torch.Tensor, color: torch.Tensor) -> torch.Tensor:
    """``A c + b`` of colours (..., 3) under one transform (3, 4)."""
    return color @ transform[:, :3].t() + transform[:, 3]
