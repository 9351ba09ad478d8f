"""The hard suite's scene: what it draws, in which order, and the record of it.

:func:`build_hard_scene` draws a :mod:`~.layout` (objects, supports, furniture), then the
:mod:`~.orbit` camera path around it, then the room's walls around both (near the objects where
the camera does not pass), then the :mod:`~.lights`. Three random streams: the scene's (layout,
room), the camera's (path; :mod:`~.capture` then draws the intrinsics from it) and the
lights'. The record (:func:`build_hard_scene`'s third value) is what ``synth_info.json``
holds beyond the easy suite's keys, so results can be reported per scene kind.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .layout import build_layout, footprint, rect_corners, room_around
from .lights import random_lighting
from .orbit import orbit_path
from .scene import Scene


def build_hard_scene(r_scene: np.random.Generator, r_cam: np.random.Generator,
                     r_light: np.random.Generator, num_frames: int,
                     num_objects: int | None = None, categories: Sequence[str] | None = None,
                     category_pool: Sequence[str] | None = None
                     ) -> tuple[Scene, np.ndarray, dict]:
    """(scene, (num_frames, 4, 4) OpenCV camera -> scene poses, record) of one hard scene.

    The record: ``objects`` (per annotated object, in object-id order: ``object_id``,
    ``category``, ``pose`` upright / lying, ``lying_axis``, ``support`` floor / table / box,
    ``support_index`` into ``furniture``, ``support_height`` m, ``support_base``),
    ``furniture`` (per piece: ``kind``, ``top_height`` m, ``top_size`` m, ``base``: ``floor``
    or the index of the table it stands on, ``holds``: the object ids on it), ``room``
    (``size_m``, ``ceiling_m``, ``wall_gap_m``: the smallest horizontal distance from a solid's
    footprint to a wall) and ``orbit`` (:meth:`~.orbit.Orbit.to_json`). The capture adds
    ``lights`` (:meth:`~.lights.Lighting.to_json` in the clip's world frame, known once the
    first camera fixes it).
    """
    layout = build_layout(r_scene, num_objects=num_objects, categories=categories,
                          category_pool=category_pool)
    solids = layout.objects + layout.furniture
    tops = [p.support_height for p in layout.placements]
    poses, orbit = orbit_path(r_cam, layout.objects, solids, tops, num_frames)
    room = room_around(r_scene, solids, poses[:, :3, 3])
    lighting = random_lighting(r_light, orbit.target, num_frames, room.lo, room.hi)
    scene = Scene(room, layout.objects, furniture=layout.furniture, lighting=lighting)

    corners = np.vstack([rect_corners(footprint(s)) for s in solids])
    gap = min(float((corners[:, 0] - room.lo[0]).min()), float((room.hi[0] - corners[:, 0]).min()),
              float((corners[:, 1] - room.lo[2]).min()), float((room.hi[2] - corners[:, 1]).min()))
    objects = [{"object_id": i + 1, "category": o.category, **p.to_json()}
               for i, (o, p) in enumerate(zip(layout.objects, layout.placements))]
    furniture = []
    for j, piece in enumerate(layout.furniture):
        furniture.append({"kind": piece.kind, "top_height": round(piece.top_height(), 6),
                          "top_size": [round(2 * float(v), 6) for v in piece.top_half],
                          "base": layout.furniture_base[j],
                          "holds": [o["object_id"] for o in objects if o["support_index"] == j]})
    record = {"objects": objects, "furniture": furniture,
              "room": {"size_m": [round(float(v), 4) for v in room.hi - room.lo],
                       "ceiling_m": round(float(room.hi[1]), 4), "wall_gap_m": round(gap, 4)},
              "orbit": orbit.to_json()}
    return scene, poses, record
