"""IoUs of predicted and ground-truth boxes, per view: the one pairing of the scorer.

:func:`pair_ious` is what :func:`~nerflocbench.evaluation.protocols.evaluate` uses for records
without ``ious`` and what the scoring harness (:mod:`.scoring`) stores in each record before
scoring (plain and, for the symmetric classes, symmetric IoUs).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

__all__ = ["pair_ious", "bounding_spheres"]


def bounding_spheres(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding spheres of boxes (N, 8|9, 3): centres (N, 3) = mean of the 8 corners, radii
    (N,) = distance to the farthest corner, metres."""
    c8 = np.asarray(boxes, dtype=np.float64)[:, -8:, :]
    centre = c8.mean(axis=1)
    return centre, np.linalg.norm(c8 - centre[:, None], axis=-1).max(axis=1)


def pair_ious(records: Sequence[Mapping], symmetric_classes: Sequence[str] = (),
              classes: Sequence[str] | None = None) -> list[np.ndarray]:
    """(P, G) IoU of each prediction with each gt box of the same class, per record.

    Args:
        records: per view, ``pred_corners`` (P, 8|9, 3) (fitted to true boxes), ``gt_corners``
            (G, 8|9, 3), same camera frame, metres; ``pred_categories`` (P,) and
            ``gt_categories`` (G,) labels (compared as given); optionally ``up`` (3,) the
            capture's up direction in that camera frame (a shard's ``views/up``), the
            symmetry axis of the symmetric pairs.
        symmetric_classes: the pairs of these classes use
            :func:`~nerflocbench.geometry.iou.symmetric_iou_3d` (best over 100 turns of the
            prediction about its axis closest to the record's ``up``, or without one to the
            gt box's labelled +y, whatever the labels of the predicted corners) instead of
            :func:`~nerflocbench.geometry.iou.iou_3d`.
        classes: only pairs whose gt box is of one of these classes are computed (None: all).

    Returns:
        one (P, G) float64 array per record, IoUs in [0, 1]. Pairs of different classes, of
        classes left out, and pairs whose bounding spheres (:func:`bounding_spheres`) do not
        meet are 0 (they cannot overlap). The other pairs of all records go to the exact IoU
        in one batched call (one more for the symmetric pairs).
    """
    from ..geometry.iou import iou_3d, symmetric_iou_3d

    sym = set(symmetric_classes)
    wanted = None if classes is None else set(classes)
    out, jobs = [], []
    for k, r in enumerate(records):
        pc, gc = r["pred_categories"], r["gt_categories"]
        m = np.zeros((len(pc), len(gc)))
        out.append(m)
        if not len(pc) or not len(gc):
            continue
        pred = np.asarray(r["pred_corners"], np.float64)[:, -8:]
        gt = np.asarray(r["gt_corners"], np.float64)[:, -8:]
        same = np.asarray(pc, dtype=object)[:, None] == np.asarray(gc, dtype=object)[None, :]
        if wanted is not None:
            same &= np.asarray([c in wanted for c in gc], dtype=bool)[None, :]
        ca, ra = bounding_spheres(pred)
        cb, rb = bounding_spheres(gt)
        dist = np.linalg.norm(ca[:, None] - cb[None], axis=-1)  # (P, G) metres
        rows, cols = np.nonzero(same & (dist < (ra[:, None] + rb[None]) * (1 + 1e-9)))
        if rows.size:
            is_sym = np.asarray([gc[c] in sym for c in cols], dtype=bool)
            jobs.append((k, rows, cols, is_sym, pred, gt))
    ups = [None if r.get("up") is None else np.asarray(r["up"], np.float64).reshape(3)
           for r in records]
    for want_sym in (False, True):
        sel = [(k, r[s == want_sym], c[s == want_sym], p, g) for k, r, c, s, p, g in jobs]
        sel = [j for j in sel if j[1].size]
        if not sel:
            continue
        a = np.concatenate([p[r] for _, r, _, p, _ in sel])
        b = np.concatenate([g[c] for _, _, c, _, g in sel])
        if not want_sym:
            values = iou_3d(a, b)
        elif all(ups[k] is None for k, *_ in sel):
            values = symmetric_iou_3d(a, b)
        else:                                  # NaN: no up known, the gt's +y is used
            up = np.concatenate([np.tile(np.full(3, np.nan) if ups[k] is None else ups[k],
                                         (r.size, 1)) for k, r, *_ in sel])
            values = symmetric_iou_3d(a, b, up=up)
        values = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
        values = np.nan_to_num(values, nan=0.0)
        start = 0
        for k, r, c, _, _ in sel:
            out[k][r, c] = values[start:start + r.size]
            start += r.size
    return out
