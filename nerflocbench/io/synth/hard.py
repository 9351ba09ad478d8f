"""The hard suite's scene: what it draws, in which order, and the record of it.

:func:`build_hard_scene` draws a :mod:`~.layout` (objects, supports, furniture), then the
:mod:`~.orbit` camera path around it, then the room's walls around both (near the objects where
the camera does not pass), then the :mod:`~.lights`. Three random streams: the scene's (layout,
room), the camera's (path; :mod:`~.capture` then draws the intrinsics from it) and the
lights'. The record (:func:`build_hard_scene`'s third value) is what ``synth_info.json``
holds beyond the easy suite's keys, so results can be reported per scene kind.

Distractors (``targets``): the objects whose class is not a target are still drawn, placed,
rendered and recorded (``distractor: true``) but never annotated, so a method that reports
them scores false positives; every scene holds at least ``min_targets`` target objects.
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
                     category_pool: Sequence[str] | None = None,
                     targets: Sequence[str] | None = None, min_targets: int = 1
                     ) -> tuple[Scene, np.ndarray, dict]:
    """(scene, (num_frames, 4, 4) OpenCV camera -> scene poses, record) of one hard scene.

    ``targets`` (default ``None``: every object is annotated, and the scene and record are
    exactly what they always were): the annotated classes. The objects are drawn as without
    it (at least ``min_targets`` of them targets: :func:`~.layout.draw_categories`); those of
    a target class become ``scene.objects`` (annotated), the others ``scene.distractors``:
    placed, rendered and shaded exactly like targets (so only their class tells them apart)
    but, like furniture, never annotated. The camera frames every object, targets and
    distractors alike (a target-only orbit centre would tell a method where the targets are).

    The record: ``objects`` (per object, in object-id order: ``object_id``, ``category``,
    ``pose`` upright / lying, ``lying_axis``, ``support`` floor / table / box,
    ``support_index`` into ``furniture``, ``support_height`` m, ``support_base``; with
    ``targets`` also ``distractor``: the annotated objects are ids 1..K, in drawing order, as
    in annotation.pbdata, the distractors K+1.., in drawing order, ids that no annotation
    uses; :mod:`~.capture` adds each distractor's world ``box``),
    ``furniture`` (per piece: ``kind``, ``top_height`` m, ``top_size`` m, ``base``: ``floor``
    or the index of the table it stands on, ``holds``: the object ids on it, distractors'
    included), ``room`` (``size_m``, ``ceiling_m``, ``wall_gap_m``: the smallest horizontal
    distance from a solid's footprint to a wall) and ``orbit`` (:meth:`~.orbit.Orbit.to_json`).
    The capture adds ``lights`` (:meth:`~.lights.Lighting.to_json` in the clip's world frame,
    known once the first camera fixes it).
    """
    layout = build_layout(r_scene, num_objects=num_objects, categories=categories,
                          category_pool=category_pool, targets=targets,
                          min_targets=min_targets)
    solids = layout.objects + layout.furniture
    tops = [p.support_height for p in layout.placements]
    poses, orbit = orbit_path(r_cam, layout.objects, solids, tops, num_frames)
    room = room_around(r_scene, solids, poses[:, :3, 3])
    lighting = random_lighting(r_light, orbit.target, num_frames, room.lo, room.hi)
    keep = [targets is None or o.category in targets for o in layout.objects]
    annotated = [o for o, k in zip(layout.objects, keep) if k]
    distractors = [o for o, k in zip(layout.objects, keep) if not k]
    scene = Scene(room, annotated, furniture=layout.furniture, lighting=lighting,
                  distractors=distractors)

    corners = np.vstack([rect_corners(footprint(s)) for s in solids])
    gap = min(float((corners[:, 0] - room.lo[0]).min()), float((room.hi[0] - corners[:, 0]).min()),
              float((corners[:, 1] - room.lo[2]).min()), float((room.hi[2] - corners[:, 1]).min()))
    # object ids: the annotated objects first (1..K, as annotation.pbdata numbers them), then
    # the distractors, each group in drawing order
    order = [i for i, k in enumerate(keep) if k] + [i for i, k in enumerate(keep) if not k]
    ids = {i: n + 1 for n, i in enumerate(order)}
    objects = []
    for i in order:
        o, p = layout.objects[i], layout.placements[i]
        entry = {"object_id": ids[i], "category": o.category}
        if targets is not None:
            entry["distractor"] = not keep[i]
        objects.append({**entry, **p.to_json()})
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

