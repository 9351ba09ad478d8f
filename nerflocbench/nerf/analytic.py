"""Analytic radiance fields with known geometry: ground truth for the refinement and its tests.

:class:`BoxDensityField` is solid matter (a constant density) inside oriented boxes and,
optionally, in a floor slab; everything else is empty. Refining a box against it must give
the box back exactly, which separates the refinement's own error from a fitted field's blur.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from .field import RadianceField, register_field

__all__ = ["BoxDensityField", "GreyField"]


class GreyField(RadianceField):
    """A field given by its density alone (subclasses define ``density``); colour 0.5 grey."""

    def query(self, xyz: torch.Tensor, dirs: torch.Tensor):
        """(rgb (..., 3) = 0.5, sigma (...,)) at world points ``xyz`` (..., 3)."""
        sig = self.density(xyz)
        return torch.full((*sig.shape, 3), 0.5, dtype=xyz.dtype, device=xyz.device), sig


@register_field
class BoxDensityField(GreyField):
    """Density ``density`` /m inside the given boxes (and in a ``floor_thickness`` m slab
    just below ``floor`` along world y, when ``floor`` is not None), 0 elsewhere; grey.

    Args:
        boxes: ``(rot (3, 3), centre (3,), size (3,))`` per box: box -> world rotation
            (columns = the box's axes), centre and full sizes in metres, world frame.
        floor: height (world y, metres) of the floor slab's top, or None for no floor.
        density: sigma inside, per metre (1e5: opaque within a tenth of a millimetre).
        floor_thickness: the slab's thickness, metres.
    """

    def __init__(self, boxes: Sequence, floor: float | None = None, density: float = 1e5,
                 floor_thickness: float = 0.05):
        super().__init__()
        self.boxes = [(np.asarray(r, float), np.asarray(c, float), np.asarray(s, float))
                      for r, c, s in boxes]
        self.floor = None if floor is None else float(floor)
        self.value = float(density)
        self.floor_thickness = float(floor_thickness)

    def config(self) -> dict:
        return {"boxes": [[r.tolist(), c.tolist(), s.tolist()] for r, c, s in self.boxes],
                "floor": self.floor, "density": self.value,
                "floor_thickness": self.floor_thickness}

    def density(self, xyz: torch.Tensor) -> torch.Tensor:
        """sigma (...,) per metre at world points ``xyz`` (..., 3), metres."""
        sig = torch.zeros(xyz.shape[:-1], dtype=xyz.dtype, device=xyz.device)
        for r, c, s in self.boxes:
            q = (xyz - torch.as_tensor(c, dtype=xyz.dtype, device=xyz.device)) @ \
                torch.as_tensor(r, dtype=xyz.dtype, device=xyz.device)
            inside = (q.abs() <= torch.as_tensor(s / 2, dtype=xyz.dtype,
                                                 device=xyz.device)).all(-1)
            sig = torch.where(inside, torch.full_like(sig, self.value), sig)
        if self.floor is not None:
            y = xyz[..., 1]
            slab = (y <= self.floor) & (y > self.floor - self.floor_thickness)
            sig = torch.where(slab, torch.full_like(sig, self.value), sig)
        return sig
