"""A synthetic scene: a textured room with 1-3 objects on its floor, in the *scene frame*.

The scene frame: +y up, metres, the ground (room floor) at y = 0, the room an axis-aligned
box. :mod:`nerflocbench.io.synth.capture` maps it to an ARKit-like world with a rigid
``scene_to_world`` transform (a yaw plus a translation), which the renderer undoes, so callers
pass world poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .objects import CATEGORIES, SceneObject, build_object
from .primitives import Primitive
from .textures import Texture, room_textures

if TYPE_CHECKING:  # pragma: no cover
    from .lights import Lighting


@dataclass
class Room:
    """The enclosing room: an axis-aligned box [x0, x1] x [0, height] x [z0, z1] (scene frame).

    The floor (y = 0) is the ground plane. Textures: ``floor`` at (x, 0, z), ``walls`` at
    (u, y, 0) with u the horizontal coordinate along the wall, ``ceiling`` at (x, 0, z).
    """

    lo: np.ndarray
    hi: np.ndarray
    floor: Texture
    walls: Texture
    ceiling: Texture


@dataclass
class Scene:
    """A room plus objects, and the rigid map of the scene frame into the world.

    Attributes:
        room: the :class:`Room`.
        objects: the annotated :class:`SceneObject` list (index = object index, id = index + 1).
        scene_to_world: (4, 4) rigid transform scene -> world (ARKit-like world).
        furniture: tables and boxes (:class:`~.furniture.Furniture`, never annotated; the hard
            suite's; empty in the easy suite).
        lighting: the hard suite's :class:`~.lights.Lighting`; ``None``: the easy suite's one
            fixed light.
        distractors: objects of classes outside the hard suite's ``targets``: rendered and
            shaded exactly like ``objects`` but never annotated (empty unless ``targets``).
    """

    room: Room
    objects: list[SceneObject]
    scene_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    furniture: list[SceneObject] = field(default_factory=list)
    lighting: Lighting | None = None
    distractors: list[SceneObject] = field(default_factory=list)

    @property
    def solids(self) -> list[SceneObject]:
        """The objects, then the furniture, then the distractors: what :meth:`flat_primitives`
        indexes (distractors last, so furniture keeps the indices it had without them)."""
        return list(self.objects) + list(self.furniture) + list(self.distractors)

    def solid_kind(self, i: int) -> tuple[str, int]:
        """(``"object"`` / ``"furniture"`` / ``"distractor"``, index in that list) of
        :attr:`solids` entry ``i``."""
        n_obj, n_furn = len(self.objects), len(self.furniture)
        if i < n_obj:
            return "object", i
        if i < n_obj + n_furn:
            return "furniture", i - n_obj
        return "distractor", i - n_obj - n_furn

    def flat_primitives(self) -> list[tuple[int, Primitive, np.ndarray, np.ndarray]]:
        """(solid index, primitive, (3, 3) local -> scene rotation, (3,) scene centre) list.

        The solid index indexes :attr:`solids` (:meth:`solid_kind`): ``i < len(objects)`` is
        object i, then furniture ``i - len(objects)``, then the distractors.
        """
        out = []
        for oi, obj in enumerate(self.solids):
            ro = obj.rotation
            for prim in obj.primitives:
                out.append((oi, prim, ro @ prim.rotation, ro @ prim.center + obj.position))
        return out


def check_category_pool(pool: Sequence[str]) -> list[str]:
    """``pool`` as a list; ValueError when it is empty or names a class not in ``CATEGORIES``."""
    pool = list(pool)
    unknown = sorted(set(pool) - set(CATEGORIES))
    if unknown:
        raise ValueError(f"unknown categories {unknown}; choose from {', '.join(CATEGORIES)}")
    if not pool:
        raise ValueError("the category pool is empty")
    return pool


def build_scene(rng: np.random.Generator, num_objects: int | None = None,
                categories: list[str] | None = None,
                category_pool: Sequence[str] | None = None) -> Scene:
    """A random room with 1-3 non-overlapping objects on its floor (scene frame, floor y = 0).

    Args:
        num_objects: how many objects (default: 1 to 3 at random).
        categories: force these categories (overrides ``num_objects`` and ``category_pool``).
        category_pool: draw the objects' distinct categories from these (default: all nine
            ``CATEGORIES``; the number of objects is capped at the pool's size).

    The objects stand around the scene origin, each with a random yaw; the room's walls are
    3-5 m from the origin. ``scene_to_world`` is left as identity.
    """
    if categories is None:
        pool = CATEGORIES if category_pool is None else check_category_pool(category_pool)
        n = int(rng.integers(1, 4)) if num_objects is None else int(num_objects)
        categories = list(rng.choice(pool, size=min(n, len(pool)), replace=False))
    built = [build_object(str(cat), rng) for cat in categories]
    # objects stand within +-spread of the origin: close together, as in a capture of a group
    spread = 0.05 + 0.6 * sum(o.footprint_radius() for o in built) if len(built) > 1 else 0.0
    objects: list[SceneObject] = []
    for obj in built:
        obj.yaw = float(rng.uniform(-np.pi, np.pi))
        rad = obj.footprint_radius()
        for attempt in range(200):
            xz = rng.uniform(-spread, spread, 2) * (1 + attempt / 50)
            if all(np.hypot(*(xz - other.position[[0, 2]])) > rad + other.footprint_radius() + 0.05
                   for other in objects):
                break
        else:  # pragma: no cover - practically unreachable: put it beside the others
            xz = np.array([max(o.position[0] + o.footprint_radius() for o in objects) + rad + 0.1, 0.0])
        obj.position = np.array([xz[0], 0.0, xz[1]])     # the box centre is above the origin
        objects.append(obj)
    # recentre the group on the origin
    centres = np.array([o.position for o in objects])
    mid = (centres.min(axis=0) + centres.max(axis=0)) / 2
    for o in objects:
        o.position = o.position - np.array([mid[0], 0.0, mid[2]])
    half = rng.uniform(3.0, 5.0, 2)
    off = rng.uniform(-0.5, 0.5, 2)
    lo = np.array([-half[0] + off[0], 0.0, -half[1] + off[1]])
    hi = np.array([half[0] + off[0], rng.uniform(2.6, 3.2), half[1] + off[1]])
    floor, walls, ceiling = room_textures(rng)
    return Scene(Room(lo, hi, floor, walls, ceiling), objects)
