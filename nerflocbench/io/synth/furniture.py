"""Furniture of the hard suite's scenes: tables and boxes that objects stand on (never annotated).

A piece of furniture is a :class:`~.objects.SceneObject` (so the renderer and the layout
treat it like an object: primitives in its own frame, y up, resting on y = 0, its tight box
centred over the origin, posed by a yaw and a translation) whose ``category`` is its kind,
``"table"`` or ``"box"``, plus the rectangle of its flat top that objects may stand on. Only
boxes (exact solids) make furniture, so the tight box of each part is the part itself, which
lets the layout and the tests check that nothing passes through it.

- ``table``: a top slab (0.6-1.4 m x 0.45-0.9 m, 2.5-4.5 cm thick) on four square legs, its top
  surface 0.42-0.8 m above the floor (coffee to dining tables), wooden or painted.
- ``box``: a storage box, crate or plinth, 0.1-0.5 m high, its top sized to hold what stands
  on it, with a slightly wider lid slab; cardboard, painted or printed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .objects import SceneObject
from .primitives import box
from .textures import Texture, object_texture, random_colour

#: The kinds of furniture.
FURNITURE_KINDS = ("table", "box")


@dataclass
class Furniture(SceneObject):
    """A table or a box (``category`` holds the kind); never an annotated object.

    Attributes (besides :class:`SceneObject`'s):
        top_half: (2,) half sizes (m) of the usable top rectangle along the piece's own x and z
            axes, centred over its origin.
        height: height (m) of the top surface above the piece's base.
    """

    top_half: np.ndarray = field(default_factory=lambda: np.zeros(2))
    height: float = 0.0

    @property
    def kind(self) -> str:
        """``"table"`` or ``"box"``."""
        return self.category

    def top_height(self) -> float:
        """Height (m) of the top surface in the scene (the base's height plus ``height``)."""
        return float(self.position[1] + self.height)


def _finish(piece: Furniture) -> Furniture:
    piece.fit_box()
    return piece


def build_table(rng: np.random.Generator, min_top: tuple[float, float] = (0.0, 0.0)) -> Furniture:
    """A random table, its top at least ``min_top`` (2,) m along x and z (half sizes ``top_half``).

    The legs stand inside the top's outline, so the table's footprint is its top.
    """
    u = rng.uniform
    w = max(u(0.6, 1.4), min_top[0])
    d = max(u(0.45, 0.9), min_top[1])
    if d > w:
        w, d = d, w
    h, th = u(0.42, 0.8), u(0.025, 0.045)
    leg = u(0.035, 0.06)
    inset = u(0.02, 0.06)
    style = rng.choice(["wood", "solid"])
    top_tex = object_texture(rng, style)
    leg_tex = top_tex if rng.random() < 0.5 else object_texture(rng, rng.choice(["dark", "wood"]))
    prims = [box([0.0, h - th / 2, 0.0], [w / 2, th / 2, d / 2], top_tex)]
    for sx in (-1, 1):
        for sz in (-1, 1):
            prims.append(box([sx * (w / 2 - inset - leg / 2), (h - th) / 2,
                              sz * (d / 2 - inset - leg / 2)], [leg / 2, (h - th) / 2, leg / 2],
                             leg_tex))
    return _finish(Furniture("table", prims, top_half=np.array([w / 2, d / 2]), height=h))


def build_box(rng: np.random.Generator, top: tuple[float, float],
              height: tuple[float, float] = (0.12, 0.5)) -> Furniture:
    """A random box whose top holds a ``top`` (2,) m rectangle (x, z), ``height`` (lo, hi) m high.

    Its body is the top rectangle; a lid slab 4-10 mm thick overhangs it by a few mm.
    """
    u = rng.uniform
    h = u(*height)
    w, d = float(top[0]), float(top[1])
    lid, over = u(0.004, 0.01), u(0.002, 0.008)
    style = rng.choice(["cardboard", "painted", "print"])
    if style == "cardboard":
        base = random_colour(rng, sat=(0.35, 0.6), val=(0.45, 0.75), hue=u(0.07, 0.11))
        tex = Texture(np.stack([base, base * 0.9]), np.array([u(0.03, 0.08)] * 3), jitter=0.05,
                      speckle_size=0.004, speckle=0.08, salt=int(rng.integers(1, 1 << 30)))
    else:
        tex = object_texture(rng, "solid" if style == "painted" else "print")
    lid_tex = tex if rng.random() < 0.6 else object_texture(rng, "solid")
    prims = [box([0.0, (h - lid) / 2, 0.0], [w / 2, (h - lid) / 2, d / 2], tex),
             box([0.0, h - lid / 2, 0.0], [w / 2 + over, lid / 2, d / 2 + over], lid_tex)]
    return _finish(Furniture("box", prims, top_half=np.array([w / 2, d / 2]), height=h))
