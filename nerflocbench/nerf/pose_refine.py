"""Camera pose refinement: small regularised SE(3) corrections per training frame.

COLMAP's poses of a hand-held capture are off by a fraction of a degree and a centimetre or
two; a field trained on them sees each surface point at slightly different places in different
frames and blurs it. Each training frame ``f`` gets a rotation ``R_f = exp(omega_f)`` about its
own camera centre and a translation ``scale * tau_f`` of that centre, both in world axes::

    d' = R_f d,    o' = o + scale * tau_f

``omega_f`` (3,) radians, ``tau_f`` (3,) in units of ``scale`` (metres, the capture's camera
distance: the same parameters for a metric capture and for one that colmap2nerf scaled), both
zero at initialisation. Rotating about the centre keeps rotation and translation apart (a
rotation about the world origin would also move the camera).

The corrections of a fit's frames have zero mean (``zero_mean``: the parameters' mean is
subtracted): all the cameras turning or moving together, with the scene following, would
change no training pixel, and such a drift of the whole capture away from the world frame
would leave the held-out frames (never corrected) misaligned. A Gaussian prior
(:meth:`PoseCorrections.regulariser`, the fit's ``pose_weight``) keeps them small.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) (radians; Rodrigues'
    formula, with its Taylor series near 0 so that the gradient at 0 is exact)."""
    theta2 = (omega * omega).sum(dim=-1, keepdim=True)[..., None]         # (..., 1, 1)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / torch.where(
        small, torch.ones_like(theta2), theta2))
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*omega.shape, 3)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(k)
    return eye + a * k + b * (k @ k)


class PoseCorrections(nn.Module):
    """SE(3) corrections of ``num_frames`` cameras (module docstring).

    ``delta`` (F, 6): raw ``omega`` (radians) then ``tau`` (units of ``scale`` metres); the
    corrections applied are ``delta`` minus its mean over frames with ``zero_mean`` (a fit's
    training frames), ``delta`` itself without (one frame aligned alone).
    """

    def __init__(self, num_frames: int, scale: float = 1.0, zero_mean: bool = False):
        super().__init__()
        self.scale = float(scale)
        self.zero_mean = bool(zero_mean)
        self.delta = nn.Parameter(torch.zeros(int(num_frames), 6))

    def corrections(self) -> torch.Tensor:
        """(F, 6) the corrections applied (``omega`` radians, ``tau`` in units of scale)."""
        return self.delta - self.delta.mean(dim=0, keepdim=True) if self.zero_mean else self.delta

    def rotations(self) -> torch.Tensor:
        """(F, 3, 3) world-axes rotations of the frames about their camera centres."""
        return so3_exp(self.corrections()[:, :3])

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor, frames: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rays (B, 3) origins and unit directions of frames (B,) (int64) -> the corrected
        (origins, dirs), (B, 3) each (directions stay unit: a rotation)."""
        corr = self.corrections()
        rot = so3_exp(corr[:, :3])[frames]
        d = (rot @ dirs.unsqueeze(-1)).squeeze(-1)
        o = origins + self.scale * corr[frames, 3:]
        return o, d

    def regulariser(self) -> torch.Tensor:
        """Mean squared correction (scalar): radians^2 and (translation / scale)^2 alike."""
        return self.corrections().pow(2).mean()

    @torch.no_grad()
    def corrected(self, cam_to_world: np.ndarray) -> np.ndarray:
        """The corrected poses (F, 4, 4) of (F, 4, 4) OpenCV camera -> world poses."""
        c2w = np.array(cam_to_world, dtype=np.float64, copy=True)
        corr = self.corrections().detach().double()
        rot = so3_exp(corr[:, :3]).cpu().numpy()
        c2w[:, :3, :3] = rot @ c2w[:, :3, :3]
        c2w[:, :3, 3] += self.scale * corr[:, 3:].cpu().numpy()
        return c2w


def pose_errors(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angles (F,) degrees and centre distances (F,) (the poses' units) between two
    sets of (F, 4, 4) camera -> world poses."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rel = np.einsum("fji,fjk->fik", a[:, :3, :3], b[:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return np.degrees(np.arccos(cos)), np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)


def poses_known_exact(clip) -> bool:
    """Whether a clip's poses are exact by construction, so that refining them can only fit
    noise: the toolkit's own synthetic clips, in memory (``source_format`` ``"memory"``) or
    written by ``nerflocbench synth`` (a ``synth_info.json`` in the clip's folder, the
    generator's record), and nerfstudio scenes whose ``transforms.json`` says
    ``"poses_exact": true`` (``source_info["poses_exact"]``, :mod:`nerflocbench.io.nerfstudio`:
    a scene rendered from its own cameras). A capture's poses (ARKit in Objectron clips,
    COLMAP or a phone's tracking in nerfstudio scenes) are estimates.

    On exact poses, refinement still moves each frame by a few hundredths of a degree (the
    corrections absorb what the field cannot yet represent) and costs held-out PSNR; a prior
    strong enough to stop that also stops the corrections a COLMAP capture needs
    (``benchmarks/real_capture.py``, README "Real captures")."""
    if getattr(clip, "source_format", None) == "memory":
        return True
    info = getattr(clip, "source_info", None)
    if isinstance(info, dict) and info.get("poses_exact") is True:
        return True
    path = getattr(clip, "path", None)
    return path is not None and (Path(path) / "synth_info.json").is_file()


def refines_poses(setting, clip) -> bool:
    """A preset's ``pose_refine`` (True, False or ``"auto"``: unless
    :func:`poses_known_exact`) for ``clip``."""
    if isinstance(setting, str):
        if setting != "auto":
            from ..errors import NerfLocBenchError
            raise NerfLocBenchError(f"pose_refine {setting!r}: expected true, false or 'auto'")
        return not poses_known_exact(clip)
    return bool(setting)
