"""Reference rows: trivial "methods" scored beside every learned one.

- ``prior`` looks at no input. From the benchmark's ``train`` split it takes, per class, the
  mean box in the normalised frame of each training view
  (:func:`nerflocbench.detection.frame.reference_frame`: origin ``(0, 0, (t_0 +
  t_{N-1}) / 2)``, scale ``t_{N-1} - t_0``, from that view's own sample depths ``t``), see
  :func:`prior_boxes`. For a scored view it predicts one box per training class, denormalised
  with that view's ``t``, scored by the class's frequency among the training boxes. Two views
  with equal ``t`` get identical boxes.
- ``gt-snapped`` (called ``oracle`` before; that name is still accepted) is the ground truth
  moved onto the sample grid: each ground-truth box of a scored view translated onto the
  view's sample grid (:func:`snap_to_grid`), correct class, score 1. It is *not* a ceiling:
  snapping moves a box's centre by up to half a sample spacing in depth and half a pixel's
  footprint sideways, which costs small objects their IoU at high thresholds, while a method
  that regresses a box off the grid can do better (a method's AP of a class may exceed this
  row's). It shows what the grid's resolution alone costs a perfect detector that may only
  place boxes on samples.
- ``geometric`` (:mod:`.geometric`) is a classical, non-learned detector over the same samples.

All go through the ordinary harness (:func:`~.scoring.score_predictions`) exactly like a
``predictions.json``; ``metrics["method"]`` is the row's name.

``t`` is always read per view (``t`` of each
:class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset` item, fine stream), never per clip.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from ..errors import NerfLocBenchError
from ..detection.symmetry import HALF_TURNS

__all__ = ["REFERENCE_KINDS", "REFERENCE_ALIASES", "REFERENCE_READS", "BOX_SYMMETRIES", "view_data", "mean_rotation", "prior_boxes",
           "prior_predictions", "snap_to_grid", "oracle_predictions", "reference_predictions",
           "score_reference"]

REFERENCE_KINDS = ("prior", "gt-snapped", "geometric")
#: The splits each reference row reads besides the scored one (the prior's and the geometric
#: detector's class statistics come from ``train``; the detector's thresholds from ``val``).
REFERENCE_READS = {"prior": ("train",), "gt-snapped": (), "geometric": ("train", "val")}
#: Earlier names of reference rows, still accepted (their rows carry the new name).
REFERENCE_ALIASES = {"oracle": "gt-snapped"}

#: (4, 3, 3) the rotations that map a box onto itself with its sizes on the same axes
#: (identity, 180 degrees about local x, y, z): the training's :data:`HALF_TURNS`, one home.
BOX_SYMMETRIES = HALF_TURNS


def view_data(bench_dir: str | os.PathLike, split: str) -> dict[tuple[str, int], dict]:
    """Per view of ``split`` (dataset order, poor fits excluded as the dataset does):
    ``{(clip id, view): {"t": (N,) float64 sample depths of the fine stream, metres,
    "visibility": (O,) float64 gt_visibility}}``, read from each dataset item."""
    from ..dataset.torch_dataset import NeRFLocDataset

    ds = NeRFLocDataset(bench_dir, split, streams=("fine",), modality="D")
    out = {}
    try:
        for i in range(len(ds)):
            item = ds[i]
            out[(item["shard"], int(item["view"]))] = {
                "t": item["t"].double().numpy().reshape(-1),
                "visibility": item["gt_visibility"].double().numpy().reshape(-1)}
    finally:
        ds.close()
    return out


def _frame(t: np.ndarray) -> tuple[np.ndarray, float]:
    """Origin (3,) and scale (float) of the normalised frame of one view's ``t`` (N,), metres
    (:func:`~nerflocbench.detection.frame.reference_frame`, the trainer's rule)."""
    import torch

    from ..detection.frame import reference_frame
    origin, scale = reference_frame(torch.as_tensor(np.asarray(t, np.float64))[None])
    return origin[0].double().numpy(), float(scale[0])


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """Mean (3, 3) of box rotations (K, 3, 3), modulo the box symmetries.

    Each ``R_k`` is first replaced by ``R_k D_k``, ``D_k`` the one of :data:`BOX_SYMMETRIES`
    nearest the first rotation (max ``trace(R_0^T R_k D)``; the first of equals on ties),
    so averaging never blends a box with its own 180-degree twin; the mean of the aligned
    matrices is projected onto SO(3) (polar factor by SVD, det +1).
    """
    rots = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
    cands = rots[:, None] @ BOX_SYMMETRIES[None]                 # (K, 4, 3, 3)
    score = np.einsum("ij,kdij->kd", rots[0], cands)             # trace(R_0^T R_k D)
    aligned = cands[np.arange(len(rots)), score.argmax(axis=1)]
    u, _, vh = np.linalg.svd(aligned.mean(axis=0))
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vh)) or 1.0])
    return u @ fix @ vh


def prior_boxes(bench_dir: str | os.PathLike, split: str = "train") -> dict[str, dict]:
    """The ``prior``'s mean box of each class of ``split``'s counted boxes.

    Counted: not ignored (the scorer's rule) and ``gt_visibility > 0``. Each box is fitted
    (:func:`~nerflocbench.geometry.boxes.box_from_corners`) in the normalised frame of its
    view to (rotation, centre, sizes); the mean box has the mean centre, the mean per-axis
    sizes (axes as stored) and :func:`mean_rotation` of the rotations.

    Returns:
        ``{class: {"corners": (8, 3) normalised corners of the mean box (Objectron order),
        "rotation": (3, 3), "centre": (3,) normalised, "scale": (3,) full sizes, normalised,
        "count": boxes, "score": count / all counted boxes}}``, classes sorted by name.

    Raises:
        NerfLocBenchError: ``split`` has no counted box.
    """
    from ..dataset.bench import Bench
    from ..geometry.boxes import box_from_corners, corners_from_box
    from .ground_truth import load_ground_truth

    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    gt, _ = load_ground_truth(bench_dir, split)
    data = view_data(bench_dir, split)
    per_class: dict[str, list[np.ndarray]] = {}
    for g in gt:
        d = data[(g.shard, g.view)]
        origin, scale = _frame(d["t"])
        keep = ~np.asarray(g.gt_ignore, bool) & (d["visibility"] > 0)
        for c, cat, k in zip(g.gt_corners, g.gt_categories, keep):
            if k:
                per_class.setdefault(cat, []).append((np.asarray(c[1:], np.float64) - origin)
                                                     / scale)
    total = sum(len(v) for v in per_class.values())
    if not total:
        raise NerfLocBenchError(f"{bench_dir}: the prior needs counted boxes in split "
                                f"{split!r} and there are none")
    out = {}
    for cat in sorted(per_class):
        rot, centre, size = box_from_corners(np.stack(per_class[cat]))   # (K, 3, 3), (K, 3)
        r, c, s = mean_rotation(rot), centre.mean(axis=0), size.mean(axis=0)
        out[cat] = {"corners": np.asarray(corners_from_box(r, c, s))[1:], "rotation": r,
                    "centre": c, "scale": s, "count": len(per_class[cat]),
                    "score": len(per_class[cat]) / total}
    return out


def prior_predictions(bench_dir: str | os.PathLike, split: str,
                      prior: dict[str, dict] | None = None,
                      train_split: str = "train") -> list[dict]:
    """Views of ``split`` in the shared predictions format with the prior's boxes: per view,
    one box per class of ``prior`` (default :func:`prior_boxes` of ``train_split``), the
    normalised mean corners denormalised with that view's ``t``, metres; score = the class
    frequency. ``corners`` and ``fitted_corners`` are equal (a similarity of a true box)."""
    from ..dataset.bench import Bench
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    prior = prior_boxes(bench_dir, train_split) if prior is None else prior
    views = []
    for (shard, view), d in view_data(bench_dir, split).items():
        origin, scale = _frame(d["t"])
        boxes = []
        for cat, p in prior.items():
            c = (np.asarray(p["corners"], np.float64) * scale + origin).tolist()
            boxes.append({"corners": c, "fitted_corners": c, "category": cat,
                          "score": float(p["score"])})
        views.append({"shard": shard, "view": view, "boxes": boxes})
    return views


def snap_to_grid(corners: np.ndarray, K: np.ndarray, height: int, width: int,
                 t: np.ndarray) -> np.ndarray:
    """Boxes translated onto a view's sample grid (the ``gt-snapped`` row's rule).

    The centre ``(x, y, z)`` (camera frame; the mean of the 8 corners, the centre of the
    scored box, keypoint 0 up to rounding) moves to the sample depth ``t_k`` nearest ``z``
    (the first on ties) and, at that depth, onto the ray of the pixel centre nearest its
    projection ``(u, v)`` in the fine camera: ``(floor(u) + 0.5, floor(v) + 0.5)``, clamped
    to the H x W grid (columns 0.5 .. W - 0.5, rows 0.5 .. H - 0.5). The new centre is
    ``t_k K^-1 (u', v', 1)``; all 9 keypoints move by the same vector (rotation and sizes
    unchanged). A box whose centre has ``z <= 0`` (no ray reaches it) is left as it is.

    Args:
        corners: (G, 9, 3) keypoints, centre first, metres, camera frame.
        K: (3, 3) fine intrinsics, pixels. height, width: the fine image, pixels.
        t: (N,) the view's sample depths, metres.

    Returns:
        (G, 9, 3) float64 keypoints, metres.
    """
    kp = np.asarray(corners, np.float64).reshape(-1, 9, 3)
    t = np.asarray(t, np.float64).reshape(-1)
    K = np.asarray(K, np.float64)
    centre = kp[:, 1:].mean(axis=1)
    front = centre[:, 2] > 0
    z_new = t[np.abs(centre[:, 2:3] - t[None]).argmin(axis=1)]          # (G,)
    z = np.where(front, centre[:, 2], 1.0)
    uv = (centre / z[:, None]) @ K.T                                    # (G, 3), last = 1
    u = np.clip(np.floor(uv[:, 0]), 0, width - 1) + 0.5
    v = np.clip(np.floor(uv[:, 1]), 0, height - 1) + 0.5
    ray = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T    # (G, 3)
    new = ray / ray[:, 2:3] * z_new[:, None]
    shift = np.where(front[:, None], new - centre, 0.0)
    return kp + shift[:, None, :]


def oracle_predictions(bench_dir: str | os.PathLike, split: str,
                       ground_truth=None) -> list[dict]:
    """Views of ``split`` in the shared predictions format (the ``gt-snapped`` row): every gt
    box of the view (also ignored ones) through :func:`snap_to_grid` with the view's ``t``, fine ``K`` and H x W,
    its own class, score 1.0; ``corners`` = ``fitted_corners`` = the 8 moved corners."""
    from ..dataset.bench import Bench
    from .ground_truth import load_ground_truth

    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    gt, _ = ground_truth if ground_truth is not None else load_ground_truth(bench_dir, split)
    data = view_data(bench_dir, split)
    views = []
    for g in gt:
        moved = snap_to_grid(g.gt_corners, g.K, g.height, g.width,
                             data[(g.shard, g.view)]["t"])
        boxes = [{"corners": c[1:].tolist(), "fitted_corners": c[1:].tolist(),
                  "category": cat, "score": 1.0} for c, cat in zip(moved, g.gt_categories)]
        views.append({"shard": g.shard, "view": g.view, "boxes": boxes})
    return views


def _check_kind(kind: str) -> str:
    """``kind`` under its current name (:data:`REFERENCE_ALIASES`); an unknown one is a
    one-line error."""
    kind = REFERENCE_ALIASES.get(kind, kind)
    if kind not in REFERENCE_KINDS:
        raise NerfLocBenchError(f"unknown reference {kind!r}; choose one of "
                                f"{', '.join(REFERENCE_KINDS)}")
    return kind


def reference_predictions(bench_dir: str | os.PathLike, split: str, kind: str,
                          ground_truth=None) -> list[dict]:
    """Predictions (``[{"shard", "view", "boxes": [{"corners", "fitted_corners",
    "category", "score"}]}]``, the format of
    :func:`~nerflocbench.evaluation.predictions.write_predictions`) of reference ``kind``
    (:data:`REFERENCE_KINDS`; ``geometric`` with its thresholds chosen on ``val``) for every
    view of ``split``."""
    from ..dataset.bench import Bench
    kind = _check_kind(kind)
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    if kind == "prior":
        return prior_predictions(bench_dir, split)
    if kind == "geometric":
        from .geometric import choose_geometric, geometric_predictions
        return geometric_predictions(bench_dir, split, choose_geometric(bench_dir, "val")[0])
    return oracle_predictions(bench_dir, split, ground_truth)


def score_reference(bench_dir: str | os.PathLike, split: str = "test-scenes", kind: str = "prior",
                    protocol: str = "ranked", *, symmetric: bool = False,
                    top_k: int | None = None, thresholds: Sequence[float] | None = None,
                    refine: bool = False):
    """:func:`reference_predictions` scored by :func:`~.scoring.score_predictions` (same
    options); ``metrics["method"]`` = ``kind``; for ``prior`` ``train_manifest_hash`` = the
    benchmark's (the prior is fitted on its ``train`` split). Returns a ``ScoreResult``."""
    from ..dataset.bench import Bench
    from .protocols import get_protocol
    from .ground_truth import load_ground_truth
    from .metadata import run_metadata
    from .scoring import score_predictions

    kind = _check_kind(kind)
    get_protocol(protocol)
    if kind == "geometric":
        from .geometric import score_geometric
        if top_k is not None or thresholds is not None:
            raise NerfLocBenchError("the geometric row keeps its own top boxes and the "
                                    "protocol's thresholds; give neither top_k nor thresholds")
        return score_geometric(bench_dir, split, protocol=protocol, symmetric=symmetric,
                               refine=refine)
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    gt = load_ground_truth(bench_dir, split)
    views = reference_predictions(bench_dir, split, kind, ground_truth=gt)
    meta = run_metadata()
    meta["method"] = kind
    if kind == "prior":
        meta["train_manifest_hash"] = gt[1]["manifest_hash"]
    return score_predictions(views, bench_dir, split, protocol, symmetric=symmetric,
                             top_k=top_k, thresholds=thresholds, refine=refine,
                             metadata=meta, source=f"{kind} reference", ground_truth=gt)
