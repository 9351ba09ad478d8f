"""Procedural scenes for the synthetic captures: analytic primitives, textures and a ray caster.

Everything here lives in the *scene frame*: +y up, metres, the ground (room floor) at y = 0,
the room an axis-aligned box. :mod:`nerflocbench.io.synth` maps the scene frame to an
ARKit-like world with a rigid ``scene_to_world`` transform (a yaw plus a translation), which
the renderer undoes, so callers pass world poses.

Primitives (each with a rigid pose in its object's frame, the object with a yaw about +y and
a translation in the scene):

- ``box``: half extents (hx, hy, hz).
- ``tube``: a hollow cylinder about the local y axis, radii r_out > r_in >= 0 (r_in = 0 is a
  solid cylinder), half height h.
- ``ellipsoid``: radii (rx, ry, rz).

Textures are procedural functions of the primitive-local 3D hit point (so they are
multi-view consistent): cells (tiles, bricks, planks, printed blocks) with a palette, grout
lines, fine speckle and a few sinusoids. Shading is Lambertian with one fixed directional
light plus ambient (view independent), with soft blob shadows of the objects on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

# A fixed table of uniform random values, indexed by an integer hash of a lattice cell.
_TABLE_BITS = 16
_TABLE = np.random.default_rng(20240601).random(1 << _TABLE_BITS).astype(np.float32)
_TABLE2 = np.random.default_rng(20240602).random(1 << _TABLE_BITS).astype(np.float32)
_MASK = (1 << _TABLE_BITS) - 1

#: Direction *towards* the light, scene frame (unit).
LIGHT_DIR = np.array([0.35, 1.0, 0.25]) / np.linalg.norm([0.35, 1.0, 0.25])
AMBIENT = 0.5
DIFFUSE = 0.5


def _cell_hash(ix: np.ndarray | None, iy: np.ndarray | None, iz: np.ndarray | None,
               salt: int) -> np.ndarray:
    """Table index (uint32 array) per integer lattice cell (uint32 arrays, ``None`` = 0)."""
    h = None
    for arr, mult in ((ix, 73856093), (iy, 19349663), (iz, 83492791)):
        if arr is None:
            continue
        term = arr * np.uint32(mult)
        h = term if h is None else h ^ term
    h = h ^ np.uint32((salt * 2654435761) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0x5BD1E995)
    h ^= h >> np.uint32(15)
    return h & np.uint32(_MASK)


def _cell_random(ix, iy, iz, salt: int) -> np.ndarray:
    """Uniform [0, 1) float32 per integer lattice cell (see :func:`_cell_hash`)."""
    return np.take(_TABLE, _cell_hash(ix, iy, iz, salt))


def _ifloor(x: np.ndarray) -> np.ndarray:
    """floor(x) as uint32 (two's complement wrap for negatives; a hash input)."""
    return np.floor(x).astype(np.int32).view(np.uint32)


# ----------------------------------------------------------------------------- textures
@dataclass
class Texture:
    """A procedural 3D texture: albedo in [0, 1] from local points, metres.

    Attributes:
        palette: (K, 3) RGB colours in [0, 1]; each cell takes one.
        cell: (3,) cell sizes along local x, y, z, metres (``inf`` = one cell along that axis).
        row_shift: brick offset: the cells along the other horizontal axis shift by
            ``row_shift`` cells per row of the axis ``row_axis`` (0.5 for bricks, 0 for tiles).
        row_axis: the axis whose cell index shifts the rows.
        grout_axes: (3,) bools, axes whose cell boundaries draw dark lines.
        grout_width: line half-width, metres; ``grout_dark``: darkening factor of the lines.
        jitter: per-cell brightness variation (fraction).
        speckle_size: fine speckle cell size, metres; ``speckle``: its brightness amplitude.
        waves: (M, 4) rows (dx, dy, dz, amplitude): adds amplitude * sin(2 pi p.d + phase) to
            the brightness; |d| is the spatial frequency, cycles per metre.
        phases: (M,) radians.
        salt: hash salt, so two textures with the same parameters still differ.
    """

    palette: np.ndarray
    cell: np.ndarray
    row_shift: float = 0.0
    row_axis: int = 1
    grout_axes: tuple[bool, bool, bool] = (False, False, False)
    grout_width: float = 0.0
    grout_dark: float = 0.0
    jitter: float = 0.1
    speckle_size: float = 0.01
    speckle: float = 0.1
    waves: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    salt: int = 0

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Albedo (N, 3) float32 in [0, 1] at local points ``p`` (N, 3), metres."""
        p = np.asarray(p, dtype=np.float32)
        r, g, b = self.planes(p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy())
        return np.clip(np.stack([r, g, b], axis=1), 0.0, 1.0)

    def planes(self, x: np.ndarray | None, y: np.ndarray | None, z: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Albedo as three (N,) float32 planes (R, G, B) at local points given as (N,) planes.

        A ``None`` plane means that coordinate is 0 everywhere (a floor or a wall). Values may
        slightly exceed [0, 1] (the renderer clips the final image).
        """
        pc = (x, y, z)
        n = len(next(c for c in pc if c is not None))
        cell = np.asarray(self.cell, dtype=np.float64)
        q: list[np.ndarray | None] = [None, None, None]
        for a in range(3):
            if np.isfinite(cell[a]) and pc[a] is not None:
                q[a] = pc[a] * np.float32(1.0 / cell[a])
        if self.row_shift and q[self.row_axis] is not None:
            ax = 0 if self.row_axis != 0 else 2
            if q[ax] is not None:
                q[ax] = q[ax] + np.float32(self.row_shift) * np.floor(q[self.row_axis])
        idx = [None if qa is None else _ifloor(qa) for qa in q]
        if all(i is None for i in idx):
            r = np.zeros(n, np.float32)
            r2 = np.full(n, 0.5, np.float32)
        else:
            hsh = _cell_hash(*idx, self.salt)
            r = np.take(_TABLE, hsh)
            r2 = np.take(_TABLE2, hsh)
        k = len(self.palette)
        pal = np.asarray(self.palette, dtype=np.float32)
        which = np.minimum((r * np.float32(k)).astype(np.int32), k - 1)
        bright = np.float32(1.0 - self.jitter) + np.float32(2.0 * self.jitter) * r2
        if self.speckle:
            inv = np.float32(1.0 / self.speckle_size)
            sp = _cell_random(*(None if c is None else _ifloor(c * inv) for c in pc), self.salt + 13)
            bright += np.float32(2.0 * self.speckle) * sp - np.float32(self.speckle)
        for (dx, dy, dz, amp), ph in zip(self.waves, self.phases):
            arg = None
            for c, dc in zip(pc, (dx, dy, dz)):
                if c is not None and dc:
                    term = c * np.float32(2 * np.pi * dc)
                    arg = term if arg is None else arg + term
            if arg is not None:
                bright += np.float32(amp) * np.sin(arg + np.float32(ph))
        if self.grout_width > 0 and any(self.grout_axes):
            line = None
            for a in range(3):
                if self.grout_axes[a] and q[a] is not None:
                    f = (q[a] - np.floor(q[a])) * np.float32(cell[a])
                    m = (f < self.grout_width) | (f > cell[a] - self.grout_width)
                    line = m if line is None else (line | m)
            if line is not None:
                bright[line] *= np.float32(1.0 - self.grout_dark)
        out = []
        for c in range(3):
            out.append(np.take(pal[:, c], which) * bright if k > 1 else bright * pal[0, c])
        return out[0], out[1], out[2]


def random_colour(rng: np.random.Generator, sat: tuple[float, float] = (0.3, 0.9),
                  val: tuple[float, float] = (0.35, 0.95), hue: float | None = None) -> np.ndarray:
    """One RGB colour (3,) in [0, 1] from a random (or given, [0, 1)) hue and saturation/value ranges."""
    h = rng.random() if hue is None else hue
    s = rng.uniform(*sat)
    v = rng.uniform(*val)
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def random_palette(rng: np.random.Generator, n: int, **kw) -> np.ndarray:
    """(n, 3) random colours around one random base hue (plus an accent)."""
    base = rng.random()
    cols = [random_colour(rng, hue=(base + rng.normal(0, 0.06)) % 1.0, **kw) for _ in range(n - 1)]
    cols.append(random_colour(rng, hue=(base + 0.5) % 1.0, **kw))
    return np.stack(cols)


def random_waves(rng: np.random.Generator, m: int, freq: tuple[float, float],
                 amp: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(m, 4) random sinusoid rows (direction * frequency [cycles/m], amplitude) and (m,) phases."""
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d *= rng.uniform(*freq, size=(m, 1))
    a = rng.uniform(*amp, size=(m, 1))
    return np.concatenate([d, a], axis=1), rng.uniform(0, 2 * np.pi, size=m)


# --------------------------------------------------------------------------- primitives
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


def rot_y(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +y."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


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
    """

    category: str
    primitives: list[Primitive]
    yaw: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))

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
        """(3, 3) object -> scene rotation."""
        return rot_y(self.yaw)

    def to_scene(self, pts: np.ndarray) -> np.ndarray:
        """Object-frame points (..., 3) -> scene frame (..., 3)."""
        return pts @ self.rotation.T + self.position

    def footprint_radius(self) -> float:
        """Radius (m) of the vertical cylinder about the box centre that holds the box."""
        return float(0.5 * np.hypot(self.box_scale[0], self.box_scale[2]))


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
        objects: the :class:`SceneObject` list (index = object index, id = index + 1).
        scene_to_world: (4, 4) rigid transform scene -> world (ARKit-like world).
    """

    room: Room
    objects: list[SceneObject]
    scene_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))

    def flat_primitives(self) -> list[tuple[int, Primitive, np.ndarray, np.ndarray]]:
        """(object index, primitive, (3, 3) local -> scene rotation, (3,) scene centre) list."""
        out = []
        for oi, obj in enumerate(self.objects):
            ro = obj.rotation
            for prim in obj.primitives:
                out.append((oi, prim, ro @ prim.rotation, ro @ prim.center + obj.position))
        return out


# ----------------------------------------------------------------------- intersections
_BIG = np.float32(1e30)
_EPS = np.float32(1e-6)


def _safe_inv(d: np.ndarray) -> np.ndarray:
    """1 / d with |d| floored at 1e-12 (sign kept), float32."""
    return np.float32(1.0) / np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)


def _intersect_box(o, dx, dy, dz, half) -> np.ndarray:
    """Entry parameter t (N,) of rays o + t d with a box at the origin (local); _BIG on miss.

    ``o`` (3,) float32, ``dx, dy, dz`` (N,) float32 direction planes, ``half`` (3,) half extents.
    """
    tn = tf = None
    for oc, dc, hc in zip(o, (dx, dy, dz), half):
        inv = _safe_inv(dc)
        t1 = (np.float32(-hc - oc)) * inv
        t2 = (np.float32(hc - oc)) * inv
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        tn = lo if tn is None else np.maximum(tn, lo)
        tf = hi if tf is None else np.minimum(tf, hi)
    return np.where((tf >= tn) & (tn > _EPS), tn, _BIG)


def _intersect_tube(o, dx, dy, dz, r_out: float, r_in: float, h: float) -> np.ndarray:
    """First entry t (N,) of rays with a hollow cylinder about local y; _BIG on miss."""
    ox, oy, oz = (np.float32(v) for v in o)
    a = dx * dx + dz * dz
    b = np.float32(2.0) * (ox * dx + oz * dz)
    c_xz = ox * ox + oz * oz
    best = np.full(len(dx), _BIG, dtype=np.float32)
    inv2a = np.float32(0.5) / np.maximum(a, np.float32(1e-20))
    for r in ((r_out, r_in) if r_in > 0 else (r_out,)):
        disc = b * b - np.float32(4.0) * a * np.float32(c_xz - r * r)
        ok = disc >= 0
        sq = np.sqrt(np.maximum(disc, 0))
        for t in ((-b - sq) * inv2a, (sq - b) * inv2a):
            y = oy + t * dy
            valid = ok & (t > _EPS) & (np.abs(y) <= np.float32(h)) & (t < best)
            best = np.where(valid, t, best)
    inv_dy = _safe_inv(dy)
    for ycap in (-h, h):
        t = (np.float32(ycap) - oy) * inv_dy
        x = ox + t * dx
        z = oz + t * dz
        rho = x * x + z * z
        valid = (t > _EPS) & (rho <= np.float32(r_out * r_out)) & (t < best)
        if r_in > 0:
            valid &= rho >= np.float32(r_in * r_in)
        best = np.where(valid, t, best)
    return best


def _intersect_ellipsoid(o, dx, dy, dz, radii) -> np.ndarray:
    """Entry t (N,) of rays with an axis-aligned ellipsoid at the origin; _BIG on miss."""
    inv_r = [np.float32(1.0 / r) for r in radii]
    os_ = [np.float32(oc * ir) for oc, ir in zip(o, inv_r)]
    sx, sy, sz = dx * inv_r[0], dy * inv_r[1], dz * inv_r[2]
    a = sx * sx + sy * sy + sz * sz
    b = np.float32(2.0) * (sx * os_[0] + sy * os_[1] + sz * os_[2])
    c = np.float32(os_[0] ** 2 + os_[1] ** 2 + os_[2] ** 2 - 1.0)
    disc = b * b - np.float32(4.0) * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) * (np.float32(0.5) / a)
    return np.where((disc >= 0) & (t > _EPS), t, _BIG)


def _normals(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Outward unit normals (N, 3), primitive-local, at local surface points ``p`` (N, 3)."""
    par = np.asarray(prim.params, dtype=np.float32)
    if prim.kind == "box":
        rel = np.abs(p) / par
        ax = rel.argmax(axis=1)
        n = np.zeros_like(p)
        n[np.arange(len(p)), ax] = np.sign(p[np.arange(len(p)), ax])
        return n
    if prim.kind == "ellipsoid":
        n = p / (par * par)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    r_out, r_in, h = (float(v) for v in par)
    rho = np.sqrt(p[:, 0] ** 2 + p[:, 2] ** 2)
    d_cap = h - np.abs(p[:, 1])
    d_out = np.abs(rho - r_out)
    d_in = np.abs(rho - r_in) if r_in > 0 else np.full_like(rho, np.inf)
    cap = (d_cap <= d_out) & (d_cap <= d_in)
    inner = ~cap & (d_in < d_out)
    radial = np.stack([p[:, 0], np.zeros_like(rho), p[:, 2]], axis=1) / np.maximum(rho, 1e-9)[:, None]
    n = np.where(inner[:, None], -radial, radial)
    n[cap] = 0.0
    n[cap, 1] = np.sign(p[cap, 1])
    return n


def intersect_local(prim: Primitive, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Entry t (N,) of rays o + t d (o (3,), d (N, 3), primitive-local); 1e30 on miss."""
    d = np.asarray(d, dtype=np.float32)
    return _intersect_planes(prim, np.asarray(o, np.float32), d[:, 0].copy(), d[:, 1].copy(),
                             d[:, 2].copy())


def _intersect_planes(prim: Primitive, o, dx, dy, dz) -> np.ndarray:
    par = [float(v) for v in prim.params]
    if prim.kind == "box":
        return _intersect_box(o, dx, dy, dz, par)
    if prim.kind == "tube":
        return _intersect_tube(o, dx, dy, dz, par[0], par[1], par[2])
    if prim.kind == "ellipsoid":
        return _intersect_ellipsoid(o, dx, dy, dz, par)
    raise ValueError(prim.kind)  # pragma: no cover


# ----------------------------------------------------------------------------- render
@dataclass
class RenderResult:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8 RGB, the frame (box-filtered from the supersampled render).
        depth: (Hs, Ws) float32, camera z-depth (metres) of the supersampled rays.
        primitive: (Hs, Ws) int32, index into ``scene.flat_primitives()`` hit, -1 = room.
        object_index: (Hs, Ws) int32, index of the object hit, -1 = room.
        supersample: the integer supersampling factor s (Hs = s H, Ws = s W); with s = 1 every
            ray goes through a pixel centre; ray (row i, col j) passes through the continuous
            pixel point ((j + 0.5) / s, (i + 0.5) / s).
        cam_to_world: (4, 4) the OpenCV camera -> world pose rendered.
        k_super: (3, 3) intrinsics of the supersampled ray grid (pixels of the Hs x Ws grid).
    """

    rgb: np.ndarray
    depth: np.ndarray
    primitive: np.ndarray
    object_index: np.ndarray
    supersample: int
    cam_to_world: np.ndarray
    k_super: np.ndarray

    def world_points(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(M, 3) float64 world hit points (metres) of supersampled rays (rows, cols) (M,)."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        k = self.k_super
        z = self.depth[rows, cols].astype(np.float64)
        pc = np.stack([(cols + 0.5 - k[0, 2]) / k[0, 0] * z, (rows + 0.5 - k[1, 2]) / k[1, 1] * z,
                       z], axis=-1)
        return pc @ self.cam_to_world[:3, :3].T + self.cam_to_world[:3, 3]

    @property
    def points_world(self) -> np.ndarray:
        """(Hs, Ws, 3) float64 world hit points of every supersampled ray, metres."""
        hs, ws = self.depth.shape
        r, c = np.divmod(np.arange(hs * ws), ws)
        return self.world_points(r, c).reshape(hs, ws, 3)


def _project_rect(corners: np.ndarray, w2c: np.ndarray, k: np.ndarray, ws: int, hs: int
                  ) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (r0, r1, c0, c1) of the supersampled image that holds points (M, 3).

    Returns ``None`` when every point is behind the camera or the rectangle misses the image;
    the whole image when only some points are behind.
    """
    pc = corners @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    if np.all(z <= 1e-3):
        return None
    if np.any(z <= 1e-3):
        return 0, hs, 0, ws
    u = k[0, 0] * pc[:, 0] / z + k[0, 2]
    v = k[1, 1] * pc[:, 1] / z + k[1, 2]
    c0, c1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 1
    r0, r1 = int(np.floor(v.min())) - 1, int(np.ceil(v.max())) + 1
    c0, c1, r0, r1 = max(c0, 0), min(c1, ws), max(r0, 0), min(r1, hs)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def render_view(scene: Scene, k: np.ndarray, cam_to_world: np.ndarray, width: int, height: int,
                supersample: int = 2) -> RenderResult:
    """Ray-cast one pinhole view of ``scene``.

    Args:
        k: (3, 3) intrinsics, pixels of the ``width`` x ``height`` image (OpenCV, pixel centres
            at +0.5).
        cam_to_world: (4, 4) OpenCV camera -> world (the scene's world, metres).
        supersample: integer s >= 1: s x s rays per pixel on a regular sub-grid, box filtered.

    Returns:
        a :class:`RenderResult`.
    """
    s = int(supersample)
    ws, hs = width * s, height * s
    n = ws * hs
    ks = np.asarray(k, dtype=np.float64).copy()
    ks[:2] *= s
    s2w = np.asarray(scene.scene_to_world, dtype=np.float64)
    c2w = invert_rigid(s2w) @ np.asarray(cam_to_world, dtype=np.float64)
    rot = c2w[:3, :3]
    o = c2w[:3, 3]
    w2c = invert_rigid(c2w)
    xs = ((np.arange(ws) + 0.5 - ks[0, 2]) / ks[0, 0]).astype(np.float32)
    ys = ((np.arange(hs) + 0.5 - ks[1, 2]) / ks[1, 1]).astype(np.float32)
    # world (scene) direction planes, (hs, ws) each, unit camera z
    dirs = [(xs[None, :] * np.float32(rot[a, 0]) + (ys[:, None] * np.float32(rot[a, 1])
             + np.float32(rot[a, 2]))).ravel() for a in range(3)]

    # --- room: exit point of the inside of its box
    room = scene.room
    t_axis = []
    for a in range(3):
        da = dirs[a]
        bound = np.where(da > 0, np.float32(room.hi[a] - o[a]), np.float32(room.lo[a] - o[a]))
        with np.errstate(divide="ignore"):
            t_axis.append(np.where(da != 0, bound / da, np.float32(np.inf)))
    t_buf = np.minimum(np.minimum(t_axis[0], t_axis[1]), t_axis[2])
    prim_buf = np.full(n, -1, dtype=np.int32)
    t2 = t_buf.reshape(hs, ws)
    p2 = prim_buf.reshape(hs, ws)
    d2 = [d.reshape(hs, ws) for d in dirs]

    flat = scene.flat_primitives()
    obj_rects = []
    for obj in scene.objects:
        corners = _box_corners(obj.box_center, obj.box_scale)
        obj_rects.append(_project_rect(obj.to_scene(corners), w2c, ks, ws, hs))
    for pi, (oi, prim, r_p, c_p) in enumerate(flat):
        if obj_rects[oi] is None:
            continue
        half = prim.local_half_extents()
        rect = _project_rect(_box_corners(np.zeros(3), 2 * half) @ r_p.T + c_p, w2c, ks, ws, hs)
        if rect is None:
            continue
        r0, r1, c0, c1 = rect
        o_l = (r_p.T @ (o - c_p)).astype(np.float32)
        sub = [d[r0:r1, c0:c1].ravel() for d in d2]
        # local direction = R_p^T d
        dl = [sub[0] * np.float32(r_p[0, a]) + sub[1] * np.float32(r_p[1, a])
              + sub[2] * np.float32(r_p[2, a]) for a in range(3)]
        t = _intersect_planes(prim, o_l, *dl).reshape(r1 - r0, c1 - c0)
        sub_t = t2[r0:r1, c0:c1]
        closer = t < sub_t
        sub_t[closer] = t[closer]
        p2[r0:r1, c0:c1][closer] = pi

    light = LIGHT_DIR.astype(np.float32)
    planes = [np.empty(n, dtype=np.float32) for _ in range(3)]

    # --- room shading (floor = ground plane, walls, ceiling)
    is_room = prim_buf < 0
    ty_min = (t_axis[1] <= t_axis[0]) & (t_axis[1] <= t_axis[2])
    up = dirs[1] > 0
    floor_idx = np.nonzero(is_room & ty_min & ~up)[0]
    ceil_idx = np.nonzero(is_room & ty_min & up)[0]
    wall_idx = np.nonzero(is_room & ~ty_min)[0]

    def hit(idx, a):
        return np.float32(o[a]) + np.take(t_buf, idx) * np.take(dirs[a], idx)

    if len(floor_idx):
        fx, fz = hit(floor_idx, 0), hit(floor_idx, 2)
        alb = room.floor.planes(fx, None, fz)
        shade = np.full(len(fx), np.float32(AMBIENT + DIFFUSE * light[1]), np.float32)
        for obj in scene.objects:
            c = obj.to_scene(obj.box_center)
            rad = max(obj.footprint_radius(), 0.05)
            dd = (fx - np.float32(c[0])) ** 2 + (fz - np.float32(c[2])) ** 2
            shade *= np.float32(1.0) - np.float32(0.45) * np.exp(dd * np.float32(-1.0 / (0.8 * rad * rad)))
        for c in range(3):
            planes[c][floor_idx] = alb[c] * shade
    if len(ceil_idx):
        cx_, cz_ = hit(ceil_idx, 0), hit(ceil_idx, 2)
        alb = room.ceiling.planes(cx_, None, cz_)
        for c in range(3):
            planes[c][ceil_idx] = alb[c] * np.float32(AMBIENT * 0.9)
    if len(wall_idx):
        wx, wy, wz = hit(wall_idx, 0), hit(wall_idx, 1), hit(wall_idx, 2)
        on_x = np.take(t_axis[0], wall_idx) <= np.take(t_axis[2], wall_idx)       # hit a wall normal to x
        sx = np.sign(np.take(dirs[0], wall_idx))
        sz = np.sign(np.take(dirs[2], wall_idx))
        # horizontal coordinate along the wall, offset per wall so each wall differs
        u = np.where(on_x, wz + np.float32(17.3) * sx, wx + np.float32(31.7) * sz)
        alb = room.walls.planes(u, wy, None)
        n_dot = np.where(on_x, -sx * light[0], -sz * light[2])
        lam = np.float32(AMBIENT) + np.float32(DIFFUSE) * np.maximum(n_dot, np.float32(0.0))
        for c in range(3):
            planes[c][wall_idx] = alb[c] * lam

    # --- objects
    obj_buf = np.full(n, -1, dtype=np.int32)
    hit_idx = np.nonzero(~is_room)[0]
    if len(hit_idx):
        hp = prim_buf[hit_idx]
        order = np.argsort(hp, kind="stable")
        hit_idx, hp = hit_idx[order], hp[order]
        starts = np.searchsorted(hp, np.arange(len(flat) + 1))
        for pi, (oi, prim, r_p, c_p) in enumerate(flat):
            sel = hit_idx[starts[pi]:starts[pi + 1]]
            if not len(sel):
                continue
            obj_buf[sel] = oi
            p_s = np.stack([hit(sel, a) for a in range(3)], axis=1)
            p_l = (p_s - c_p.astype(np.float32)) @ r_p.astype(np.float32)
            n_s = _normals(prim, p_l) @ r_p.T.astype(np.float32)
            lam = np.float32(AMBIENT) + np.float32(DIFFUSE) * np.maximum(n_s @ light, 0.0)
            alb = prim.texture.planes(p_l[:, 0].copy(), p_l[:, 1].copy(), p_l[:, 2].copy())
            for c in range(3):
                planes[c][sel] = alb[c] * lam

    chans = []
    for pl in planes:
        pl = pl.reshape(hs, ws)
        if s > 1:
            pl = cv2.resize(pl, (width, height), interpolation=cv2.INTER_AREA)
        chans.append(pl)
    img = np.stack(chans, axis=-1) * np.float32(255.0)
    rgb = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return RenderResult(rgb=rgb, depth=t2, primitive=p2, object_index=obj_buf.reshape(hs, ws),
                        supersample=s, cam_to_world=np.asarray(cam_to_world, dtype=np.float64),
                        k_super=ks)


def invert_rigid(m: np.ndarray) -> np.ndarray:
    """Inverse (4, 4) of a rigid transform (4, 4)."""
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def _box_corners(center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box (centre (3,), full extents (3,)), Objectron order."""
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=np.float64)
    return center + (signs - 0.5) * scale


# ------------------------------------------------------------------------ objects
#: The nine Objectron categories.
CATEGORIES = ("bike", "book", "bottle", "camera", "cereal_box", "chair", "cup", "laptop", "shoe")


def _tex(rng: np.random.Generator, kind: str, palette: np.ndarray | None = None) -> Texture:
    """A random object texture of a style: ``print``, ``solid``, ``stripes``, ``wood``, ``dark``."""
    salt = int(rng.integers(1, 1 << 30))
    if kind == "print":
        pal = random_palette(rng, int(rng.integers(3, 6))) if palette is None else palette
        waves, ph = random_waves(rng, 2, (8, 30), (0.04, 0.1))
        c = rng.uniform(0.015, 0.05)
        return Texture(pal, np.array([c, c * rng.uniform(0.5, 2), c]), jitter=0.15,
                       speckle_size=0.004, speckle=0.06, waves=waves, phases=ph, salt=salt)
    if kind == "stripes":
        pal = random_palette(rng, 3) if palette is None else palette
        waves, ph = random_waves(rng, 1, (10, 30), (0.03, 0.08))
        return Texture(pal, np.array([np.inf, rng.uniform(0.008, 0.03), np.inf]), jitter=0.1,
                       speckle_size=0.003, speckle=0.08, waves=waves, phases=ph, salt=salt)
    if kind == "wood":
        base = random_colour(rng, sat=(0.4, 0.7), val=(0.35, 0.7), hue=rng.uniform(0.05, 0.11))
        pal = np.stack([base, base * 0.85, base * 1.1])
        waves = np.array([[rng.uniform(30, 60), 0, 0, 0.12], [0, 0, rng.uniform(5, 15), 0.06]])
        return Texture(pal, np.array([np.inf, np.inf, rng.uniform(0.04, 0.1)]), jitter=0.08,
                       speckle_size=0.003, speckle=0.07, waves=waves,
                       phases=rng.uniform(0, 6.28, 2), salt=salt)
    if kind == "dark":
        v = rng.uniform(0.08, 0.25)
        pal = np.array([[v, v, v * 1.05], [v * 1.2, v * 1.2, v * 1.2]])
        waves, ph = random_waves(rng, 2, (10, 40), (0.05, 0.12))
        return Texture(pal, np.full(3, rng.uniform(0.01, 0.03)), jitter=0.2,
                       speckle_size=0.003, speckle=0.15, waves=waves, phases=ph, salt=salt)
    # solid
    pal = (np.stack([random_colour(rng)] * 2) * np.array([[1.0], [0.92]])
           if palette is None else palette)
    waves, ph = random_waves(rng, 2, (5, 25), (0.03, 0.08))
    return Texture(pal, np.full(3, rng.uniform(0.02, 0.06)), jitter=0.06, speckle_size=0.004,
                   speckle=0.08, waves=waves, phases=ph, salt=salt)


def _box(center, half, tex, rot=None) -> Primitive:
    return Primitive("box", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.asarray(half, float), tex)


def _tube(center, r_out, r_in, h, tex, rot=None) -> Primitive:
    return Primitive("tube", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.array([r_out, r_in, h], float), tex)


def _ellipsoid(center, radii, tex, rot=None) -> Primitive:
    return Primitive("ellipsoid", np.eye(3) if rot is None else np.asarray(rot, float),
                     np.asarray(center, float), np.asarray(radii, float), tex)


def _bar(p, q, thick, tex) -> Primitive:
    """A square bar (box) from p to q (object frame, in a plane z = const), ``thick`` m wide."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    u = (q - p) / np.linalg.norm(q - p)
    zax = np.array([0.0, 0.0, 1.0])
    v = np.cross(zax, u)
    rot = np.stack([u, v, zax], axis=1)
    return _box((p + q) / 2, [np.linalg.norm(q - p) / 2, thick / 2, thick / 2], tex, rot)


def build_object(category: str, rng: np.random.Generator) -> SceneObject:
    """A random instance of ``category`` with typical metric sizes, resting on y = 0, y up.

    The object frame: y up, origin below the tight box centre on the ground; the long
    horizontal dimension mostly along x. The tight box (``box_center``, ``box_scale``) is set.
    """
    u = rng.uniform
    prims: list[Primitive] = []
    if category == "cereal_box":
        w, h, d = u(0.19, 0.30), u(0.25, 0.36), u(0.05, 0.09)
        prims.append(_box([0, h / 2, 0], [w / 2, h / 2, d / 2], _tex(rng, "print")))
    elif category == "book":
        w, d, th = u(0.13, 0.22), u(0.18, 0.28), u(0.015, 0.06)
        c = u(0.002, 0.004)
        cover = _tex(rng, "print")
        pages = Texture(np.array([[0.93, 0.9, 0.82], [0.88, 0.85, 0.78]]),
                        np.array([np.inf, 0.0012, np.inf]), jitter=0.05, speckle_size=0.002,
                        speckle=0.04, salt=int(rng.integers(1, 1 << 30)))
        prims += [_box([0, c / 2, 0], [w / 2, c / 2, d / 2], cover),
                  _box([0, th - c / 2, 0], [w / 2, c / 2, d / 2], cover),
                  _box([-w / 2 + c / 2, th / 2, 0], [c / 2, th / 2 - c, d / 2], cover),
                  _box([c / 2, th / 2, 0], [w / 2 - c / 2 - 0.002, th / 2 - c, d / 2 - 0.002],
                       pages)]
    elif category == "laptop":
        w, d = u(0.30, 0.38), u(0.21, 0.26)
        tb, tl = u(0.014, 0.02), u(0.005, 0.009)
        shell = _tex(rng, rng.choice(["solid", "dark"]))
        prims.append(_box([0, tb / 2, 0], [w / 2, tb / 2, d / 2], shell))
        # keyboard as a dark inset slab on top of the base
        prims.append(_box([0, tb + 0.001, 0.02], [w / 2 - 0.02, 0.001, d / 4], _tex(rng, "dark")))
        open_angle = np.deg2rad(u(95, 125))          # between base and lid
        tilt = np.pi / 2 - open_angle                 # lid leans back (away from +z) when > 90
        rot = rot_x(tilt)                             # lid local y = along its length
        hinge = np.array([0.0, tb, -d / 2])
        center = hinge + rot @ np.array([0.0, d / 2, -tl / 2])
        prims.append(_box(center, [w / 2, d / 2, tl / 2], shell, rot))
        screen = _tex(rng, "print")
        prims.append(_box(hinge + rot @ np.array([0.0, d / 2, 0.0005]),
                          [w / 2 - 0.015, d / 2 - 0.015, 0.0005], screen, rot))
    elif category == "cup":
        r, h = u(0.035, 0.05), u(0.08, 0.12)
        wall = u(0.003, 0.005)
        body = _tex(rng, rng.choice(["solid", "print", "stripes"]))
        prims.append(_tube([0, h / 2, 0], r, r - wall, h / 2, body))
        fill = u(0.4, 0.85) * h
        prims.append(_tube([0, fill / 2, 0], r - wall, 0.0, fill / 2,
                           _tex(rng, rng.choice(["dark", "solid"]))))
        hr = u(0.022, 0.03)
        prims.append(_tube([r + hr * 0.45, h * 0.55, 0], hr, hr - 0.007, 0.005, body, rot_x(np.pi / 2)))
    elif category == "bottle":
        r, hb = u(0.03, 0.045), u(0.14, 0.22)
        rn, hn = u(0.011, 0.016), u(0.04, 0.07)
        glass = _tex(rng, rng.choice(["solid", "stripes"]))
        prims.append(_tube([0, hb / 2, 0], r, 0.0, hb / 2, glass))
        label = _tex(rng, "print")
        prims.append(_tube([0, hb * 0.45, 0], r + 0.0008, 0.0, hb * 0.22, label))
        sh = r * u(0.6, 0.9)
        prims.append(_ellipsoid([0, hb, 0], [r, sh, r], glass))
        prims.append(_tube([0, hb + sh * 0.8 + hn / 2, 0], rn, 0.0, hn / 2, glass))
        prims.append(_tube([0, hb + sh * 0.8 + hn + 0.008, 0], rn + 0.002, 0.0, 0.009,
                           _tex(rng, "solid")))
    elif category == "camera":
        w, h, d = u(0.11, 0.14), u(0.07, 0.09), u(0.035, 0.055)
        body = _tex(rng, "dark")
        prims.append(_box([0, h / 2, 0], [w / 2, h / 2, d / 2], body))
        rl, ll = u(0.025, 0.034), u(0.03, 0.06)
        lx = u(-0.01, 0.01)
        prims.append(_tube([lx, h / 2, d / 2 + ll / 2], rl, 0.0, ll / 2, _tex(rng, "dark"),
                           rot_x(np.pi / 2)))
        prims.append(_tube([lx, h / 2, d / 2 + ll + 0.0015], rl * 0.75, 0.0, 0.0015,
                           _tex(rng, "print"), rot_x(np.pi / 2)))
        prims.append(_box([0, h + 0.012, 0], [0.025, 0.012, d / 2 * 0.8], body))
        prims.append(_box([w / 2 - 0.025, h + 0.004, 0], [0.012, 0.004, 0.012], _tex(rng, "solid")))
    elif category == "shoe":
        length, width = u(0.25, 0.31), u(0.09, 0.115)
        sole_h = u(0.02, 0.03)
        sole = _tex(rng, rng.choice(["solid", "dark"]))
        upper = _tex(rng, rng.choice(["solid", "print", "stripes"]))
        prims.append(_box([0, sole_h / 2, 0], [length / 2, sole_h / 2, width / 2], sole))
        hh = u(0.05, 0.07)
        prims.append(_ellipsoid([-0.15 * length, sole_h, 0], [0.33 * length, hh, 0.46 * width], upper))
        prims.append(_ellipsoid([0.22 * length, sole_h, 0], [0.27 * length, hh * 0.55, 0.44 * width], upper))
        prims.append(_box([-0.38 * length, sole_h + hh * 0.6, 0], [0.04, hh * 0.45, 0.4 * width],
                          upper, rot_z(u(0.1, 0.3))))
    elif category == "chair":
        sw, sd = u(0.40, 0.50), u(0.40, 0.50)
        sh, st = u(0.42, 0.48), u(0.03, 0.05)
        lt = u(0.03, 0.045)
        bh = u(0.35, 0.5)
        wood = _tex(rng, rng.choice(["wood", "solid"]))
        seat = _tex(rng, rng.choice(["wood", "print", "solid"]))
        prims.append(_box([0, sh - st / 2, 0], [sw / 2, st / 2, sd / 2], seat))
        for sx in (-1, 1):
            for sz in (-1, 1):
                prims.append(_box([sx * (sw / 2 - lt / 2), (sh - st) / 2, sz * (sd / 2 - lt / 2)],
                                  [lt / 2, (sh - st) / 2, lt / 2], wood))
        tilt = np.deg2rad(u(3, 12))
        rot = rot_x(-tilt)                     # back leans towards -z
        base = np.array([0.0, sh, -sd / 2 + lt / 2])
        prims.append(_box(base + rot @ np.array([0, bh / 2, 0]), [sw / 2, bh / 2, lt / 2],
                          seat if rng.random() < 0.5 else wood, rot))
    elif category == "bike":
        wb = u(1.0, 1.12)                      # wheel base
        r = u(0.32, 0.36)
        tire_w = u(0.012, 0.02)
        tire = _tex(rng, "dark")
        frame = _tex(rng, "solid")
        metal = Texture(np.array([[0.7, 0.7, 0.72], [0.6, 0.6, 0.62]]), np.full(3, 0.01),
                        jitter=0.1, speckle_size=0.003, speckle=0.05,
                        salt=int(rng.integers(1, 1 << 30)))
        rear = np.array([-wb / 2, r, 0.0])
        front = np.array([wb / 2, r, 0.0])
        for c in (rear, front):
            prims.append(_tube(c, r, r - 0.035, tire_w, tire, rot_x(np.pi / 2)))
            prims.append(_tube(c, 0.025, 0.0, 0.03, metal, rot_x(np.pi / 2)))
            for a in rng.uniform(0, np.pi, 1) + np.arange(3) * np.pi / 3:
                prims.append(_box(c, [r - 0.03, 0.0025, 0.0025], metal, rot_z(a)))
        bb = np.array([u(-0.05, 0.05), r * u(0.8, 0.95), 0.0])
        seat_top = np.array([bb[0] - u(0.12, 0.18), bb[1] + u(0.5, 0.58), 0.0])
        head = np.array([wb / 2 - u(0.14, 0.2), bb[1] + u(0.48, 0.56), 0.0])
        th = u(0.025, 0.04)
        for p, q in ((bb, seat_top), (bb, head), (seat_top, head), (bb, rear),
                     (seat_top + (rear - seat_top) * 0.02, rear), (head, front)):
            prims.append(_bar(p, q, th, frame))
        stem = head + np.array([-0.02, 0.1, 0.0])
        prims.append(_bar(head, stem, 0.025, metal))
        bar_w = u(0.48, 0.6)
        prims.append(_box(stem, [0.012, 0.012, bar_w / 2], metal))
        post = seat_top + np.array([-0.02, 0.08, 0.0])
        prims.append(_bar(seat_top, post, 0.022, metal))
        prims.append(_ellipsoid(post + np.array([0.02, 0.02, 0.0]), [0.13, 0.025, 0.07],
                                _tex(rng, "dark")))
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


def _room_textures(rng: np.random.Generator) -> tuple[Texture, Texture, Texture]:
    """Random (floor, walls, ceiling) textures with plenty of detail."""
    salt = lambda: int(rng.integers(1, 1 << 30))  # noqa: E731
    style = rng.choice(["tiles", "planks", "carpet"])
    if style == "tiles":
        t = rng.uniform(0.25, 0.6)
        floor = Texture(random_palette(rng, 3, sat=(0.05, 0.4), val=(0.45, 0.9)),
                        np.array([t, np.inf, t]), grout_axes=(True, False, True),
                        grout_width=0.006, grout_dark=0.55, jitter=0.12, speckle_size=0.02,
                        speckle=0.12, waves=random_waves(rng, 3, (2, 9), (0.04, 0.1))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    elif style == "planks":
        base = random_colour(rng, sat=(0.35, 0.7), val=(0.4, 0.75), hue=rng.uniform(0.05, 0.11))
        pw = rng.uniform(0.1, 0.2)
        floor = Texture(np.stack([base, base * 0.82, base * 1.12, base * 0.93]),
                        np.array([rng.uniform(0.8, 1.6), np.inf, pw]), row_shift=0.37, row_axis=2,
                        grout_axes=(True, False, True), grout_width=0.003, grout_dark=0.5,
                        jitter=0.1, speckle_size=0.015, speckle=0.1,
                        waves=np.array([[0, 0, rng.uniform(25, 45), 0.08],
                                        [rng.uniform(1, 3), 0, 0, 0.06]]),
                        phases=rng.uniform(0, 6.28, 2), salt=salt())
    else:
        c = rng.uniform(0.06, 0.15)
        floor = Texture(random_palette(rng, 4, sat=(0.15, 0.45), val=(0.4, 0.7)),
                        np.array([c, np.inf, c]), jitter=0.15, speckle_size=0.012, speckle=0.15,
                        waves=random_waves(rng, 3, (3, 12), (0.05, 0.12))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    wall_style = rng.choice(["bricks", "panels"])
    if wall_style == "bricks":
        bw, bh = rng.uniform(0.2, 0.3), rng.uniform(0.06, 0.1)
        walls = Texture(random_palette(rng, 4, sat=(0.2, 0.6), val=(0.35, 0.8)),
                        np.array([bw, bh, np.inf]), row_shift=0.5, row_axis=1,
                        grout_axes=(True, True, False), grout_width=0.008, grout_dark=0.45,
                        jitter=0.15, speckle_size=0.02, speckle=0.12, salt=salt())
    else:
        walls = Texture(random_palette(rng, 5, sat=(0.1, 0.6), val=(0.4, 0.9)),
                        np.array([rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), np.inf]),
                        grout_axes=(True, True, False), grout_width=0.01, grout_dark=0.35,
                        jitter=0.15, speckle_size=0.025, speckle=0.1,
                        waves=random_waves(rng, 3, (2, 8), (0.05, 0.1))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    ceiling = Texture(np.array([[0.85, 0.85, 0.82], [0.8, 0.8, 0.78]]), np.array([0.6, np.inf, 0.6]),
                      grout_axes=(True, False, True), grout_width=0.01, grout_dark=0.3,
                      jitter=0.05, speckle_size=0.03, speckle=0.06, salt=salt())
    return floor, walls, ceiling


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
    floor, walls, ceiling = _room_textures(rng)
    return Scene(Room(lo, hi, floor, walls, ceiling), objects)
