"""Layout of the hard suite's scenes: which objects, how they lie, what they stand on, and where.

All in the scene frame (+y up, metres, the floor at y = 0), deterministic per random stream:

- 1-6 objects drawn from the class pool *with* replacement (several instances of one class
  are possible), or exactly the classes given.
- Each object upright, or (probability :data:`P_LYING`) lying: a quarter turn about its own x
  or z axis, so that one box axis stays vertical, its box stays tight and its lowest point
  rests on its support.
- Each object on the floor, on a table, or on a box (on the floor, or a small one on a table),
  so objects stand at several heights; bikes and chairs stand on the floor. Sometimes an
  empty table or box stands beside the group (furniture is never annotated).
- No two solids interpenetrate: the floor-standing items (objects, tables, boxes) and the
  items sharing a top are kept apart by the separating axis test on their footprints (the
  horizontal rectangles of their tight boxes) with a clearance, and every item on a top lies
  wholly inside that top's rectangle. Tight boxes contain their solids, so footprints apart
  means solids apart.
- The room's walls are placed after the camera path (:func:`room_around`): near the group
  (0.15-1.2 m) wherever the camera does not pass, at least 0.3 m behind the camera where it
  does, so the camera always stays inside the room and the walls close behind the objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import NerfLocBenchError
from ...geometry.rotations import rot_x, rot_y, rot_z
from .furniture import Furniture, build_box, build_table
from .objects import CATEGORIES, SceneObject, build_object
from .scene import Room, check_category_pool
from .textures import room_textures

#: How many objects a hard scene may hold.
MAX_OBJECTS = 6
#: Probability that an object lies on its side.
P_LYING = 0.3
#: Classes that always stand on the floor (too large for a table or a box).
FLOOR_ONLY = ("bike", "chair")
#: Clearance (m) between footprints on the same surface.
GAP = 0.03


@dataclass
class Placement:
    """How one object stands (what ``synth_info.json`` records per object).

    Attributes:
        pose: ``"upright"`` or ``"lying"``.
        lying_axis: the object axis of the quarter turn (``"x"`` or ``"z"``), ``None`` upright.
        support: ``"floor"``, ``"table"`` or ``"box"``.
        support_index: index of the supporting piece in ``Layout.furniture``; ``None`` floor.
        support_height: height (m) above the floor of the surface it rests on.
        support_base: what the support stands on: ``None`` (floor), ``"floor"`` or ``"table"``.
    """

    pose: str = "upright"
    lying_axis: str | None = None
    support: str = "floor"
    support_index: int | None = None
    support_height: float = 0.0
    support_base: str | None = None

    def to_json(self) -> dict:
        return {"pose": self.pose, "lying_axis": self.lying_axis, "support": self.support,
                "support_index": self.support_index,
                "support_height": round(float(self.support_height), 6),
                "support_base": self.support_base}


@dataclass
class Layout:
    """Objects and furniture posed in the scene frame (the room comes later).

    Attributes:
        objects: the objects drawn (all annotated, or with ``targets`` those of a target
            class; :func:`~.hard.build_hard_scene` splits off the distractors).
        placements: one :class:`Placement` per object.
        furniture: the tables and boxes (supports and empty ones).
        furniture_base: per piece, ``"floor"`` or the index of the table it stands on.
    """

    objects: list[SceneObject]
    placements: list[Placement]
    furniture: list[Furniture]
    furniture_base: list


# ------------------------------------------------------------------ footprints (xz)
@dataclass
class Rect:
    """A horizontal rectangle: ``centre`` (2,) (x, z) m, ``axes`` (2, 2) unit rows (its own x
    and z directions), ``half`` (2,) half sizes along them, m."""

    centre: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def radius_along(self, a: np.ndarray) -> float:
        """Half width (m) of the rectangle's projection on the unit direction ``a`` (2,)."""
        return float(np.sum(self.half * np.abs(self.axes @ a)))


def footprint(solid: SceneObject) -> Rect:
    """The footprint of a posed solid: its tight box seen from above (the box has a vertical
    axis: an upright or a lying object, or furniture)."""
    yaw = rot_y(solid.yaw)
    axes = yaw[:, [0, 2]].T                                # (2, 3) horizontal yaw axes
    half = 0.5 * np.abs(axes @ solid.rotation) @ solid.box_scale
    return Rect(solid.box_center_scene()[[0, 2]], axes[:, [0, 2]], half)


def top_rect(piece: Furniture) -> Rect:
    """The usable top of a posed table or box (its own x and z axes)."""
    yaw = rot_y(piece.yaw)
    centre = piece.to_scene(np.zeros(3))[[0, 2]]
    return Rect(centre, yaw[:, [0, 2]].T[:, [0, 2]], np.asarray(piece.top_half, float))


def separated(a: Rect, b: Rect, gap: float = 0.0) -> bool:
    """Whether two rectangles are at least ``gap`` m apart along one of their four axes."""
    d = b.centre - a.centre
    for ax in (*a.axes, *b.axes):
        if abs(float(d @ ax)) > a.radius_along(ax) + b.radius_along(ax) + gap:
            return True
    return False


def contains(outer: Rect, inner: Rect, margin: float = 0.0) -> bool:
    """Whether ``inner`` lies inside ``outer`` shrunk by ``margin`` m."""
    d = inner.centre - outer.centre
    return all(abs(float(d @ outer.axes[k])) + inner.radius_along(outer.axes[k])
               <= outer.half[k] - margin for k in range(2))


def shift(solid: SceneObject, dx: float, dz: float) -> None:
    """Move a solid horizontally by (dx, dz) m."""
    solid.position = solid.position + np.array([dx, 0.0, dz])


# ------------------------------------------------------------------ placement
def _place_on(rng: np.random.Generator, surface: Rect, top: float, items: list[SceneObject],
              margin: float, tries: int = 300) -> bool:
    """Rest ``items`` (yaws set) at random spots of ``surface`` at height ``top``, wholly inside
    it (``margin`` m from its edges) and :data:`GAP` apart; False (items left anywhere) when
    one does not fit."""
    placed: list[Rect] = []
    for item in items:
        item.rest_on(0.0, 0.0, top)
        rect = footprint(item)
        slack = np.array([surface.half[k] - margin - rect.radius_along(surface.axes[k])
                          for k in range(2)])
        if np.any(slack < 0):
            return False
        for _ in range(tries):
            local = rng.uniform(-slack, slack)
            xz = surface.centre + local @ surface.axes
            cand = Rect(xz, rect.axes, rect.half)
            if all(separated(cand, other, GAP) for other in placed):
                break
        else:
            return False
        item.rest_on(float(xz[0]), float(xz[1]), top)
        placed.append(footprint(item))
    return True


def _place_on_floor(rng: np.random.Generator, items: list[SceneObject]) -> list[Rect]:
    """Rest floor-standing items near the origin, footprints apart (0.05-0.15 m), as a group."""
    placed: list[Rect] = []
    total = sum(footprint(i).radius_along(np.array([1.0, 0.0])) for i in items)
    spread = 0.05 + 0.6 * total if len(items) > 1 else 0.0
    for item in items:
        item.rest_on(0.0, 0.0, 0.0)
        rect = footprint(item)
        gap = rng.uniform(0.05, 0.15)
        for attempt in range(400):
            xz = rng.uniform(-spread, spread, 2) * (1 + attempt / 40)
            cand = Rect(xz, rect.axes, rect.half)
            if all(separated(cand, other, gap) for other in placed):
                break
        else:  # pragma: no cover - the spread grows tenfold: practically unreachable
            raise RuntimeError("could not lay out the floor")
        item.rest_on(float(xz[0]), float(xz[1]), 0.0)
        placed.append(footprint(item))
    return placed


def _box_for(rng: np.random.Generator, obj: SceneObject, height: tuple[float, float]) -> Furniture:
    """A box whose top holds ``obj`` (its yaw and tilt set), turned near the object's yaw."""
    yaw = obj.yaw + rng.uniform(-0.4, 0.4)
    obj.rest_on(0.0, 0.0, 0.0)
    rect = footprint(obj)
    axes = rot_y(yaw)[:, [0, 2]].T[:, [0, 2]]
    need = np.array([rect.radius_along(a) for a in axes]) * 2
    top = np.maximum(need + 2 * rng.uniform(0.02, 0.12, 2), 0.2)
    piece = build_box(rng, (float(top[0]), float(top[1])), height)
    piece.yaw = float(yaw)
    return piece


def _quarter_turn(rng: np.random.Generator) -> tuple[str, np.ndarray]:
    """A random quarter turn about the object's x or z axis (exact integer matrix)."""
    axis = str(rng.choice(["x", "z"]))
    angle = float(rng.choice([-1.0, 1.0])) * np.pi / 2
    r = rot_x(angle) if axis == "x" else rot_z(angle)
    return axis, np.round(r)


def check_targets(targets: Sequence[str], category_pool: Sequence[str] | None = None,
                  min_targets: int = 1, num_objects: int | None = None,
                  categories: Sequence[str] | None = None) -> list[str]:
    """``targets`` (the annotated classes of a hard scene) as a list, checked against the rest.

    Raises ValueError (one line) when ``targets`` is empty or names an unknown class, names a
    class outside ``category_pool`` (default: all nine; objects are drawn from the pool, so
    such a target could never be drawn), when ``min_targets`` is not 1 to
    :data:`MAX_OBJECTS`, or larger than ``num_objects``, or when the forced ``categories``
    hold fewer than ``min_targets`` targets.
    """
    try:
        targets = check_category_pool(targets)
    except ValueError as exc:
        raise ValueError(f"targets: {exc}") from None
    pool = CATEGORIES if category_pool is None else check_category_pool(category_pool)
    outside = sorted(set(targets) - set(pool))
    if outside and categories is None:
        raise ValueError(f"targets {outside} are not in the category pool "
                         f"({', '.join(pool)}): objects are drawn from the pool")
    if not 1 <= int(min_targets) <= MAX_OBJECTS:
        raise ValueError(f"min_targets must be 1 to {MAX_OBJECTS}, got {min_targets}")
    if num_objects is not None and int(min_targets) > int(num_objects):
        raise ValueError(f"min_targets {min_targets} is more than the {num_objects} objects "
                         f"per scene")
    if categories is not None:
        have = sum(c in targets for c in categories)
        if have < int(min_targets):
            raise ValueError(f"the categories given hold {have} target objects, fewer than "
                             f"min_targets {min_targets}")
    return targets


def draw_categories(rng: np.random.Generator, num_objects: int | None,
                    category_pool: Sequence[str] | None, targets: Sequence[str] | None = None,
                    min_targets: int = 1) -> list[str]:
    """1-:data:`MAX_OBJECTS` classes (or ``num_objects``) drawn from the pool with replacement.

    With ``targets`` (the annotated classes; the others become distractors) the count is drawn
    as without them, raised to ``min_targets`` if it falls below, the classes drawn from the
    pool as without them, and then, while fewer than ``min_targets`` of them are targets, the
    first non-target object's class is redrawn uniformly from ``targets`` (from this ``rng``,
    so the scene stays deterministic per seed). ``targets=None`` draws exactly what it always
    drew (the same random numbers).
    """
    pool = CATEGORIES if category_pool is None else check_category_pool(category_pool)
    n = int(rng.integers(1, MAX_OBJECTS + 1)) if num_objects is None else int(num_objects)
    if not 1 <= n <= MAX_OBJECTS:
        raise NerfLocBenchError(f"a hard scene holds 1 to {MAX_OBJECTS} objects, got {n}")
    if targets is None:
        return [str(c) for c in rng.choice(list(pool), size=n, replace=True)]
    targets = check_targets(targets, pool, min_targets, num_objects)
    n = max(n, int(min_targets))
    cats = [str(c) for c in rng.choice(list(pool), size=n, replace=True)]
    for i in range(n):
        if sum(c in targets for c in cats) >= int(min_targets):
            break
        if cats[i] not in targets:
            cats[i] = str(rng.choice(targets))
    return cats


def build_layout(rng: np.random.Generator, num_objects: int | None = None,
                 categories: Sequence[str] | None = None,
                 category_pool: Sequence[str] | None = None,
                 targets: Sequence[str] | None = None, min_targets: int = 1) -> Layout:
    """A random hard-suite layout (see the module docstring), centred on the scene origin.

    Args:
        num_objects: how many objects (default 1-6 at random).
        categories: exactly these classes, repeats allowed (overrides the other two).
        category_pool: draw the classes from these (default: all nine), with replacement.
        targets: the classes that will be annotated (:func:`draw_categories` makes sure that
            at least ``min_targets`` objects are of them); the layout itself treats every
            object alike (distractors are placed, lie and stand on supports as targets do).
            ``None``: the layout is exactly what it always was.
        min_targets: see ``targets`` (1 to :data:`MAX_OBJECTS`).

    Raises:
        NerfLocBenchError: a count outside 1-:data:`MAX_OBJECTS`, or a bad ``targets`` /
            ``min_targets`` (:func:`check_targets`'s reasons).
    """
    if targets is not None:
        try:
            check_targets(targets, category_pool, min_targets, num_objects, categories)
        except ValueError as exc:
            raise NerfLocBenchError(str(exc)) from None
    if categories is None:
        categories = draw_categories(rng, num_objects, category_pool, targets, min_targets)
    else:
        categories = check_category_pool(categories)
        if len(categories) > MAX_OBJECTS:
            raise NerfLocBenchError(f"a hard scene holds 1 to {MAX_OBJECTS} objects, got "
                                    f"{len(categories)}")
    objects = [build_object(c, rng) for c in categories]
    places = [Placement() for _ in objects]
    want = []
    for obj, pl in zip(objects, places):
        if rng.random() < P_LYING:
            pl.pose = "lying"
            pl.lying_axis, obj.tilt = _quarter_turn(rng)
        obj.yaw = float(rng.uniform(-np.pi, np.pi))
        want.append("floor" if obj.category in FLOOR_ONLY
                    else str(rng.choice(["floor", "table", "box"], p=[0.3, 0.4, 0.3])))

    furniture: list[Furniture] = []
    base: list = []
    floor_items: list[SceneObject] = []
    # tables: one for up to three objects, two for more; some objects on a small box on it
    on_table = [i for i, w in enumerate(want) if w == "table"]
    groups = [on_table] if len(on_table) <= 3 else [on_table[::2], on_table[1::2]]
    for group in (g for g in groups if g):
        on_box = [i for i in group if rng.random() < 0.3]
        boxes = {i: _box_for(rng, objects[i], (0.06, 0.25)) for i in on_box}
        items = [boxes.get(i, objects[i]) for i in group]
        area = sum(4 * np.prod(footprint(it).half) for it in items)
        longest = max(2 * footprint(it).half.max() for it in items)
        need = max(np.sqrt(2.5 * area), longest + 0.1)
        for attempt in range(8):
            table = build_table(rng, (need * 1.15 ** attempt, 0.8 * need * 1.15 ** attempt))
            table.yaw = float(rng.uniform(-np.pi, np.pi))
            table.rest_on(0.0, 0.0, 0.0)
            if _place_on(rng, top_rect(table), table.top_height(), items, margin=0.02):
                break
        else:   # pragma: no cover - the table grew 2.7x: practically unreachable
            for i in group:
                want[i] = "floor"
            continue
        ti = len(furniture)
        furniture.append(table)
        base.append("floor")
        floor_items.append(table)
        for i in group:
            if i in boxes:
                bi = len(furniture)
                furniture.append(boxes[i])
                base.append(ti)
                if not _place_on(rng, top_rect(boxes[i]), boxes[i].top_height(), [objects[i]],
                                 margin=0.0):   # pragma: no cover - the box was sized to fit
                    raise RuntimeError("an object does not fit its box")
                places[i].support, places[i].support_index = "box", bi
                places[i].support_base = "table"
            else:
                places[i].support, places[i].support_index = "table", ti
                places[i].support_base = "floor"
    # boxes on the floor, one per object (the object put on it now, carried along below)
    for i, w in enumerate(want):
        if w == "box":
            piece = _box_for(rng, objects[i], (0.12, 0.5))
            piece.rest_on(0.0, 0.0, 0.0)
            if not _place_on(rng, top_rect(piece), piece.top_height(), [objects[i]],
                             margin=0.0):    # pragma: no cover - the box was sized to fit
                raise RuntimeError("an object does not fit its box")
            places[i].support, places[i].support_index = "box", len(furniture)
            places[i].support_base = "floor"
            furniture.append(piece)
            base.append("floor")
            floor_items.append(piece)
    # an empty table or box beside the group, sometimes
    if rng.random() < 0.35:
        extra = (build_table(rng) if rng.random() < 0.4
                 else build_box(rng, tuple(rng.uniform(0.25, 0.6, 2)), (0.15, 0.6)))
        extra.yaw = float(rng.uniform(-np.pi, np.pi))
        furniture.append(extra)
        base.append("floor")
        floor_items.append(extra)
    floor_items += [objects[i] for i, w in enumerate(want) if w == "floor"]
    # what stands on each floor item (directly, or on a box on it) moves with it
    riders: dict[int, list[SceneObject]] = {id(it): [] for it in floor_items}
    for j, b in enumerate(base):
        if b != "floor":
            riders[id(furniture[b])].append(furniture[j])
    for i, pl in enumerate(places):
        if pl.support_index is not None:
            k = pl.support_index
            holder = furniture[k] if base[k] == "floor" else furniture[base[k]]
            riders[id(holder)].append(objects[i])
    starts = {id(it): it.position.copy() for it in floor_items}
    _place_on_floor(rng, sorted(floor_items, key=lambda it: -float(np.prod(footprint(it).half))))
    for it in floor_items:
        d = it.position - starts[id(it)]
        for rider in riders[id(it)]:
            shift(rider, d[0], d[2])
    for i in range(len(objects)):
        places[i].support_height = float(objects[i].box_center_scene()[1]
                                         - objects[i].scene_half_extents()[1])
    # centre the group on the origin
    solids = objects + furniture
    corners = np.vstack([rect_corners(footprint(s)) for s in solids])
    mid = (corners.min(axis=0) + corners.max(axis=0)) / 2
    for s in solids:
        shift(s, -mid[0], -mid[1])
    return Layout(objects, places, furniture, base)


def rect_corners(r: Rect) -> np.ndarray:
    """(4, 2) corners of a rectangle."""
    signs = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], float)
    return r.centre + (signs * r.half) @ r.axes


def room_around(rng: np.random.Generator, solids: Sequence[SceneObject], eyes: np.ndarray
                ) -> Room:
    """A room whose walls stand 0.15-1.2 m from the solids' footprints, pushed back to 0.3 m
    behind the farthest camera positions ``eyes`` (N, 3) (scene frame) on each side, and whose
    ceiling is 2.4-3.0 m high (at least 0.3 m above the cameras and the solids)."""
    corners = np.vstack([rect_corners(footprint(s)) for s in solids])
    lo_items, hi_items = corners.min(axis=0), corners.max(axis=0)
    gaps = rng.uniform(0.15, 1.2, 4)
    lo_xz = np.minimum(lo_items - gaps[:2], eyes[:, [0, 2]].min(axis=0) - 0.3)
    hi_xz = np.maximum(hi_items + gaps[2:], eyes[:, [0, 2]].max(axis=0) + 0.3)
    tops = max(float(s.box_center_scene()[1] + s.scene_half_extents()[1]) for s in solids)
    ceiling = max(rng.uniform(2.4, 3.0), float(eyes[:, 1].max()) + 0.3, tops + 0.3)
    floor, walls, ceil_tex = room_textures(rng)
    return Room(np.array([lo_xz[0], 0.0, lo_xz[1]]), np.array([hi_xz[0], ceiling, hi_xz[1]]),
                floor, walls, ceil_tex)
