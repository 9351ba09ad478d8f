"""Test-time refinement of predicted 3D boxes against the NeRF's density (``score --refine``).

A network predicts a box roughly; the fitted radiance field knows where the matter is. Each box
is snapped onto the field's occupancy by a coarse-to-fine *search* (no learned parts):

1. **Upright frame.** The box (fitted to a true box with
   :func:`~nerflocbench.geometry.boxes.box_from_corners`) is moved to the world frame; with
   ``upright=True`` (Objectron boxes are gravity aligned) its axis closest to the world ``up``
   becomes exactly ``up`` (sign kept) and the other two are made horizontal.
2. **Occupancy grid.** ``res[p]^3`` points on a regular grid over the box enlarged by
   ``margins[p]`` of its size per side (pass p = 0 coarse, later passes fine), in the box's
   frame, all boxes of the view in one batched density query. A point is *occupied*
   (``criterion="density"``, the default) when sigma exceeds half the 99th percentile of
   sigma over the box's coarse grid (the half-maximum iso-surface: fitted fields' surfaces
   are blurred and their density scale varies), or (``criterion="transmittance"``) when a ray
   coming from outside the search region along each of the 6 axis directions is at least
   half absorbed there (optical depth >= ln 2: the surface a camera sees; scale free).
3. **Ground plane.** With ``ground=True`` the floor found on its density profile (step 7,
   ``faces="profile"``) or else the highest grid level below the box centre whose
   ring of cells outside the box's footprint is more than half occupied is the floor; every
   occupied point at or below it is dropped, and an object reaching down to within two cells of
   it gets its bottom face on the floor's top.
4. **The object.** The occupied points are split into 6-connected components
   (``scipy.ndimage.label``); the components with at least ``keep_fraction`` of the largest
   count of points inside the current box are the object (neighbours and floaters that only
   reach into the margin are dropped).
5. **Yaw.** The box is rotated about its vertical axis by the angle within ``yaw_range[p]``
   degrees (steps ``yaw_step[p]``) whose footprint (area of the object's points' extents in
   the two horizontal axes) is smallest; among angles within 1 % of the smallest area the one
   closest to the current yaw wins, so round objects keep their predicted yaw.
6. **Extents.** Each face goes to the object's extreme point along its axis plus half a cell.
7. **Faces and floor on their density profiles** (``faces="profile"``, the default). Fitted
   fields' surfaces are blurred over about a voxel (~1 cm on CPU fits), and their density
   differs from face to face and from the floor (a thin, faint layer, often 10-20x fainter
   than the objects), so no single threshold fits a whole box. Before the search, the
   floor under each upright box is found as the peak (the top of its plateau) of the median
   sigma over a ring around the footprint, profiled in height (:func:`_profile_floor`); the
   search then ignores everything up to 1 cm above it. After the search (twice): each face's
   profile, the ``profile_quantile`` of sigma over 80 % of the face, every millimetre from 3
   cm inside to 2 cm outside, puts the face where the profile falls to half its peak walking
   outwards (:func:`_profile_faces`); a box whose bottom is within max(3 cm, 10 % of its
   height) of the floor rests on it, and so does one up to 30 % of its height above it (or
   whose box as given stood that near the floor) with matter in the gap (the faint, unseen
   lower part of an object, not air: :func:`_gap_is_filled`).
   ``faces="occupied"`` instead bisects each face on "some point of a ``face_samples``^2
   grid over the face (95 % of it) is occupied" and the floor on "more than half of a ring
   of points around the footprint is occupied" (the earlier rule). Before either
   (``face_yaw``), each vertical face is bisected on its two lateral halves: the line
   through the two face points gives a sub-step yaw residual; when the four faces agree
   (within 0.3 degrees) the box turns by their median (irregular or round objects, whose
   faces disagree, keep their yaw).

Capture range: when the object's points reach the boundary of the coarse search region (a
box predicted too small or off centre), the coarse pass is repeated around the grown box, at
most ``grow`` times, before the fine passes.

Safeguards: a box whose object has no occupied points, whose refined box has an IoU below
``min_iou`` with the box it started from, or whose sizes grew by more than ``max_growth``
(it took in a neighbour) is returned unchanged (a false positive in empty space stays where
it was, and a box does not jump to another object).

Everything is in metres; ``corners`` follow the Objectron order of
:mod:`nerflocbench.geometry.boxes`.

Measured (``python benchmarks/refine.py --clips 8 --seed 3 --time-budget 90 --perturb 6
--difficulty easy|hard``: a simulated detector perturbs gt boxes, ``easy`` by 5-15 % of their
size in centre and size and 5-10 degrees of yaw, ``hard`` by 10-25 %, 10-30 % (biased small)
and 5-15 degrees; NeRFs fitted with the ``default`` preset on CPU, 90 s; seeds 3-10 were used
to tune, 11-14 held out): analytic field mean IoU 0.56 -> 0.99 (hard 0.36 -> 0.99). Fitted
fields, seeds 3-10 (78 boxes, 7 classes): easy 0.57 -> 0.69, ranked mAP@0.5 90.9 -> 91.5,
mAP@0.9 0 -> 14.3 % (the paper's NeRF-Loc: 1.70 %), all of it from cereal boxes (0.55 ->
0.95); hard 0.35 -> 0.57, mAP@0.5 0 -> 62.8 %. Held out (54 boxes, 4 classes): easy 0.57 ->
0.68, mAP@0.9 0 -> 4.4 % (chairs); hard 0.35 -> 0.59. The ``occupied`` rule: 0.57 -> 0.58
(easy, seeds 3-10), never IoU >= 0.9. Cups (thin handle) end slightly worse (0.60 -> 0.58);
thin objects and curved faces are bounded by the fields' ~1 cm blur, not by the search.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..errors import NerfLocBenchError
from ..geometry.boxes import box_from_corners, corners_from_box
from ..geometry.iou import iou_3d

__all__ = ["refine_boxes", "refine_predictions", "DEFAULT_UP"]

#: World up of Objectron / ARKit / the synthetic clips.
DEFAULT_UP = (0.0, 1.0, 0.0)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the unit ``axis`` (3,)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


class _Box:
    """One box during refinement: centre (3,), frame F (3, 3) (columns = unit axes in the
    world; column ``v`` is the vertical one, pointing up), half sizes (3,), metres; ``sign_v``
    restores the original direction of axis v on output."""

    def __init__(self, corners_world: np.ndarray, up: np.ndarray, upright: bool):
        rot, centre, scale = box_from_corners(corners_world[None].astype(np.float64))
        rot, centre, half = rot[0], centre[0], np.maximum(scale[0], 1e-6) / 2
        dots = rot.T @ up
        v = int(np.argmax(np.abs(dots)))
        self.sign_v = 1.0 if dots[v] >= 0 else -1.0
        f = rot.copy()
        f[:, v] *= self.sign_v                      # vertical axis points up
        if upright:
            f[:, v] = up
            for i in range(3):
                if i != v:
                    a = f[:, i] - (f[:, i] @ up) * up
                    f[:, i] = a / max(np.linalg.norm(a), 1e-12)
            h = [i for i in range(3) if i != v]
            # re-orthonormalise the horizontal pair (they may not be exactly orthogonal)
            a0 = f[:, h[0]]
            a1 = np.cross(up, a0) if np.cross(up, a0) @ f[:, h[1]] > 0 else -np.cross(up, a0)
            f[:, h[1]] = a1 / np.linalg.norm(a1)
        self.v = v
        self.frame = f
        self.centre = centre
        self.half = half
        self.floor: float | None = None        # height of the floor's top (world, along up)
        self.floor_profiled: float | None = None   # ... as found by _profile_floor
        self.touched = False                   # the object reached the search boundary
        self.on_floor = False
        self.up = f[:, v].copy()
        #: (bottom height, height) of the box as given, metres along up
        self.start_bottom = (self.bottom(), float(2 * half[v]))
        self.ground_ok = abs(float(self.up @ up)) > math.cos(math.radians(10))

    def bottom(self) -> float:
        """Height of the bottom face along ``up`` (world, metres)."""
        return float(self.centre @ self.up - self.half[self.v])

    def shift_face(self, axis: int, sign: float, delta: float) -> None:
        """Move only the face ``sign`` x ``axis`` outwards by ``delta`` metres (inwards when
        negative): the centre shifts by half the change along the face normal, so the two
        faces of an axis compose exactly."""
        self.centre = self.centre + self.frame[:, axis] * (sign * delta / 2)
        self.half = self.half.copy()
        self.half[axis] = max(self.half[axis] + delta / 2, 1e-6)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners in Objectron order."""
        rot = self.frame.copy()
        rot[:, self.v] *= self.sign_v
        return np.asarray(corners_from_box(rot, self.centre, 2 * self.half))[1:]

    def rotate(self, angle: float) -> None:
        if angle:
            self.frame = _rodrigues(self.up, angle) @ self.frame


def _density(field, pts: np.ndarray, device, chunk: int = 1 << 18) -> np.ndarray:
    """sigma (P,) per metre of the field at world points (P, 3)."""
    out = np.empty(len(pts), np.float32)
    with torch.no_grad():
        for s in range(0, len(pts), chunk):
            x = torch.as_tensor(pts[s:s + chunk], dtype=torch.float32, device=device)
            out[s:s + chunk] = field.density(x).float().cpu().numpy()
    return out


#: Ray samples of the bisections (fractions of the ray from the tested point outwards) and
#: their weights: quadratic spacing, dense at the tested point, so that the optical depth
#: reaching it is resolved finely where it matters (midpoint rule per segment).
_RAY_EDGES = (np.arange(9) / 8.0) ** 2
_RAY_MID = (_RAY_EDGES[:-1] + _RAY_EDGES[1:]) / 2
_RAY_W = np.diff(_RAY_EDGES)


class _Criterion:
    """What "occupied" means: ``mode`` "transmittance" (optical depth >= ``tau0`` reached
    from outside) or "density" (sigma > ``thr`` per metre)."""

    def __init__(self, mode: str, thr: float, tau0: float):
        self.mode, self.thr, self.tau0 = mode, float(thr), float(tau0)


def _field_device(field):
    try:
        return next(field.parameters()).device
    except (StopIteration, AttributeError):
        return torch.device("cpu")


def _grid(box: _Box, margin: float, n: int):
    """Local (n, n, n, 3) coordinates in the box frame, world points (n^3, 3) and cell sizes."""
    rh = box.half * (1 + 2 * margin)
    cells = 2 * rh / n
    axes = [(np.arange(n) + 0.5) * cells[i] - rh[i] for i in range(3)]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    world = local.reshape(-1, 3) @ box.frame.T + box.centre
    return local, world, cells


def _floor_level(occ: np.ndarray, local: np.ndarray, box: _Box) -> int | None:
    """Index along axis v of the floor's top level, or None: the highest level below the box
    centre where more than half of the ring of cells outside the box's footprint is occupied
    (``occ`` (n, n, n) bool: occupied, or hit from above)."""
    v = box.v
    h = [i for i in range(3) if i != v]
    occ_v = np.moveaxis(occ, v, -1)                      # (n, n, n_v)
    loc_v = np.moveaxis(local, v, -2)                    # (n, n, n_v, 3)
    lh = loc_v[:, :, 0, :]
    ring = (np.abs(lh[..., h[0]]) > box.half[h[0]]) | (np.abs(lh[..., h[1]]) > box.half[h[1]])
    if ring.sum() < 8:
        return None
    frac = occ_v[ring].mean(axis=0)                      # (n_v,)
    heights = loc_v[0, 0, :, v]
    cand = np.nonzero((frac > 0.5) & (heights < 0))[0]
    return int(cand.max()) if len(cand) else None


def _optical_depths(sig3: np.ndarray, cells: np.ndarray) -> list[np.ndarray]:
    """Optical depth (midpoint rule) reaching each cell of a (n, n, n) sigma grid from the
    region's boundary along -/+ each axis: [from low x, from high x, from low y, ...]."""
    out = []
    for axis in range(3):
        sd = sig3 * cells[axis]
        lo = np.cumsum(sd, axis=axis) - 0.5 * sd
        hi = np.flip(np.cumsum(np.flip(sd, axis), axis), axis) - 0.5 * sd
        out += [lo, hi]
    return out


def _search_pass(box: _Box, sigma: np.ndarray, local: np.ndarray, cells: np.ndarray, crit,
                 ground: bool, yaw_range: float, yaw_step: float, keep_fraction: float,
                 gap: float = 0.01) -> bool:
    """One search pass on a sampled grid; updates ``box``; False if nothing was found."""
    from scipy import ndimage
    n = local.shape[0]
    v = box.v
    sig3 = sigma.reshape(n, n, n)
    if crit.mode == "density":
        occ = sig3 > crit.thr
        hit_top = occ
    else:
        taus = _optical_depths(sig3, cells)
        occ = np.minimum.reduce(taus) >= crit.tau0
        hit_top = taus[2 * v + 1] >= crit.tau0
    floor_idx = None
    if box.floor_profiled is not None:     # the floor found on its density profile
        box.floor = box.floor_profiled
        level = box.floor + gap - box.centre @ box.up
        occ[np.moveaxis(local, -1, 0)[v] <= level] = False
    elif ground and box.ground_ok:
        floor_idx = _floor_level(hit_top, local, box)
    if floor_idx is not None:
        sl = [slice(None)] * 3
        sl[v] = slice(0, floor_idx + 1)
        occ[tuple(sl)] = False
        # top of the floor level's cell (local[0, 0, 0] is the first cell's centre)
        box.floor = float(box.centre @ box.up + local[(0,) * 3][v]
                          + (floor_idx + 0.5) * cells[v])
    elif box.floor_profiled is None:
        box.floor = None
    labels, num = ndimage.label(occ)
    if num == 0:
        return False
    inside = np.all(np.abs(local) <= box.half, axis=-1)
    counts = np.bincount(labels[inside], minlength=num + 1)[1:]
    if counts.max() <= 0:
        return False
    keep = np.nonzero(counts >= max(1, keep_fraction * counts.max()))[0] + 1
    sel = np.isin(labels, keep)
    pts = local[sel] @ box.frame.T + box.centre              # (M, 3) world
    if len(pts) == 0:
        return False
    # the object reaches the search region's boundary: it may go on beyond it
    reach = np.abs(local[sel]).max(axis=0)
    box.touched = bool(np.any(reach >= np.abs(local).max(axis=(0, 1, 2)) - 0.75 * cells))
    hidx = [i for i in range(3) if i != v]
    rel = pts - box.centre
    areas, angles = [], []
    steps = int(round(yaw_range / yaw_step)) if yaw_range > 0 else 0
    for k in range(-steps, steps + 1):
        ang = math.radians(k * yaw_step)
        f = _rodrigues(box.up, ang) @ box.frame
        q = rel @ f[:, hidx]
        area = float(np.prod(q.max(0) - q.min(0) + cells[hidx]))
        areas.append(area)
        angles.append(ang)
    areas = np.asarray(areas)
    ok = np.nonzero(areas <= areas.min() * 1.01)[0]
    best = ok[np.argmin(np.abs(np.asarray(angles)[ok]))]
    box.rotate(angles[best])
    q = rel @ box.frame
    lo = q.min(0) - cells / 2
    hi = q.max(0) + cells / 2
    box.on_floor = False
    if box.floor is not None:
        floor_local = box.floor - box.centre @ box.up
        tol = 2 * cells[v] + (gap if box.floor_profiled is not None else 0.0)
        if lo[v] - floor_local < tol:
            lo[v] = floor_local
            box.on_floor = True
    box.centre = box.centre + box.frame @ ((lo + hi) / 2)
    box.half = np.maximum((hi - lo) / 2, 1e-6)
    return True


def _bisect_offsets(field, boxes: list[_Box], cells: list[np.ndarray], crits: list,
                    jobs: list[tuple], samples: int, steps: int, device):
    """Outermost occupied offset of face patches, by bisection within one cell of each face.

    A job ``(b, axis, sign, lat_axis, lat_lo, lat_hi)`` is the face ``sign`` x ``axis`` of box
    ``b``, sampled on a ``samples``^2 grid over 95 % of the face; along ``lat_axis`` (>= 0) only
    over ``[lat_lo, lat_hi]`` x the half size. The predicate "some sample is occupied"
    (transmittance criterion: some ray coming in along the face normal from two cells outside
    has reached the optical depth ``tau0`` there) is bisected between half size -/+ one cell.
    Returns ``ok`` (J,) (the predicate holds inside and fails outside) and the offsets (J,)
    from the centre, metres.
    """
    g = (np.arange(samples) + 0.5) / samples
    lo = np.array([boxes[j[0]].half[j[1]] - cells[j[0]][j[1]] for j in jobs])
    hi = np.array([boxes[j[0]].half[j[1]] + cells[j[0]][j[1]] for j in jobs])
    start = np.array([boxes[j[0]].half[j[1]] + 2 * cells[j[0]][j[1]] for j in jobs])
    patches = []
    for b, a, sgn, lat, l0, l1 in jobs:
        box = boxes[b]
        o = [i for i in range(3) if i != a]
        local = np.zeros((samples, samples, 3))
        for n_, ax in enumerate(o):
            r0, r1 = (l0, l1) if ax == lat else (-0.95, 0.95)
            vals = (r0 + (r1 - r0) * g) * box.half[ax]
            local[..., ax] = vals[:, None] if n_ == 0 else vals[None, :]
        patches.append(local.reshape(-1, 3))
    mode = crits[0].mode
    m_ray = 1 if mode == "density" else 8

    def occupied(offsets: np.ndarray) -> np.ndarray:
        pts = []
        for j, ((b, a, sgn, *_), local) in enumerate(zip(jobs, patches)):
            box = boxes[b]
            if m_ray == 1:
                ds = np.array([offsets[j]])
            else:   # ray samples from ``start`` in to the offset, dense near the offset
                ds = offsets[j] + (start[j] - offsets[j]) * _RAY_MID
            loc = np.repeat(local[:, None, :], len(ds), axis=1)
            loc[..., a] = sgn * ds
            world = loc.reshape(-1, 3) @ box.frame.T + box.centre
            if box.floor is not None:   # the floor is never part of a face
                world = np.where(((world @ box.up) <= box.floor + cells[b][box.v])[:, None],
                                 np.nan, world)
            pts.append(world)
        pts = np.concatenate(pts)
        valid = np.isfinite(pts).all(1)
        sig = np.zeros(len(pts), np.float32)
        sig[valid] = _density(field, pts[valid], device)
        sig = sig.reshape(len(jobs), -1, m_ray)
        if mode == "density":
            jthr = np.array([crits[j[0]].thr for j in jobs])
            return (sig[..., 0] > jthr[:, None]).any(1)
        tau = (sig * _RAY_W).sum(-1) * (start - offsets)[:, None]
        jt = np.array([crits[j[0]].tau0 for j in jobs])
        return (tau >= jt[:, None]).any(1)

    return _bisect(occupied, lo, hi, steps)


def _bisect(occupied, lo: np.ndarray, hi: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Per job, the boundary between ``occupied(lo)`` and not ``occupied(hi)``, bisected
    ``steps`` times. Returns (ok: the bracket was valid, boundary position)."""
    ok = occupied(lo) & ~occupied(hi)
    a, c = lo.copy(), hi.copy()
    for _ in range(steps):
        mid = (a + c) / 2
        m = occupied(mid)
        a = np.where(m, mid, a)
        c = np.where(m, c, mid)
    return ok, (a + c) / 2


def _bisect_faces(field, boxes: list[_Box], cells: list[np.ndarray], thr: list,
                  samples: int, steps: int, device) -> None:
    """Move each face within one cell to the outermost offset where the face is occupied."""
    jobs = [(b, axis, sign, -1, 0.0, 0.0) for b, box in enumerate(boxes) for axis in range(3)
            for sign in (-1.0, 1.0) if not (box.on_floor and axis == box.v and sign < 0)]
    if not jobs:
        return
    ok, new = _bisect_offsets(field, boxes, cells, thr, jobs, samples, steps, device)
    orig = [boxes[j[0]].half[j[1]] for j in jobs]    # the halves before any move
    for j, (b, axis, sign, *_) in enumerate(jobs):
        if not ok[j]:
            continue
        boxes[b].shift_face(axis, sign, new[j] - orig[j])


def _yaw_from_faces(field, boxes: list[_Box], cells: list[np.ndarray], thr: list,
                    samples: int, steps: int, device, max_deg: float = 3.0,
                    agree_deg: float = 0.3) -> np.ndarray:
    """Sub-step yaw: each vertical face is bisected on its two lateral halves; the line through
    the two face points gives that face's yaw residual. When the 4 faces agree (all within
    ``agree_deg`` of their median, median under ``max_deg``) the box is turned by the median.
    Round or irregular objects (faces that disagree) keep their yaw. Returns the turn (B,)
    in radians."""
    jobs = []
    for b, box in enumerate(boxes):
        hx = [i for i in range(3) if i != box.v]
        for axis, lat in ((hx[0], hx[1]), (hx[1], hx[0])):
            for sign in (-1.0, 1.0):
                jobs.append((b, axis, sign, lat, -0.95, -0.05))
                jobs.append((b, axis, sign, lat, 0.05, 0.95))
    ok, d = _bisect_offsets(field, boxes, cells, thr, jobs, samples, steps, device)
    turns = np.zeros(len(boxes))
    for b, box in enumerate(boxes):
        est = []
        for q in range(4):
            j = 8 * b + 2 * q
            if not (ok[j] and ok[j + 1]):
                break
            _, axis, sign, lat, *_ = jobs[j]
            # face points in the box frame: sign * d along the normal, -/+ 0.5 h along lat
            lat_half = 0.5 * box.half[lat]
            p0 = sign * d[j] * box.frame[:, axis] - lat_half * box.frame[:, lat]
            p1 = sign * d[j + 1] * box.frame[:, axis] + lat_half * box.frame[:, lat]
            e, ref = p1 - p0, box.frame[:, lat]
            est.append(math.atan2(float(np.cross(ref, e) @ box.up), float(ref @ e)))
        if len(est) < 4:
            continue
        med = float(np.median(est))
        if abs(med) < math.radians(max_deg) and max(abs(x - med) for x in est) < \
                math.radians(agree_deg):
            box.rotate(med)
            turns[b] = med
    return turns


def _bisect_floor(field, boxes: list[_Box], cells: list[np.ndarray], crits: list,
                  samples: int, steps: int, device) -> None:
    """Sub-cell floor height of the boxes resting on a floor; their bottom faces follow it.

    Predicate at height h: more than half of a ``samples``^2 grid of points at height h over
    the ring around the box's footprint (out to 1.6 x its half sizes) is occupied (hit from
    above, for the transmittance criterion)."""
    sel = [b for b, box in enumerate(boxes) if box.on_floor and box.floor is not None]
    if not sel:
        return
    rings = [_ring_points(boxes[b], samples, inner=1.0) for b in sel]
    mode = crits[0].mode
    m_ray = 1 if mode == "density" else 8
    top = np.array([boxes[b].floor + 2 * cells[b][boxes[b].v] for b in sel])

    def occupied(heights):
        pts = []
        for j, (b, local, h) in enumerate(zip(sel, rings, heights)):
            box = boxes[b]
            hs = np.array([h]) if m_ray == 1 else h + (top[j] - h) * _RAY_MID
            world = local @ box.frame.T + box.centre - box.up * (box.centre @ box.up)
            pts.append((world[:, None, :] + box.up * hs[None, :, None]).reshape(-1, 3))
        sig = _density(field, np.concatenate(pts), device)
        out, s0 = [], 0
        for j, (b, local) in enumerate(zip(sel, rings)):
            sg = sig[s0:s0 + len(local) * m_ray].reshape(len(local), m_ray)
            s0 += len(local) * m_ray
            if mode == "density":
                hit = sg[:, 0] > crits[b].thr
            else:
                hit = (sg * _RAY_W).sum(1) * (top[j] - heights[j]) >= crits[b].tau0
            out.append(np.mean(hit) > 0.5)
        return np.asarray(out)

    lo = np.array([boxes[b].floor - cells[b][boxes[b].v] for b in sel])
    hi = np.array([boxes[b].floor + cells[b][boxes[b].v] for b in sel])
    ok, h_found = _bisect(occupied, lo, hi, steps)
    for j, b in enumerate(sel):
        if not ok[j]:
            continue
        box = boxes[b]
        box.shift_face(box.v, -1.0, box.bottom() - h_found[j])    # > 0: the bottom moves down
        box.floor = float(h_found[j])


def refine_boxes(field, corners_cam, cam_to_world, *, iters: int = 2,
                 up: Sequence[float] = DEFAULT_UP, upright: bool = True, ground: bool = True,
                 margins: Sequence[float] = (0.3, 0.06), res: Sequence[int] = (40, 48),
                 yaw_range: Sequence[float] = (15.0, 2.0), yaw_step: Sequence[float] = (1.0, 0.25),
                 criterion: str = "density", relative_threshold: float | None = 0.5,
                 min_sigma: float = 1.0, occ_threshold: float = 0.5, occ_step: float = 0.01,
                 keep_fraction: float = 0.2,
                 face_samples: int = 24, bisect_steps: int = 10, face_yaw: bool = True,
                 min_iou: float = 0.2, max_growth: float = 1.75, grow: int = 2,
                 faces: str = "profile",
                 profile_iters: int = 2,
                 profile_quantile: float = 0.75,
                 return_info: bool = False):
    """Refine the boxes of one view against the field's density (see the module docstring).

    Args:
        field: a :class:`~nerflocbench.nerf.field.RadianceField` in the clip's world frame
            (only ``field.density`` is used).
        corners_cam: (K, 8, 3) or (K, 9, 3) box corners in the view's OpenCV camera frame,
            metres (any 8 points; they are fitted to true boxes first).
        cam_to_world: (4, 4) OpenCV camera -> world of the view.
        iters: search passes: pass 0 coarse (``margins[0]``, ``res[0]``, ``yaw_range[0]``),
            passes 1.. fine (the last entry of each sequence); 0 returns the fitted boxes.
        up: (3,) world up (ARKit / Objectron: +y).
        upright: make the boxes gravity aligned (their most vertical axis = ``up``).
        ground: detect a floor below each box and rest the box on it.
        margins: search region per pass, fraction of the box size added on each side.
        res: grid points per axis per pass.
        yaw_range, yaw_step: yaw search per pass, degrees.
        criterion: what "occupied" means. ``"density"`` (default): sigma above a threshold,
            ``relative_threshold`` x the 99th percentile of sigma over the box's coarse grid
            (at least ``min_sigma`` /m): the half-maximum iso-surface of the blurred,
            semi-transparent surfaces fitted fields have (their density scale varies by
            clip and fit); with ``relative_threshold=None`` the absolute threshold
            ``-ln(1 - occ_threshold) / occ_step`` (69 /m by default).
            ``"transmittance"``: the optical depth reaching the point from outside the search
            region, along every axis direction, is at least ``-ln(1 - occ_threshold)``
            (ln 2: the point where a ray from outside is half absorbed, the surface a camera
            sees); scale free and exact on sharp fields, but a field whose objects are
            semi-transparent (total optical depth ~1, as CPU-budget fits) loses them.
        occ_threshold, occ_step: see ``criterion``.
        keep_fraction: components with fewer points inside the box than this fraction of the
            best one are not part of the object.
        face_samples, bisect_steps: sub-cell face bisection (0 steps: off).
        face_yaw: sub-step yaw from the tilt of the bisected vertical faces (step 7).
        min_iou: a refined box with IoU below this against its start is rejected.
        max_growth: ... and so is one whose sizes (sorted) grew by more than this factor over
            the start's (it took in a neighbour).
        grow: extra coarse passes (at most) for boxes whose object reaches the boundary of
            the coarse search region (boxes predicted too small or off centre).
        faces: ``"profile"`` (default; faces and floor on their own density profiles, step
            7) or ``"occupied"`` (faces bisected on the occupancy threshold).
        profile_iters: rounds of face and floor profiles (``faces="profile"``).
        profile_quantile: quantile of sigma over a face that is profiled (a tuple: each is
            profiled and the outermost half-peak point wins).
        return_info: also return a dict ``accepted`` (K,) bool, ``on_floor`` (K,) bool.

    Returns:
        (K, 8, 3) refined corners in the camera frame, metres, float64 numpy (and the info dict
        with ``return_info``).
    """
    c = np.asarray(corners_cam, dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 3 or c.shape[1] not in (8, 9):
        raise NerfLocBenchError(f"corners_cam must be (K, 8, 3), got {c.shape}")
    c = c[:, -8:]
    k = len(c)
    pose = np.asarray(cam_to_world, dtype=np.float64)
    info = {"accepted": np.zeros(k, bool), "on_floor": np.zeros(k, bool),
            "sigma_threshold": np.zeros(k)}
    if k == 0:
        return (c.copy(), info) if return_info else c.copy()
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    world = c @ pose[:3, :3].T + pose[:3, 3]
    boxes = [_Box(w, up_v, upright) for w in world]
    start = np.stack([b.corners() for b in boxes])
    start_sizes = np.sort(np.stack([2 * b.half for b in boxes]), axis=1)
    if criterion not in ("transmittance", "density"):
        raise NerfLocBenchError(f"criterion must be transmittance or density, got {criterion!r}")
    if faces not in ("profile", "occupied"):
        raise NerfLocBenchError(f"faces must be profile or occupied, got {faces!r}")
    sigma_occ = -math.log(1 - occ_threshold) / occ_step
    crits = [_Criterion(criterion, sigma_occ, -math.log(1 - occ_threshold)) for _ in range(k)]
    device = _field_device(field)
    if ground and iters > 0 and faces == "profile":
        _profile_floor(field, boxes, device, move=False)
    alive = [True] * k
    last_cells = [np.zeros(3)] * k
    schedule = [(p, None) for p in range(int(iters))]   # (pass parameters, boxes or all)
    regrown = 0
    while schedule:
        p, only = schedule.pop(0)
        pi = min(p, len(res) - 1)
        idx = [i for i in range(k) if alive[i] and (only is None or i in only)]
        if not idx:
            if only is None:
                break
            continue
        grids = {i: _grid(boxes[i], margins[min(p, len(margins) - 1)], int(res[pi]))
                 for i in idx}
        sig = _density(field, np.concatenate([grids[i][1] for i in idx]), device)
        n3 = int(res[pi]) ** 3
        for j, i in enumerate(idx):
            local, _, cells = grids[i]
            s_i = sig[j * n3:(j + 1) * n3]
            if p == 0 and criterion == "density" and relative_threshold is not None:
                crits[i].thr = max(min_sigma, relative_threshold * float(np.percentile(s_i, 99)))
            ok = _search_pass(boxes[i], s_i, local, cells, crits[i], ground,
                              yaw_range[min(p, len(yaw_range) - 1)],
                              yaw_step[min(p, len(yaw_step) - 1)], keep_fraction)
            last_cells[i] = cells
            if not ok:
                alive[i] = False
        if p == 0 and regrown < grow:
            touched = {i for i in idx if alive[i] and boxes[i].touched}
            if touched:          # search again around the grown boxes before the fine passes
                schedule.insert(0, (0, touched))
                regrown += 1
    if bisect_steps > 0 and iters > 0:
        sel = [i for i in range(k) if alive[i]]
        if sel:
            bx, cl, cr = ([boxes[i] for i in sel], [last_cells[i] for i in sel],
                          [crits[i] for i in sel])
            if face_yaw:
                _yaw_from_faces(field, bx, cl, cr, face_samples, bisect_steps, device)
            if faces == "profile":
                for _ in range(profile_iters):
                    _profile_faces(field, bx, device, quantile=profile_quantile)
                    if ground:
                        _profile_floor(field, bx, device)
            else:
                _bisect_faces(field, bx, cl, cr, face_samples, bisect_steps, device)
                _bisect_floor(field, bx, cl, cr, face_samples, bisect_steps, device)
    out = np.stack([b.corners() for b in boxes])
    if iters > 0:
        ious = np.asarray(iou_3d(out, start), dtype=np.float64)
        # sorted sizes, refined over given: a box that grew this much took in a neighbour
        sizes = np.sort(np.stack([2 * b.half for b in boxes]), axis=1)
        grew = (sizes / np.maximum(start_sizes, 1e-9)).max(axis=1)
        accept = np.asarray(alive) & (ious >= min_iou) & (grew <= max_growth)
        rejected = ~accept
        if rejected.any():   # returned as given (fitted to a true box, not re-oriented)
            out[rejected] = _fit_true(world[rejected])
        info["accepted"] = accept
        info["on_floor"] = np.array([b.on_floor for b in boxes]) & accept
        info["sigma_threshold"] = np.array([cr.thr for cr in crits])
    else:
        out = _fit_true(world)
    inv_r = pose[:3, :3].T
    cam = (out - pose[:3, 3]) @ inv_r.T
    return (cam, info) if return_info else cam


def _fit_true(world: np.ndarray) -> np.ndarray:
    rot, centre, scale = box_from_corners(world)
    return np.asarray(corners_from_box(rot, centre, scale))[:, 1:]


def _field_path(bench_dir: Path, clip_id: str, shard_file: str | None = None) -> Path:
    """``BENCH/fields/<shard stem>/field.pt`` (the stem of the manifest's file, else of
    ``clip_shard_name(clip_id)``)."""
    from ..dataset.shards import clip_shard_name
    stem = Path(shard_file).stem if shard_file else Path(clip_shard_name(clip_id)).stem
    return Path(bench_dir) / "fields" / stem / "field.pt"


def refine_predictions(views: list[dict], bench_dir, split: str | None = None, *,
                       source: str = "fitted_corners", min_score: float = 0.0,
                       **opts) -> list[dict]:
    """Refine every box of predicted views (the shared detection format) against each clip's
    fitted field ``BENCH/fields/<shard stem>/field.pt``.

    Args:
        views: ``[{"shard": clip id, "view": v, "boxes": [{"corners", "fitted_corners",
            "category", "score"}, ...]}, ...]`` (e.g. from ``read_predictions``).
        bench_dir: the benchmark folder (``manifest.json``, ``shards/``, ``fields/``).
        split: unused except for messages (views are refined whatever their split).
        source: which corners to start from (``fitted_corners`` or ``corners``).
        min_score: boxes scoring below this are copied unchanged with ``"refined": False``
            (refinement costs about 0.3-0.5 s per box on one CPU core).
        opts: keyword options of :func:`refine_boxes`.

    Returns:
        New view dicts (other keys copied): each refined box's ``corners`` and
        ``fitted_corners`` are the refined true box (camera frame, metres: what is scored),
        ``raw_corners`` the network's raw prediction, plus ``"refined": True``. A
        clip whose field is missing raises :class:`NerfLocBenchError` naming the file.
    """
    from ..dataset.shards import clip_shard_name, open_shard
    from ..dataset.torch_dataset import load_manifest
    from ..nerf import load_field
    bench = Path(bench_dir)
    files = {e["clip_id"]: e["file"] for e in load_manifest(bench)["shards"]}
    by_clip: dict[str, list[int]] = {}
    for i, v in enumerate(views):
        by_clip.setdefault(v["shard"], []).append(i)
    out: list[dict | None] = [None] * len(views)
    for clip_id, idx in by_clip.items():
        rel = files.get(clip_id, f"shards/{clip_shard_name(clip_id)}")
        shard_path = bench / rel
        fpath = _field_path(bench, clip_id, rel)
        if not fpath.is_file():
            raise NerfLocBenchError(f"clip {clip_id}: no fitted field at {fpath} (needed for "
                                    f"--refine{'' if split is None else f' on {split}'})")
        field = load_field(fpath)
        with open_shard(shard_path) as shard:
            poses = shard["views/cam_to_world"][()]
        for i in idx:
            v = views[i]
            boxes = v["boxes"]
            new = dict(v)
            todo = [j for j, b in enumerate(boxes) if float(b.get("score", 1.0)) >= min_score]
            new["boxes"] = [{**b, "refined": False} for b in boxes]
            if todo:
                start = np.asarray([boxes[j][source] for j in todo],
                                   dtype=np.float64).reshape(-1, 8, 3)
                ref = refine_boxes(field, start, poses[int(v["view"])], **opts)
                for j, r in zip(todo, ref):
                    new["boxes"][j] = {**boxes[j], "corners": r.tolist(),
                                       "fitted_corners": r.tolist(), "refined": True,
                                       "raw_corners": boxes[j].get("raw_corners",
                                                                   boxes[j]["corners"])}
            out[i] = new
    return out  # type: ignore[return-value]


def _face_points(box: _Box, axis: int, samples: int, extent: float) -> np.ndarray:
    """(samples^2, 3) local points over ``extent`` x the face's half sizes (normal coord 0)."""
    g = ((np.arange(samples) + 0.5) / samples * 2 - 1) * extent
    o = [i for i in range(3) if i != axis]
    u, w = np.meshgrid(g * box.half[o[0]], g * box.half[o[1]], indexing="ij")
    local = np.zeros((samples * samples, 3))
    local[:, o[0]], local[:, o[1]] = u.ravel(), w.ravel()
    return local


def _half_peak_crossing(offsets: np.ndarray, prof: np.ndarray) -> float | None:
    """The first position past the peak of ``prof`` (towards increasing ``offsets``) where it
    falls below half the peak, linear between samples (NaN samples never count); None when
    there is no positive peak or no fall."""
    if not np.isfinite(prof).any():
        return None
    p = np.where(np.isfinite(prof), prof, -np.inf)
    i = int(np.argmax(p))
    peak = float(p[i])
    if peak <= 0:
        return None
    half = 0.5 * peak
    below = np.nonzero(p[i:] < half)[0]
    if len(below) == 0:
        return None
    j = i + int(below[0])
    a, b = p[j - 1], p[j]
    t = (a - half) / max(a - b, 1e-12)
    return float(offsets[j - 1] + t * (offsets[j] - offsets[j - 1]))


def _ring_points(box: _Box, samples: int, inner: float = 1.1, outer: float = 1.6) -> np.ndarray:
    """(P, 3) local points at height 0 (box frame) on a ring around the box's footprint, from
    ``inner`` to ``outer`` x its horizontal half sizes."""
    g = ((np.arange(samples) + 0.5) / samples * 2 - 1) * outer
    hx = [i for i in range(3) if i != box.v]
    u, w = np.meshgrid(g * box.half[hx[0]], g * box.half[hx[1]], indexing="ij")
    keep = (np.abs(u) > inner * box.half[hx[0]]) | (np.abs(w) > inner * box.half[hx[1]])
    local = np.zeros((int(keep.sum()), 3))
    local[:, hx[0]], local[:, hx[1]] = u[keep], w[keep]
    return local


def _gap_is_filled(field, box: _Box, floor: float, device, *, samples: int = 8,
                   extent: float = 0.6, clearance: float = 0.01, ratio: float = 0.2) -> bool:
    """Whether the column between the floor (+ ``clearance``) and the box's bottom, over
    ``extent`` of its footprint, holds matter: its median sigma is at least ``ratio`` x the
    median of the box's lowest part above its bottom (as high as the gap, at most half the
    box). An object floating above a floor has an empty gap."""
    bottom = box.bottom()
    gap = bottom - floor - clearance
    if gap <= 0:
        return True
    foot = _face_points(box, box.v, samples, extent)             # footprint, height 0
    hs_gap = floor + clearance + (np.arange(8) + 0.5) / 8 * gap
    hs_obj = bottom + (np.arange(8) + 0.5) / 8 * min(gap, box.half[box.v])
    base = foot @ box.frame.T + box.centre - box.up * (box.centre @ box.up)
    pts = (base[None] + box.up * np.concatenate([hs_gap, hs_obj])[:, None, None]).reshape(-1, 3)
    sig = _density(field, pts, device).reshape(16, -1)
    below, inside = float(np.median(sig[:8])), float(np.median(sig[8:]))
    return inside > 0 and below >= ratio * inside


def _profile_floor(field, boxes: list[_Box], device, *, samples: int = 24, below_m: float = 0.03,
                   below_frac: float = 0.25, above_m: float = 0.04, above_frac: float = 0.25,
                   step_m: float = 0.001, rest_m: float = 0.03, rest_frac: float = 0.1,
                   gap_frac: float = 0.3, move: bool = True) -> None:
    """Find the floor under each upright box and rest the box on it when it is near, in place.

    The median of sigma over a ring around the footprint is profiled in height from
    ``max(below_m, below_frac x box height)`` below the bottom face to ``above_m`` above it;
    its peak is the floor when the profile falls to half the peak above it (a surface; fitted
    floors are thin and faint, so the peak, not a threshold, marks them). A box whose bottom is
    within ``max(rest_m, rest_frac x height)`` of the floor gets its bottom on it
    (``on_floor``), and so does one up to ``gap_frac`` x its height above the floor (or any
    height, when the box as given stood that near the floor) when the gap under it is not
    empty (:func:`_gap_is_filled`: the faint, unseen lower part of an object, not air);
    otherwise ``floor`` is kept for the faces but the box does not move.
    """
    jobs = []
    for b, box in enumerate(boxes):
        if not box.ground_ok:
            continue
        height = 2 * box.half[box.v]
        hs = np.arange(-max(below_m, below_frac * height),
                       max(above_m, above_frac * height) + step_m / 2, step_m)
        jobs.append((b, _ring_points(box, samples), hs))
    if not jobs:
        return
    pts = []
    for b, local, hs in jobs:
        box = boxes[b]
        base = local @ box.frame.T + box.centre - box.up * (box.centre @ box.up - box.bottom())
        pts.append((base[None] + box.up * hs[:, None, None]).reshape(-1, 3))
    sig = _density(field, np.concatenate(pts), device)
    s0 = 0
    for b, local, hs in jobs:
        n = len(local) * len(hs)
        prof = np.median(sig[s0:s0 + n].reshape(len(hs), len(local)), axis=1)
        s0 += n
        box = boxes[b]
        bottom = box.bottom()
        i = int(np.argmax(prof))
        if prof[i] > 0 and (prof[i:] < 0.5 * prof[i]).any():
            peak = prof[i]
            while i + 1 < len(prof) and prof[i + 1] >= 0.98 * peak:   # the top of a plateau
                i += 1
            box.floor_profiled = float(bottom + hs[i])
        elif box.floor_profiled is None:
            continue                        # no floor now, none found before
        floor = box.floor = box.floor_profiled
        if not move:
            continue
        height = 2 * box.half[box.v]
        gap = bottom - floor
        box.on_floor = abs(gap) <= max(rest_m, rest_frac * height)
        start, start_height = box.start_bottom   # the box as predicted stood near the floor
        near = (gap <= max(rest_m, gap_frac * height)
                or abs(start - floor) <= max(rest_m, gap_frac * start_height))
        if not box.on_floor and gap > 0 and near:
            box.on_floor = _gap_is_filled(field, box, floor, device)
        if box.on_floor:
            box.shift_face(box.v, -1.0, gap)      # gap > 0: the bottom moves down


def _profile_faces(field, boxes: list[_Box], device, *, samples: int = 12,
                   extent: float = 0.8, quantile: float = 0.75, inside_m: float = 0.03,
                   outside_m: float = 0.02, step_m: float = 0.001, floor_gap_m: float = 0.003
                   ) -> None:
    """Move each face to the half-peak point of its density profile, in place (the bottom of
    a box resting on the floor is left to :func:`_profile_floor`).

    For every face, the ``quantile`` of sigma over a ``samples``^2 grid covering ``extent`` of
    the face is taken at offsets along the outward normal from ``inside_m`` inside (at most
    half the box) to ``outside_m`` outside, every ``step_m`` metres; the face goes where this
    profile, walking outwards from its peak, falls to half the peak (with several quantiles,
    the outermost such point). Points at or below a known floor (+ ``floor_gap_m``) are left
    out of the vertical faces. All faces are measured on the boxes as given, then moved.
    """
    jobs = []            # (b, axis, sign, local points (P, 3), offsets (D,))
    for b, box in enumerate(boxes):
        for axis in range(3):
            for sign in (-1.0, 1.0):
                if box.on_floor and axis == box.v and sign < 0:
                    continue
                d_in = min(inside_m, box.half[axis])
                offs = np.arange(-d_in, outside_m + step_m / 2, step_m)
                jobs.append((b, axis, sign, _face_points(box, axis, samples, extent), offs))
    pts, sizes = [], []
    for b, axis, sign, local, offs in jobs:
        box = boxes[b]
        loc = np.repeat(local[None], len(offs), 0)                     # (D, P, 3)
        loc[..., axis] = sign * (box.half[axis] + offs)[:, None]
        world = loc.reshape(-1, 3) @ box.frame.T + box.centre
        if box.floor is not None and axis != box.v:
            low = (world @ box.up) <= box.floor + floor_gap_m
            world = np.where(low[:, None], np.nan, world)
        pts.append(world)
        sizes.append((len(offs), len(local)))
    if not pts:
        return
    pts = np.concatenate(pts)
    valid = np.isfinite(pts).all(1)
    sig = np.full(len(pts), np.nan, np.float32)
    sig[valid] = _density(field, pts[valid], device)
    s0, profiles = 0, []
    for d, p in sizes:
        block = sig[s0:s0 + d * p].reshape(d, p)
        s0 += d * p
        with np.errstate(all="ignore"):
            ok = np.isfinite(block).sum(1) >= max(4, p // 4)
            qs = np.atleast_1d(np.asarray(quantile, float))
            q = np.full((len(qs), d), np.nan)
            if ok.any():
                q[:, ok] = np.nanquantile(block[ok], qs, axis=1)
        profiles.append(q)
    moves = []
    for (b, axis, sign, _, offs), prof in zip(jobs, profiles):
        xs = [x for x in (_half_peak_crossing(offs, pq) for pq in prof) if x is not None]
        if xs:
            moves.append((b, axis, sign, max(xs)))
    for b, axis, sign, x in moves:       # all faces measured on the same boxes, then moved
        boxes[b].shift_face(axis, sign, x)
