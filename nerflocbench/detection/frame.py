"""The normalised camera frame of a view, in which every network predicts its corners.

``x_norm = (x - o) / s`` with the origin ``o = (0, 0, (t_0 + t_{N-1}) / 2)`` (the middle of
the sampled depth range on the optical axis) and the scale ``s = t_{N-1} - t_0`` (metres),
from the view's own sample depths ``t``. Objects inside the sampled volume therefore have
coordinates of order 1 whatever the scene's size. The networks' outputs, the set loss
(:mod:`.losses`) and the matcher (:mod:`.matcher`) work in it; decoding
(:func:`nerflocbench.training.detections.decode`) turns it back into metres.
"""

from __future__ import annotations

import torch


def reference_frame(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Origin (B, 3) and scale (B,) of the normalised frame, metres, from ``t`` (B, N) metres."""
    t = t.float()
    origin = torch.zeros(t.shape[0], 3, dtype=t.dtype, device=t.device)
    origin[:, 2] = 0.5 * (t[:, 0] + t[:, -1])
    scale = (t[:, -1] - t[:, 0]).clamp_min(1e-3)
    return origin, scale


def normalise(corners: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Metric corners (B, ..., 3) -> normalised, with the frame of each view's ``t`` (B, N)."""
    origin, scale = reference_frame(t)
    shape = (corners.shape[0],) + (1,) * (corners.dim() - 2)
    return (corners - origin.view(*shape, 3)) / scale.view(*shape, 1)


def denormalise(corners: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalise`: normalised (B, ..., 3) -> metres, camera frame."""
    origin, scale = reference_frame(t)
    shape = (corners.shape[0],) + (1,) * (corners.dim() - 2)
    return corners * scale.view(*shape, 1) + origin.view(*shape, 3)
