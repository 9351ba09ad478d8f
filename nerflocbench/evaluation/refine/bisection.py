"""Sub-cell bisections on the occupancy threshold (``faces="occupied"``, and the sub-step yaw
``face_yaw``): faces, floor and yaw of boxes after the search."""

from __future__ import annotations

import math

import numpy as np

from .box import RAY_MID, RAY_W, Box, density, ring_points

__all__ = ["bisect_faces", "yaw_from_faces", "bisect_floor"]


def _bisect_offsets(field, boxes: list[Box], cells: list[np.ndarray], crits: list,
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
                ds = offsets[j] + (start[j] - offsets[j]) * RAY_MID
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
        sig[valid] = density(field, pts[valid], device)
        sig = sig.reshape(len(jobs), -1, m_ray)
        if mode == "density":
            jthr = np.array([crits[j[0]].thr for j in jobs])
            return (sig[..., 0] > jthr[:, None]).any(1)
        tau = (sig * RAY_W).sum(-1) * (start - offsets)[:, None]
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


def bisect_faces(field, boxes: list[Box], cells: list[np.ndarray], thr: list,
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


def yaw_from_faces(field, boxes: list[Box], cells: list[np.ndarray], thr: list,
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


def bisect_floor(field, boxes: list[Box], cells: list[np.ndarray], crits: list,
                 samples: int, steps: int, device) -> None:
    """Sub-cell floor height of the boxes resting on a floor; their bottom faces follow it.

    Predicate at height h: more than half of a ``samples``^2 grid of points at height h over
    the ring around the box's footprint (out to 1.6 x its half sizes) is occupied (hit from
    above, for the transmittance criterion)."""
    sel = [b for b, box in enumerate(boxes) if box.on_floor and box.floor is not None]
    if not sel:
        return
    rings = [ring_points(boxes[b], samples, inner=1.0) for b in sel]
    mode = crits[0].mode
    m_ray = 1 if mode == "density" else 8
    top = np.array([boxes[b].floor + 2 * cells[b][boxes[b].v] for b in sel])

    def occupied(heights):
        pts = []
        for j, (b, local, h) in enumerate(zip(sel, rings, heights)):
            box = boxes[b]
            hs = np.array([h]) if m_ray == 1 else h + (top[j] - h) * RAY_MID
            world = local @ box.frame.T + box.centre - box.up * (box.centre @ box.up)
            pts.append((world[:, None, :] + box.up * hs[None, :, None]).reshape(-1, 3))
        sig = density(field, np.concatenate(pts), device)
        out, s0 = [], 0
        for j, (b, local) in enumerate(zip(sel, rings)):
            sg = sig[s0:s0 + len(local) * m_ray].reshape(len(local), m_ray)
            s0 += len(local) * m_ray
            if mode == "density":
                hit = sg[:, 0] > crits[b].thr
            else:
                hit = (sg * RAY_W).sum(1) * (top[j] - heights[j]) >= crits[b].tau0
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
