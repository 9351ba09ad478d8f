"""Faces no camera saw may not collapse the box (step 8 of
:mod:`nerflocbench.evaluation.refine`, with the capture's cameras).

A capture circles part of an object; the faces turned away from every camera are never
observed, and a fitted field may leave little or no density behind them (a cereal box's far
face is often 5-10x fainter than its near one, or missing). Snapping such a face to the
field's density can collapse the box along that axis (a 6 cm thin side to 1-2 cm). The
field knows nothing there, so the box's size along such an axis may not fall below a
fraction of the size it started with: the unseen face moves out to that size, and the seen
face opposite stays where the field put it.
"""

from __future__ import annotations

import math

import numpy as np

from .box import Box

__all__ = ["face_seen", "hidden_faces", "keep_unseen_faces"]


def face_seen(box: Box, axis: int, sign: float, centres: np.ndarray,
              min_elevation: float) -> bool:
    """Whether some camera centre (C, 3) (world, metres) lies on the outer side of the face
    ``sign`` x ``axis``, at least ``min_elevation`` degrees above its plane (seen from its
    centre)."""
    n = sign * box.frame[:, axis]
    d = centres - (box.centre + n * box.half[axis])
    dist = np.linalg.norm(d, axis=1)
    return bool(np.any(d @ n > math.sin(math.radians(min_elevation)) * np.maximum(dist, 1e-9)))


def hidden_faces(box: Box, centres: np.ndarray, min_elevation: float) -> int:
    """How many of the box's four vertical (side) faces no camera centre (C, 3) sees
    (:func:`face_seen`): faces the field did not measure."""
    return sum(not face_seen(box, axis, sign, centres, min_elevation)
               for axis in range(3) if axis != box.v for sign in (-1.0, 1.0))


def keep_unseen_faces(boxes: list[Box], starts: list[Box], centres: np.ndarray,
                      min_fraction: float = 1.0, min_elevation: float = 10.0) -> list[int]:
    """For each horizontal axis of each box with a face no camera sees (:func:`face_seen`):
    where the box is smaller along it than ``min_fraction`` x the start's size (along the
    start's axis most parallel), the unseen face moves out to that size (with both faces
    unseen, the box also takes the start's centre along the axis). In place; returns the
    number of faces moved per box."""
    moved = []
    for box, start in zip(boxes, starts):
        count = 0
        for axis in range(3):
            if axis == box.v:
                continue           # the bottom is the floor's (step 3), the top seen from above
            a = box.frame[:, axis]
            k = int(np.argmax(np.abs(start.frame.T @ a)))
            least = min_fraction * float(start.half[k])
            seen = [face_seen(box, axis, s, centres, min_elevation) for s in (-1.0, 1.0)]
            if all(seen) or box.half[axis] >= least:
                continue
            if any(seen):
                hidden = -1.0 if seen[1] else 1.0
                box.shift_face(axis, hidden, 2.0 * (least - float(box.half[axis])))
                count += 1
            else:
                box.centre = box.centre + a * float((start.centre - box.centre) @ a)
                box.half = box.half.copy()
                box.half[axis] = least
                count += 2
        moved.append(count)
    return moved
