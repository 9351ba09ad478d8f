"""Analytic solids of the synthetic objects: boxes, tubes and ellipsoids, posed in an object frame.

- ``box``: half extents (hx, hy, hz).
- ``tube``: a hollow cylinder about the local y axis, radii r_out > r_in >= 0 (r_in = 0 is a
  solid cylinder), half height h.
- ``ellipsoid``: radii (rx, ry, rz).

Each has a rigid pose in its object's frame and a :class:`~.textures.Texture`; its exact
support function gives tight boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .textures import Texture


@dataclass
class Primitive:
    """One analytic solid, posed in its object's frame.

    Attributes:
        kind: ``"box"``, ``"tube"`` or ``"ellipsoid"``.
        rotation: (3, 3) primitive-local -> object frame.
        center: (3,) primitive centre in the object frame, metres.
        params: box (hx, hy, hz) half extents; tube (r_out, r_in, h) with h the half height
            along local y; ellipsoid (rx, ry, rz) radii. Metres.
        texture: its :class:`Texture` (evaluated at primitive-local points).
    """

    kind: str
    rotation: np.ndarray
    center: np.ndarray
    params: np.ndarray
    texture: Texture

    def local_half_extents(self) -> np.ndarray:
        """(3,) half extents of the primitive's local axis-aligned bounding box, metres."""
        p = self.params
        if self.kind == "tube":
            return np.array([p[0], p[2], p[0]])
        return np.asarray(p, dtype=np.float64)

    def extent_in(self, rot: np.ndarray, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact (lo, hi) (3,) of the solid along the axes of a frame.

        The frame maps its coordinates to the object frame by ``x_obj = rot @ x + center``
        (identity for the object frame itself). Uses the exact support function of the
        solid, so the extents are tight.
        """
        r = rot.T @ self.rotation          # primitive local -> query frame
        c = rot.T @ (self.center - center)
        p = self.params
        if self.kind == "box":
            half = np.abs(r) @ np.asarray(p)
        elif self.kind == "tube":
            # rim circles at y = +-h: support along axis e is h |a_e| + r_out sqrt(1 - a_e^2),
            # a = the tube axis (local y) in the query frame.
            a = r[:, 1]
            half = p[2] * np.abs(a) + p[0] * np.sqrt(np.clip(1.0 - a ** 2, 0.0, None))
        elif self.kind == "ellipsoid":
            half = np.sqrt((r ** 2) @ (np.asarray(p) ** 2))
        else:  # pragma: no cover
            raise ValueError(self.kind)
        return c - half, c + half


def box(center, half, tex, rot=None) -> Primitive:
    """A box of half extents ``half`` (3,) at ``center`` (3,), turned by ``rot`` (3, 3)."""
    return Primitive("box", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.asarray(half, float), tex)


def tube(center, r_out, r_in, h, tex, rot=None) -> Primitive:
    """A tube about local y: radii ``r_out`` > ``r_in`` >= 0 (0: solid), half height ``h``."""
    return Primitive("tube", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.array([r_out, r_in, h], float), tex)


def ellipsoid(center, radii, tex, rot=None) -> Primitive:
    """An ellipsoid of radii ``radii`` (3,) at ``center`` (3,), turned by ``rot`` (3, 3)."""
    return Primitive("ellipsoid", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.asarray(radii, float), tex)


def bar(p, q, thick, tex) -> Primitive:
    """A square bar (box) from p to q (object frame, in a plane z = const), ``thick`` m wide."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    u = (q - p) / np.linalg.norm(q - p)
    zax = np.array([0.0, 0.0, 1.0])
    v = np.cross(zax, u)
    rot = np.stack([u, v, zax], axis=1)
    return box((p + q) / 2, [np.linalg.norm(q - p) / 2, thick / 2, thick / 2], tex, rot)
