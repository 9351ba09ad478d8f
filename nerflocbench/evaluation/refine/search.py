"""The coarse-to-fine search of one box on a sampled occupancy grid (steps 2-6 of
:mod:`nerflocbench.evaluation.refine`): floor, connected components, yaw, extents."""

from __future__ import annotations

import math

import numpy as np

from .box import Box, rodrigues

__all__ = ["search_pass"]


def _floor_level(occ: np.ndarray, local: np.ndarray, box: Box) -> int | None:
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


def search_pass(box: Box, sigma: np.ndarray, local: np.ndarray, cells: np.ndarray, crit,
                ground: bool, yaw_range: float, yaw_step: float, keep_fraction: float,
                keep_inside: float | None = None, gap: float = 0.01,
                yaw_tolerance: float = 0.01) -> bool:
    """One search pass on a sampled grid; updates ``box``; False if nothing was found. The
    object is every component with at least ``keep_fraction`` of the largest count of points
    inside the box, or with at least ``keep_inside`` of its own points inside it."""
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
    big = counts >= max(1, keep_fraction * counts.max())
    if keep_inside is not None:
        sizes = np.bincount(labels.ravel(), minlength=num + 1)[1:]
        big |= (counts >= 1) & (counts >= keep_inside * sizes)
    keep = np.nonzero(big)[0] + 1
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
        f = rodrigues(box.up, ang) @ box.frame
        q = rel @ f[:, hidx]
        area = float(np.prod(q.max(0) - q.min(0) + cells[hidx]))
        areas.append(area)
        angles.append(ang)
    areas = np.asarray(areas)
    ok = np.nonzero(areas <= areas.min() * (1.0 + yaw_tolerance))[0]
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
