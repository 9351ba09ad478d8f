"""Faces and floor on their own density profiles (``faces="profile"``, step 7 of
:mod:`nerflocbench.evaluation.refine`): half-peak points of the profiles across each face and
of the floor under each box."""

from __future__ import annotations

import numpy as np

from .box import Box, density, face_points, ring_points

__all__ = ["gap_is_filled", "profile_floor", "profile_faces"]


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


def gap_is_filled(field, box: Box, floor: float, device, *, samples: int = 8,
                  extent: float = 0.6, clearance: float = 0.01, ratio: float = 0.2) -> bool:
    """Whether the column between the floor (+ ``clearance``) and the box's bottom, over
    ``extent`` of its footprint, holds matter: its median sigma is at least ``ratio`` x the
    median of the box's lowest part above its bottom (as high as the gap, at most half the
    box). An object floating above a floor has an empty gap."""
    bottom = box.bottom()
    gap = bottom - floor - clearance
    if gap <= 0:
        return True
    foot = face_points(box, box.v, samples, extent)             # footprint, height 0
    hs_gap = floor + clearance + (np.arange(8) + 0.5) / 8 * gap
    hs_obj = bottom + (np.arange(8) + 0.5) / 8 * min(gap, box.half[box.v])
    base = foot @ box.frame.T + box.centre - box.up * (box.centre @ box.up)
    pts = (base[None] + box.up * np.concatenate([hs_gap, hs_obj])[:, None, None]).reshape(-1, 3)
    sig = density(field, pts, device).reshape(16, -1)
    below, inside = float(np.median(sig[:8])), float(np.median(sig[8:]))
    return inside > 0 and below >= ratio * inside


def profile_floor(field, boxes: list[Box], device, *, samples: int = 24, below_m: float = 0.03,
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
    empty (:func:`gap_is_filled`: the faint, unseen lower part of an object, not air);
    otherwise ``floor`` is kept for the faces but the box does not move.
    """
    jobs = []
    for b, box in enumerate(boxes):
        if not box.ground_ok:
            continue
        height = 2 * box.half[box.v]
        hs = np.arange(-max(below_m, below_frac * height),
                       max(above_m, above_frac * height) + step_m / 2, step_m)
        jobs.append((b, ring_points(box, samples), hs))
    if not jobs:
        return
    pts = []
    for b, local, hs in jobs:
        box = boxes[b]
        base = local @ box.frame.T + box.centre - box.up * (box.centre @ box.up - box.bottom())
        pts.append((base[None] + box.up * hs[:, None, None]).reshape(-1, 3))
    sig = density(field, np.concatenate(pts), device)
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
            box.on_floor = gap_is_filled(field, box, floor, device)
        if box.on_floor:
            box.shift_face(box.v, -1.0, gap)      # gap > 0: the bottom moves down


def profile_faces(field, boxes: list[Box], device, *, samples: int = 12,
                  extent: float = 0.8, quantile: float = 0.75, inside_m: float = 0.03,
                  outside_m: float = 0.02, step_m: float = 0.001, floor_gap_m: float = 0.003
                  ) -> None:
    """Move each face to the half-peak point of its density profile, in place (the bottom of
    a box resting on the floor is left to :func:`profile_floor`).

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
                jobs.append((b, axis, sign, face_points(box, axis, samples, extent), offs))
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
    sig[valid] = density(field, pts[valid], device)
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
