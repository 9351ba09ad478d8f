"""Rendering a synthetic scene: one pinhole view ray-cast with supersampling and simple shading.

Shading is Lambertian (view independent): in the easy suite one fixed directional light plus
ambient, with soft blob shadows of the objects on the floor; in the hard suite the scene's
:class:`~.lights.Lighting` (coloured lights, an exposure gain per frame), with soft contact
shadows under every object and piece of furniture on whatever it stands on. Distractors (the
hard suite's objects outside ``targets``) are rendered and shaded exactly as objects; only
``object_index`` tells them apart. The supersampled image is box filtered.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ...geometry.boxes import UNIT_BOX_KEYPOINTS
from ...geometry.cameras import invert_pose
from .raycast import intersect_planes, surface_normals
from .scene import Scene

#: Direction *towards* the light, scene frame (unit).
LIGHT_DIR = np.array([0.35, 1.0, 0.25]) / np.linalg.norm([0.35, 1.0, 0.25])
AMBIENT = 0.5
DIFFUSE = 0.5
#: ``RenderResult.object_index`` of distractor 0; distractor d is ``DISTRACTOR_CODE - d``
#: (furniture j is ``-2 - j``, far above: a scene holds a handful of pieces).
DISTRACTOR_CODE = -1000


@dataclass
class RenderResult:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8 RGB, the frame (box-filtered from the supersampled render).
        depth: (Hs, Ws) float32, camera z-depth (metres) of the supersampled rays.
        primitive: (Hs, Ws) int32, index into ``scene.flat_primitives()`` hit, -1 = room.
        object_index: (Hs, Ws) int32, index of the (annotated) object hit, -1 = room,
            ``-2 - j`` for furniture piece j and ``DISTRACTOR_CODE - d`` (-1000 - d) for
            distractor d (so ``< 0``: not an annotated object); see the ``*_mask`` properties.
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

    @property
    def object_mask(self) -> np.ndarray:
        """(Hs, Ws) bool: rays that hit an annotated object."""
        return self.object_index >= 0

    @property
    def distractor_mask(self) -> np.ndarray:
        """(Hs, Ws) bool: rays that hit a distractor (rendered, never annotated)."""
        return self.object_index <= DISTRACTOR_CODE

    @property
    def furniture_mask(self) -> np.ndarray:
        """(Hs, Ws) bool: rays that hit a table or a box."""
        return (self.object_index <= -2) & (self.object_index > DISTRACTOR_CODE)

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
                supersample: int = 2, gain: float = 1.0) -> RenderResult:
    """Ray-cast one pinhole view of ``scene``.

    Args:
        k: (3, 3) intrinsics, pixels of the ``width`` x ``height`` image (OpenCV, pixel centres
            at +0.5).
        cam_to_world: (4, 4) OpenCV camera -> world (the scene's world, metres).
        supersample: integer s >= 1: s x s rays per pixel on a regular sub-grid, box filtered.
        gain: exposure gain multiplying the linear image before quantisation (the hard
            suite's per-frame drift; 1 leaves the image as it is).

    Returns:
        a :class:`RenderResult`.
    """
    s = int(supersample)
    ws, hs = width * s, height * s
    n = ws * hs
    ks = np.asarray(k, dtype=np.float64).copy()
    ks[:2] *= s
    s2w = np.asarray(scene.scene_to_world, dtype=np.float64)
    c2w = invert_pose(s2w) @ np.asarray(cam_to_world, dtype=np.float64)
    rot = c2w[:3, :3]
    o = c2w[:3, 3]
    w2c = invert_pose(c2w)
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
    for obj in scene.solids:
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
        t = intersect_planes(prim, o_l, *dl).reshape(r1 - r0, c1 - c0)
        sub_t = t2[r0:r1, c0:c1]
        closer = t < sub_t
        sub_t[closer] = t[closer]
        p2[r0:r1, c0:c1][closer] = pi

    light = LIGHT_DIR.astype(np.float32)
    planes = [np.empty(n, dtype=np.float32) for _ in range(3)]
    lighting = scene.lighting
    casters = _contact_casters(scene) if lighting is not None else None

    # --- room shading (floor = ground plane, walls, ceiling)
    is_room = prim_buf < 0
    ty_min = (t_axis[1] <= t_axis[0]) & (t_axis[1] <= t_axis[2])
    up = dirs[1] > 0
    floor_idx = np.nonzero(is_room & ty_min & ~up)[0]
    ceil_idx = np.nonzero(is_room & ty_min & up)[0]
    wall_idx = np.nonzero(is_room & ~ty_min)[0]

    def hit(idx, a):
        return np.float32(o[a]) + np.take(t_buf, idx) * np.take(dirs[a], idx)

    if len(floor_idx) and lighting is not None:
        fx, fz = hit(floor_idx, 0), hit(floor_idx, 2)
        alb = room.floor.planes(fx, None, fz)
        fy = np.full(len(fx), np.float32(room.lo[1]), np.float32)
        irr = lighting.irradiance(fx, fy, fz, 0.0, 1.0, 0.0)
        dark = _contact_shadow(casters, fx, fy, fz)
        for c in range(3):
            planes[c][floor_idx] = alb[c] * irr[c] * dark
    elif len(floor_idx):
        fx, fz = hit(floor_idx, 0), hit(floor_idx, 2)
        alb = room.floor.planes(fx, None, fz)
        shade = np.full(len(fx), np.float32(AMBIENT + DIFFUSE * light[1]), np.float32)
        for obj in scene.objects + scene.distractors:     # the easy suite has none
            c = obj.to_scene(obj.box_center)
            rad = max(obj.footprint_radius(), 0.05)
            dd = (fx - np.float32(c[0])) ** 2 + (fz - np.float32(c[2])) ** 2
            shade *= np.float32(1.0) - np.float32(0.45) * np.exp(dd * np.float32(-1.0 / (0.8 * rad * rad)))
        for c in range(3):
            planes[c][floor_idx] = alb[c] * shade
    if len(ceil_idx) and lighting is not None:
        cx_, cz_ = hit(ceil_idx, 0), hit(ceil_idx, 2)
        alb = room.ceiling.planes(cx_, None, cz_)
        cy_ = np.full(len(cx_), np.float32(room.hi[1]), np.float32)
        irr = lighting.irradiance(cx_, cy_, cz_, 0.0, -1.0, 0.0)
        for c in range(3):
            planes[c][ceil_idx] = alb[c] * irr[c]
    elif len(ceil_idx):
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
        if lighting is not None:
            zero = np.float32(0.0)
            irr = lighting.irradiance(wx, wy, wz, np.where(on_x, -sx, zero), zero,
                                      np.where(on_x, zero, -sz))
            for c in range(3):
                planes[c][wall_idx] = alb[c] * irr[c]
        else:
            n_dot = np.where(on_x, -sx * light[0], -sz * light[2])
            lam = np.float32(AMBIENT) + np.float32(DIFFUSE) * np.maximum(n_dot, np.float32(0.0))
            for c in range(3):
                planes[c][wall_idx] = alb[c] * lam

    # --- objects
    obj_buf = np.full(n, -1, dtype=np.int32)
    codes = [_solid_code(scene, oi) for oi in range(len(scene.solids))]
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
            obj_buf[sel] = codes[oi]
            is_furniture = -2 >= codes[oi] > DISTRACTOR_CODE
            p_s = np.stack([hit(sel, a) for a in range(3)], axis=1)
            p_l = (p_s - c_p.astype(np.float32)) @ r_p.astype(np.float32)
            n_s = surface_normals(prim, p_l) @ r_p.T.astype(np.float32)
            alb = prim.texture.planes(p_l[:, 0].copy(), p_l[:, 1].copy(), p_l[:, 2].copy())
            if lighting is not None:
                irr = lighting.irradiance(p_s[:, 0].copy(), p_s[:, 1].copy(), p_s[:, 2].copy(),
                                          n_s[:, 0], n_s[:, 1], n_s[:, 2])
                if is_furniture:    # furniture: contact shadows on its tops
                    up = n_s[:, 1] > 0.99
                    dark = np.ones(len(sel), np.float32)
                    dark[up] = _contact_shadow(casters, p_s[up, 0].copy(), p_s[up, 1].copy(),
                                               p_s[up, 2].copy())
                    irr = [i * dark for i in irr]
                for c in range(3):
                    planes[c][sel] = alb[c] * irr[c]
                continue
            lam = np.float32(AMBIENT) + np.float32(DIFFUSE) * np.maximum(n_s @ light, 0.0)
            for c in range(3):
                planes[c][sel] = alb[c] * lam

    chans = []
    for pl in planes:
        pl = pl.reshape(hs, ws)
        if s > 1:
            pl = cv2.resize(pl, (width, height), interpolation=cv2.INTER_AREA)
        chans.append(pl)
    img = np.stack(chans, axis=-1) * np.float32(255.0)
    if gain != 1.0:
        img *= np.float32(gain)
    rgb = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return RenderResult(rgb=rgb, depth=t2, primitive=p2, object_index=obj_buf.reshape(hs, ws),
                        supersample=s, cam_to_world=np.asarray(cam_to_world, dtype=np.float64),
                        k_super=ks)


def _box_corners(center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box (centre (3,), full extents (3,)), Objectron order."""
    return center + UNIT_BOX_KEYPOINTS[1:] * scale


def _solid_code(scene: Scene, i: int) -> int:
    """``object_index`` code of ``scene.solids[i]`` (see :class:`RenderResult`)."""
    kind, j = scene.solid_kind(i)
    return {"object": j, "furniture": -2 - j, "distractor": DISTRACTOR_CODE - j}[kind]


def _contact_casters(scene: Scene) -> np.ndarray:
    """(M, 5) float32 rows (x, z, bottom height, 1 / (0.8 r^2), strength) of every solid.

    r is the solid's footprint radius (at least 5 cm); objects darken what they stand on by up
    to 45 %, furniture by up to 30 % (its footprint is large and mostly open, as under a table);
    distractors are objects here.
    """
    rows = []
    for i, solid in enumerate(scene.solids):
        c = solid.to_scene(solid.box_center)
        half = solid.scene_half_extents()
        rad = max(solid.footprint_radius(), 0.05)
        rows.append((c[0], c[2], c[1] - half[1], 1.0 / (0.8 * rad * rad),
                     0.3 if scene.solid_kind(i)[0] == "furniture" else 0.45))
    return np.asarray(rows, np.float32).reshape(-1, 5)


def _contact_shadow(casters: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray
                    ) -> np.ndarray:
    """(M,) float32 darkening factor in (0, 1] at up-facing points (M,) (scene frame, m):
    a soft blob under each solid whose bottom lies within 2 mm of the point's height."""
    dark = np.ones(len(x), np.float32)
    for cx, cz, bottom, inv, strength in casters:
        on = np.abs(y - bottom) < np.float32(2e-3)
        if not on.any():
            continue
        dd = (x[on] - cx) ** 2 + (z[on] - cz) ** 2
        dark[on] *= np.float32(1.0) - strength * np.exp(-dd * inv)
    return dark
