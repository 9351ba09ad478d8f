"""Procedural synthetic captures shaped like Objectron clips, in two suites.

What a scene contains (all deterministic per seed). One module per concept:
:mod:`~.textures` (procedural textures and their random styles), :mod:`~.primitives` (boxes,
tubes, ellipsoids), :mod:`~.raycast` (ray / primitive intersections, normals),
:mod:`~.objects` (the nine categories' models), :mod:`~.scene` (room and object layout),
:mod:`~.render` (ray-cast views, shading), :mod:`~.noise` (smooth random signals) and
:mod:`~.capture` (camera path, feature points, annotations, clip files; the suite switch).
The hard suite adds :mod:`~.layout` (objects lying or on supports, walls), :mod:`~.furniture`
(tables, boxes), :mod:`~.lights` (coloured lights, exposure drift), :mod:`~.orbit` (partial
orbits) and :mod:`~.hard` (their order and record); :mod:`~.info` reads either suite's
``synth_info.json``.

The **hard** suite (``suite="hard"``, ``nerflocbench synth --suite hard``): 1-6 objects drawn
from the nine classes with replacement (several instances of a class possible), upright or
lying (a quarter turn about a horizontal axis of the object, resting on its support), on the
floor, on tables (0.42-0.8 m) or on boxes (on the floor, or small ones on a table), so at
several heights; sometimes an empty table or box beside them; walls 0.15-1.2 m from the group
where the camera does not pass; 2-3 coloured lights (directional or point) and an exposure
gain drifting along the clip; a partial orbit of 60-360 degrees at varied heights
(0.35-1.9 m) and distances, always looking at the objects. The up direction still comes from
the capture (the floor's plane anchor), never from the boxes, which follow the objects (a
lying object's box y axis is horizontal). Furniture and walls are never annotated.
With ``targets`` (``--targets``) only objects of those classes are annotated; the others are
*distractors*, drawn, placed and rendered exactly alike but never annotated (so a method that
reports them scores false positives), recorded in ``synth_info.json`` with ``distractor:
true``; every clip holds at least ``min_targets`` (default 1) target objects.

The **easy** suite (the default, the demo's; its output is frozen):

- A room: an axis-aligned box whose walls stand 3-5 m from the objects and whose ceiling is
  2.6-3.2 m high. Its floor is the ground plane, textured as tiles, wooden planks or carpet
  (cells with per-cell colour, grout lines, fine speckle, sinusoids); the walls as bricks or
  panels; the ceiling as pale tiles. Most of each frame is floor and walls, as in a real capture.
- 1 to 3 objects of distinct Objectron categories, resting on the floor, not overlapping, each
  with a random yaw and typical metric sizes: cereal_box (a printed box), book (covers, spine and
  a page block), laptop (base, keyboard, a lid opened 95-125 degrees, screen), cup (hollow
  cylinder with a handle, filled), bottle (body, label, shoulder, neck, cap), camera (body,
  lens, viewfinder, button), shoe (sole, two ellipsoids, collar), chair (seat, 4 legs, a tilted
  back), bike (two wheels with spokes and hubs, six frame bars, stem, handlebar, seat post,
  saddle). Random procedural textures and colours per part.
- Ground-truth boxes tight around each object's solids (exact support functions), rotation =
  the object's yaw about world +y, Objectron object frame (y up).
- An AR-like camera: a smooth partial orbit of 90-220 degrees around the objects at a
  horizontal radius of 0.8-2 m (nearer for small objects, further for large ones), 12-45
  degrees above the objects, 0.5-1.5 m above the floor, looking at (near) the objects' centre,
  with hand-shake jitter (mm) and a little roll; 30 fps; portrait intrinsics fx ~ fy =
  1.0-1.1 x width (phone-like) and a principal point a few pixels off centre. Objects can
  occlude each other in some frames, as in real captures.
- World frame like ARKit: +y up, origin at the first camera, -z the first camera's heading.
- Raw feature points like ARKit's: per frame a few hundred points on textured pixels, tracked
  with stable ids across frames while visible, each with a fixed ~5 mm error; one plane anchor
  on the ground.
- Frames ray-cast with 2 x 2 supersampling, Lambertian shading with a fixed light, soft
  contact shadows under the objects (view independent).
"""

from __future__ import annotations

from .capture import (FPS, GENERATOR_VERSION, SUITES, SyntheticCapture,
                      build_synthetic_capture, generate_clips, make_synthetic_capture,
                      make_synthetic_clip)
from .info import read_synth_info
from .layout import MAX_OBJECTS as HARD_MAX_OBJECTS
from .layout import check_targets
from .objects import CATEGORIES
from .scene import check_category_pool

__all__ = ["make_synthetic_clip", "make_synthetic_capture", "build_synthetic_capture",
           "generate_clips", "SyntheticCapture", "CATEGORIES", "GENERATOR_VERSION", "FPS",
           "check_category_pool", "SUITES", "HARD_MAX_OBJECTS", "read_synth_info",
           "check_targets"]
