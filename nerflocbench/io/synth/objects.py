"""Object models of the nine Objectron categories, built from primitives with typical metric sizes.

An object lives in its own frame (y up, resting on y = 0, its tight box centred over the
origin) and is posed in the scene by a yaw about +y and a translation; a lying object (the hard
suite) is first turned by a quarter turn about a horizontal axis of its own frame (``tilt``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...geometry.conventions import OBJECTRON_CLASSES
from ...geometry.rotations import rot_x, rot_y, rot_z
from .primitives import Primitive, bar, box, ellipsoid, tube
from .textures import Texture, object_texture

#: The nine Objectron categories (:data:`nerflocbench.geometry.conventions.OBJECTRON_CLASSES`).
CATEGORIES = OBJECTRON_CLASSES


@dataclass
class SceneObject:
    """An object: primitives in its frame (y up), posed in the scene by a yaw and a translation.

    Attributes:
        category: one of the nine Objectron classes.
        primitives: its solids, in the object frame.
        yaw: rotation about scene +y, radians.
        position: (3,) object-frame origin in the scene, metres.
        box_center: (3,) tight box centre in the object frame, metres.
        box_scale: (3,) tight box full extents along the object axes, metres.
        tilt: ``None`` (upright) or a (3, 3) rotation of the object frame applied before the
            yaw: a quarter turn about the object's x or z axis for a lying object, so that its
            box stays tight and one box axis stays vertical.
    """

    category: str
    primitives: list[Primitive]
    yaw: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt: np.ndarray | None = None

    def fit_box(self) -> None:
        """Set ``box_center``/``box_scale`` to the tight box of the primitives (object frame)."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for prim in self.primitives:
            a, b = prim.extent_in(np.eye(3), np.zeros(3))
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        self.box_center = (lo + hi) / 2
        self.box_scale = hi - lo

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) object -> scene rotation: ``rot_y(yaw)``, times ``tilt`` when lying."""
        r = rot_y(self.yaw)
        return r if self.tilt is None else r @ self.tilt

    def to_scene(self, pts: np.ndarray) -> np.ndarray:
        """Object-frame points (..., 3) -> scene frame (..., 3)."""
        return pts @ self.rotation.T + self.position

    def footprint_radius(self) -> float:
        """Radius (m) of the vertical cylinder about the box centre that holds the box."""
        s = self.box_scale if self.tilt is None else np.abs(self.tilt) @ self.box_scale
        return float(0.5 * np.hypot(s[0], s[2]))

    def scene_half_extents(self) -> np.ndarray:
        """(3,) half extents (m) of the posed box along scene x, y, z (its support function)."""
        return 0.5 * np.abs(self.rotation) @ self.box_scale

    def box_center_scene(self) -> np.ndarray:
        """(3,) the tight box centre in the scene, metres."""
        return self.to_scene(self.box_center)

    def rest_on(self, x: float, z: float, top: float) -> None:
        """Move the object so that its box centre is above scene (x, z) and its box bottom
        (= its lowest point: the box is tight) lies at height ``top`` (m): it rests there."""
        half = self.scene_half_extents()
        want = np.array([x, top + half[1], z])
        self.position = want - self.rotation @ self.box_center


def build_object(category: str, rng: np.random.Generator) -> SceneObject:
    """A random instance of ``category`` with typical metric sizes, resting on y = 0, y up.

    The object frame: y up, origin below the tight box centre on the ground; the long
    horizontal dimension mostly along x. The tight box (``box_center``, ``box_scale``) is set.
    """
    u = rng.uniform
    prims: list[Primitive] = []
    if category == "cereal_box":
        w, h, d = u(0.19, 0.30), u(0.25, 0.36), u(0.05, 0.09)
        prims.append(box([0, h / 2, 0], [w / 2, h / 2, d / 2], object_texture(rng, "print")))
    elif category == "book":
        w, d, th = u(0.13, 0.22), u(0.18, 0.28), u(0.015, 0.06)
        c = u(0.002, 0.004)
        cover = object_texture(rng, "print")
        pages = Texture(np.array([[0.93, 0.9, 0.82], [0.88, 0.85, 0.78]]),
                        np.array([np.inf, 0.0012, np.inf]), jitter=0.05, speckle_size=0.002,
                        speckle=0.04, salt=int(rng.integers(1, 1 << 30)))
        prims += [box([0, c / 2, 0], [w / 2, c / 2, d / 2], cover),
                  box([0, th - c / 2, 0], [w / 2, c / 2, d / 2], cover),
                  box([-w / 2 + c / 2, th / 2, 0], [c / 2, th / 2 - c, d / 2], cover),
                  box([c / 2, th / 2, 0], [w / 2 - c / 2 - 0.002, th / 2 - c, d / 2 - 0.002],
                       pages)]
    elif category == "laptop":
        w, d = u(0.30, 0.38), u(0.21, 0.26)
        tb, tl = u(0.014, 0.02), u(0.005, 0.009)
        shell = object_texture(rng, rng.choice(["solid", "dark"]))
        prims.append(box([0, tb / 2, 0], [w / 2, tb / 2, d / 2], shell))
        # keyboard as a dark inset slab on top of the base
        prims.append(box([0, tb + 0.001, 0.02], [w / 2 - 0.02, 0.001, d / 4], object_texture(rng, "dark")))
        open_angle = np.deg2rad(u(95, 125))          # between base and lid
        tilt = np.pi / 2 - open_angle                 # lid leans back (away from +z) when > 90
        rot = rot_x(tilt)                             # lid local y = along its length
        hinge = np.array([0.0, tb, -d / 2])
        center = hinge + rot @ np.array([0.0, d / 2, -tl / 2])
        prims.append(box(center, [w / 2, d / 2, tl / 2], shell, rot))
        screen = object_texture(rng, "print")
        prims.append(box(hinge + rot @ np.array([0.0, d / 2, 0.0005]),
                          [w / 2 - 0.015, d / 2 - 0.015, 0.0005], screen, rot))
    elif category == "cup":
        r, h = u(0.035, 0.05), u(0.08, 0.12)
        wall = u(0.003, 0.005)
        body = object_texture(rng, rng.choice(["solid", "print", "stripes"]))
        prims.append(tube([0, h / 2, 0], r, r - wall, h / 2, body))
        fill = u(0.4, 0.85) * h
        prims.append(tube([0, fill / 2, 0], r - wall, 0.0, fill / 2,
                           object_texture(rng, rng.choice(["dark", "solid"]))))
        hr = u(0.022, 0.03)
        prims.append(tube([r + hr * 0.45, h * 0.55, 0], hr, hr - 0.007, 0.005, body, rot_x(np.pi / 2)))
    elif category == "bottle":
        r, hb = u(0.03, 0.045), u(0.14, 0.22)
        rn, hn = u(0.011, 0.016), u(0.04, 0.07)
        glass = object_texture(rng, rng.choice(["solid", "stripes"]))
        prims.append(tube([0, hb / 2, 0], r, 0.0, hb / 2, glass))
        label = object_texture(rng, "print")
        prims.append(tube([0, hb * 0.45, 0], r + 0.0008, 0.0, hb * 0.22, label))
        sh = r * u(0.6, 0.9)
        prims.append(ellipsoid([0, hb, 0], [r, sh, r], glass))
        prims.append(tube([0, hb + sh * 0.8 + hn / 2, 0], rn, 0.0, hn / 2, glass))
        prims.append(tube([0, hb + sh * 0.8 + hn + 0.008, 0], rn + 0.002, 0.0, 0.009,
                           object_texture(rng, "solid")))
    elif category == "camera":
        w, h, d = u(0.11, 0.14), u(0.07, 0.09), u(0.035, 0.055)
        body = object_texture(rng, "dark")
        prims.append(box([0, h / 2, 0], [w / 2, h / 2, d / 2], body))
        rl, ll = u(0.025, 0.034), u(0.03, 0.06)
        lx = u(-0.01, 0.01)
        prims.append(tube([lx, h / 2, d / 2 + ll / 2], rl, 0.0, ll / 2, object_texture(rng, "dark"),
                           rot_x(np.pi / 2)))
        prims.append(tube([lx, h / 2, d / 2 + ll + 0.0015], rl * 0.75, 0.0, 0.0015,
                           object_texture(rng, "print"), rot_x(np.pi / 2)))
        prims.append(box([0, h + 0.012, 0], [0.025, 0.012, d / 2 * 0.8], body))
        prims.append(box([w / 2 - 0.025, h + 0.004, 0], [0.012, 0.004, 0.012], object_texture(rng, "solid")))
    elif category == "shoe":
        length, width = u(0.25, 0.31), u(0.09, 0.115)
        sole_h = u(0.02, 0.03)
        sole = object_texture(rng, rng.choice(["solid", "dark"]))
        upper = object_texture(rng, rng.choice(["solid", "print", "stripes"]))
        prims.append(box([0, sole_h / 2, 0], [length / 2, sole_h / 2, width / 2], sole))
        hh = u(0.05, 0.07)
        prims.append(ellipsoid([-0.15 * length, sole_h, 0], [0.33 * length, hh, 0.46 * width], upper))
        prims.append(ellipsoid([0.22 * length, sole_h, 0], [0.27 * length, hh * 0.55, 0.44 * width], upper))
        prims.append(box([-0.38 * length, sole_h + hh * 0.6, 0], [0.04, hh * 0.45, 0.4 * width],
                          upper, rot_z(u(0.1, 0.3))))
    elif category == "chair":
        sw, sd = u(0.40, 0.50), u(0.40, 0.50)
        sh, st = u(0.42, 0.48), u(0.03, 0.05)
        lt = u(0.03, 0.045)
        bh = u(0.35, 0.5)
        wood = object_texture(rng, rng.choice(["wood", "solid"]))
        seat = object_texture(rng, rng.choice(["wood", "print", "solid"]))
        prims.append(box([0, sh - st / 2, 0], [sw / 2, st / 2, sd / 2], seat))
        for sx in (-1, 1):
            for sz in (-1, 1):
                prims.append(box([sx * (sw / 2 - lt / 2), (sh - st) / 2, sz * (sd / 2 - lt / 2)],
                                  [lt / 2, (sh - st) / 2, lt / 2], wood))
        tilt = np.deg2rad(u(3, 12))
        rot = rot_x(-tilt)                     # back leans towards -z
        base = np.array([0.0, sh, -sd / 2 + lt / 2])
        prims.append(box(base + rot @ np.array([0, bh / 2, 0]), [sw / 2, bh / 2, lt / 2],
                          seat if rng.random() < 0.5 else wood, rot))
    elif category == "bike":
        wb = u(1.0, 1.12)                      # wheel base
        r = u(0.32, 0.36)
        tire_w = u(0.012, 0.02)
        tire = object_texture(rng, "dark")
        frame = object_texture(rng, "solid")
        metal = Texture(np.array([[0.7, 0.7, 0.72], [0.6, 0.6, 0.62]]), np.full(3, 0.01),
                        jitter=0.1, speckle_size=0.003, speckle=0.05,
                        salt=int(rng.integers(1, 1 << 30)))
        rear = np.array([-wb / 2, r, 0.0])
        front = np.array([wb / 2, r, 0.0])
        for c in (rear, front):
            prims.append(tube(c, r, r - 0.035, tire_w, tire, rot_x(np.pi / 2)))
            prims.append(tube(c, 0.025, 0.0, 0.03, metal, rot_x(np.pi / 2)))
            for a in rng.uniform(0, np.pi, 1) + np.arange(3) * np.pi / 3:
                prims.append(box(c, [r - 0.03, 0.0025, 0.0025], metal, rot_z(a)))
        bb = np.array([u(-0.05, 0.05), r * u(0.8, 0.95), 0.0])
        seat_top = np.array([bb[0] - u(0.12, 0.18), bb[1] + u(0.5, 0.58), 0.0])
        head = np.array([wb / 2 - u(0.14, 0.2), bb[1] + u(0.48, 0.56), 0.0])
        th = u(0.025, 0.04)
        for p, q in ((bb, seat_top), (bb, head), (seat_top, head), (bb, rear),
                     (seat_top + (rear - seat_top) * 0.02, rear), (head, front)):
            prims.append(bar(p, q, th, frame))
        stem = head + np.array([-0.02, 0.1, 0.0])
        prims.append(bar(head, stem, 0.025, metal))
        bar_w = u(0.48, 0.6)
        prims.append(box(stem, [0.012, 0.012, bar_w / 2], metal))
        post = seat_top + np.array([-0.02, 0.08, 0.0])
        prims.append(bar(seat_top, post, 0.022, metal))
        prims.append(ellipsoid(post + np.array([0.02, 0.02, 0.0]), [0.13, 0.025, 0.07],
                                object_texture(rng, "dark")))
    else:
        raise ValueError(f"unknown category {category!r}")
    obj = SceneObject(category, prims)
    obj.fit_box()
    # rest on the ground: lowest point at y = 0, and centre the box over the origin
    shift = np.array([-obj.box_center[0], -(obj.box_center[1] - obj.box_scale[1] / 2),
                      -obj.box_center[2]])
    for prim in prims:
        prim.center = prim.center + shift
    obj.fit_box()
    return obj
