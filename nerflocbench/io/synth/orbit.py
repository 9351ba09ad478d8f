"""The hard suite's camera path: a partial orbit of 60-360 degrees at varied heights and distances.

Scene frame (+y up, metres). The camera always looks at the objects (every object drawn:
with ``targets``, the distractors too, so the framing does not point at the targets): its
target is the centre of their boxes' common bounding box (a few cm of hand jitter around
it). Its horizontal distance from the target stays 0.3 m beyond the farthest footprint corner
of any object or piece of furniture (so it never enters a table or a box), varying smoothly
between two radii drawn up to 0.2-1 m farther than that; its height varies smoothly between
two heights drawn in 0.35-1.9 m (at least 0.15 m above the highest top holding an
object, so objects on a table are never seen only from under its top). As in the easy suite:
uneven but monotone speed, hand shake of a few mm, a little roll. The arc is centred on the
target's +x side (the layout's yaws are random, so this fixes no view of the objects), which
leaves the room's -x side free for a near wall when the arc is short enough.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...geometry.cameras import look_at
from .layout import footprint, rect_corners
from .noise import smooth_noise
from .objects import SceneObject


@dataclass
class Orbit:
    """What the path was drawn with (recorded in ``synth_info.json``).

    Attributes:
        arc_deg: the arc swept around the target, degrees (60-360).
        direction: ``"ccw"`` or ``"cw"`` seen from above.
        radius: (lo, hi) horizontal distances of the camera from the target, m.
        height: (lo, hi) camera heights above the floor, m.
        target: (3,) scene-frame point looked at, m.
    """

    arc_deg: float
    direction: str
    radius: tuple[float, float]
    height: tuple[float, float]
    target: np.ndarray

    def to_json(self) -> dict:
        return {"arc_deg": round(self.arc_deg, 4), "direction": self.direction,
                "radius_m": [round(float(v), 4) for v in self.radius],
                "height_m": [round(float(v), 4) for v in self.height]}


def orbit_path(rng: np.random.Generator, objects: Sequence[SceneObject],
               solids: Sequence[SceneObject], support_tops: Sequence[float], n: int
               ) -> tuple[np.ndarray, Orbit]:
    """(n, 4, 4) OpenCV camera -> scene poses and the :class:`Orbit` drawn.

    Args:
        objects: the objects drawn, targets and distractors (the target).
        solids: everything the camera must stay clear of (objects and furniture).
        support_tops: heights (m) of the surfaces the objects rest on (0 = the floor).
    """
    centres = np.array([o.box_center_scene() for o in objects])
    halves = np.array([o.scene_half_extents() for o in objects])
    target = ((centres - halves).min(axis=0) + (centres + halves).max(axis=0)) / 2
    corners = np.vstack([rect_corners(footprint(s)) for s in solids])
    reach = float(np.max(np.hypot(*(corners - target[[0, 2]]).T)))
    r_lo = max(0.7, reach + 0.3)
    r_hi = r_lo + rng.uniform(0.2, 1.0)
    ra, rb = np.sort(rng.uniform(r_lo, r_hi, 2))
    h_lo = max(0.35, max(support_tops) + 0.15)
    h_hi = max(1.9, h_lo + 0.3)
    ha, hb = np.sort(rng.uniform(h_lo, h_hi, 2))
    arc = rng.uniform(60.0, 360.0)
    sign = float(rng.choice([-1.0, 1.0]))
    # the swept arc is centred on the target's +x side (within 20 degrees), so that the room's
    # -x wall can stand near the objects whenever the arc leaves that side free
    theta0 = -sign * np.deg2rad(arc) / 2 + rng.uniform(-0.35, 0.35)
    t = np.linspace(0.0, 1.0, n)
    warp = t + rng.uniform(-0.03, 0.03) * np.sin(2 * np.pi * t)   # uneven but monotone speed
    theta = theta0 + sign * np.deg2rad(arc) * warp
    radius = ra + (rb - ra) * (0.5 + 0.5 * smooth_noise(rng, n))
    height = ha + (hb - ha) * (0.5 + 0.5 * smooth_noise(rng, n))
    eye = np.stack([target[0] + radius * np.cos(theta), height,
                    target[2] + radius * np.sin(theta)], 1)
    eye += 0.004 * np.stack([smooth_noise(rng, n, 4, 8) for _ in range(3)], 1)
    eye += rng.normal(0, 0.0007, size=eye.shape)
    look = target + 0.03 * np.stack([smooth_noise(rng, n, 3, 3) for _ in range(3)], 1)
    look += rng.normal(0, 0.002, size=look.shape)
    roll = np.deg2rad(2.0) * smooth_noise(rng, n, 3, 2) + rng.normal(0, np.deg2rad(0.1), n)
    poses = np.stack([look_at(eye[i], look[i], roll=roll[i]) for i in range(n)])
    # theta's direction: +theta turns x towards z, i.e. clockwise seen from above (+y)
    return poses, Orbit(float(arc), "cw" if sign > 0 else "ccw", (float(ra), float(rb)),
                        (float(ha), float(hb)), target)
