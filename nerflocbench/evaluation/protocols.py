"""The three scoring protocols of ``docs/EVALUATION.md`` and :func:`evaluate`, which scores
boxes.

Protocols (names are what every output carries in ``"protocol"``):

* ``ranked`` (default, the leaderboard's): per class, predictions over all views ranked by
  score; best box = same-class, same-view gt box with the highest IoU; TP iff IoU >= t and the
  box is not yet matched at t; ignored gt boxes are not counted and predictions whose best box
  is ignored are dropped; thresholds 0.1, 0.2, ..., 0.9; Average = mean of the nine mAPs.
* ``nerfloc-paper``: the same with TP iff IoU > t (strictly), thresholds
  0.1, 0.2, 0.25, 0.3, 0.4, ..., 0.9 (ten); Average = mean of those ten.
* ``objectron``: the public Objectron evaluator (``docs/EVALUATION.md``), per class and in
  dataset order, no ranking. A view takes part only if one of its gt boxes of the class has
  visibility > 0.1 and its centre in front of the camera and strictly inside the image; a
  view that does not take part adds nothing (neither its predictions nor its boxes). In a
  taking-part view each prediction is matched to the same-class gt box whose 8 projected
  corners (centre excluded) are nearest in the Frobenius norm of the 8 x 2 difference (pixels;
  ties: the first box; several predictions may match one box); a matched box with visibility
  < 0.1 makes it a miss, otherwise it is a hit iff its 3D IoU with that box >= t. The view
  adds one PR point (:func:`~nerflocbench.evaluation.ap.objectron_matches`) and ALL its gt
  boxes of the class to the instance count. Thresholds 0.1, ..., 0.9. The ranked protocols'
  ignore rule (drop predictions whose best box is ignored) does not apply; ``gt_ignore`` only
  stands in for the centre test when a record lacks the geometry for it (see
  :func:`evaluate`). The one deviation from the public rules: a box matched by several
  predictions of its view is hit at most once, by its match of highest IoU (the first in the
  view among equal IoUs); the others are misses, and ``duplicates`` counts those the public
  evaluator would have counted as hits at the lowest threshold. Without it a file with each
  box copied 10 times would score ten times its AP and recall; with it every hit is a
  distinct object, so recall and AP stay in [0, 1], and a file with at most one prediction
  per object scores exactly as under the public rules.

In all three, mAP@t = mean AP over the classes that have (counted) ground truth in the split;
classes with predictions but no such ground truth are listed with ``None`` and left out. In
the ranked two a box is matched at most once per threshold, so there too TP <= counted gt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from nerflocbench.evaluation.ap import (
    ClassMatches,
    EvaluationError,
    PRCurve,
    accumulate_matches,
    objectron_matches,
    ranked_matches,
    select_best_gt,
    summarise_curve,
)

__all__ = [
    "Protocol",
    "PROTOCOLS",
    "PROTOCOL_NAMES",
    "RANKED_THRESHOLDS",
    "PAPER_THRESHOLDS",
    "OBJECTRON_THRESHOLDS",
    "get_protocol",
    "threshold_key",
    "Evaluation",
    "Accumulation",
    "evaluate_matches",
    "accumulate",
    "summarise",
    "evaluate",
]

RANKED_THRESHOLDS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
PAPER_THRESHOLDS: tuple[float, ...] = (0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
OBJECTRON_THRESHOLDS: tuple[float, ...] = RANKED_THRESHOLDS

#: Visibility threshold of the public Objectron evaluator (fraction): a gt box helps its view
#: take part iff its visibility is > this; a prediction matched to a box whose visibility is
#: < this is a miss.
OBJECTRON_VISIBILITY_THRESHOLD = 0.1


@dataclass(frozen=True)
class Protocol:
    """One scoring protocol: ``name``, default ``thresholds``, ``strict`` (TP iff IoU > t
    rather than >= t), ``ranked`` (confidence-ranked VOC matching vs the Objectron sequence),
    ``uses_ignore`` (whether the ranked protocols' gt ignore rule applies: ignored boxes not
    counted, predictions whose best box is ignored dropped; ``objectron`` has its own
    taking-part rule instead)."""

    name: str
    thresholds: tuple[float, ...]
    strict: bool
    ranked: bool
    uses_ignore: bool


PROTOCOLS: dict[str, Protocol] = {
    "ranked": Protocol("ranked", RANKED_THRESHOLDS, strict=False, ranked=True, uses_ignore=True),
    "nerfloc-paper": Protocol("nerfloc-paper", PAPER_THRESHOLDS, strict=True, ranked=True,
                              uses_ignore=True),
    "objectron": Protocol("objectron", OBJECTRON_THRESHOLDS, strict=False, ranked=False,
                          uses_ignore=False),
}
#: The protocol names, in :data:`PROTOCOLS`' order: the one list that the command line's
#: ``--protocol`` choices, the scorer and the tests read.
PROTOCOL_NAMES: tuple[str, ...] = tuple(PROTOCOLS)


def get_protocol(name: str) -> Protocol:
    """The :class:`Protocol` called ``name`` (``ranked``, ``nerfloc-paper``, ``objectron``)."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise EvaluationError(
            f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}") from None


def threshold_key(t: float) -> str:
    """Dictionary key of a threshold: the shortest decimal, ``0.1 -> "0.1"``, ``0.25 -> "0.25"``."""
    return format(float(t), "g")


# --------------------------------------------------------------------------------------------
# input records
# --------------------------------------------------------------------------------------------
@dataclass
class _View:
    gt: np.ndarray | None  # (G, K, 3) or None when the record gives "ious"
    gt_cat: list[str]
    gt_ign: np.ndarray  # (G,) bool
    pred: np.ndarray | None  # (P, K, 3)
    pred_cat: list[str]
    scores: np.ndarray | None  # (P,)
    ious: np.ndarray | None  # (P, G) precomputed, optional
    gt_2d: np.ndarray | None  # (G, K', 2)
    pred_2d: np.ndarray | None  # (P, K', 2)
    gt_vis: np.ndarray | None = None  # (G,) visibility fractions (objectron only)
    gt_centre_ok: np.ndarray | None = None  # (G,) bool centre in front and inside (objectron)


def _boxes(value, what: str, index: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 8, 3)
    if arr.ndim != 3 or arr.shape[1] not in (8, 9) or arr.shape[2] != 3:
        raise EvaluationError(f"view {index}: {what} must be (N, 8|9, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise EvaluationError(f"view {index}: {what} contains NaN or inf")
    return arr


def _labels(value, n: int, what: str, index: int) -> list[str]:
    if value is None:
        labels = []
    else:
        labels = [str(x) for x in np.asarray(value, dtype=object).reshape(-1)]
    if len(labels) != n:
        raise EvaluationError(f"view {index}: {len(labels)} {what} for {n} boxes")
    return labels


def _reshape(arr: np.ndarray, shape: tuple, what: str, index: int) -> np.ndarray:
    try:
        return arr.reshape(shape)
    except ValueError:
        raise EvaluationError(
            f"view {index}: {what} has shape {arr.shape}, expected {shape}") from None


def _project(corners: np.ndarray, k) -> np.ndarray:
    from nerflocbench.geometry.cameras import project

    return project(corners, np.asarray(k, dtype=np.float64))


def _centres_inside(gt: np.ndarray, k, height, width) -> np.ndarray:
    """(G,) bool: the centre of each gt box (G, 8|9, 3) (keypoint 0 if there are 9, else the
    mean of the 8 corners; OpenCV camera frame, metres) is in front of the camera (z > 0) and
    projects with K (3, 3) (pixels) strictly inside the ``width`` x ``height`` image (pixels):
    u / width and v / height both in the open interval (0, 1)."""
    centre = gt[:, 0] if gt.shape[1] == 9 else gt.mean(axis=1)  # (G, 3)
    front = centre[:, 2] > 0
    z = np.where(front, centre[:, 2], 1.0)  # avoid dividing by 0 for boxes behind
    uv = _project(np.concatenate([centre[:, :2], z[:, None]], axis=1), k)  # (G, 2) px
    nu, nv = uv[:, 0] / float(width), uv[:, 1] / float(height)
    return front & (nu > 0) & (nu < 1) & (nv > 0) & (nv < 1)


def _objectron_gt(rec: Mapping[str, Any], gt: np.ndarray, ign: np.ndarray, n_gt: int,
                  index: int) -> tuple[np.ndarray, np.ndarray]:
    """(visibility (G,), centre_ok (G,) bool) of a view's gt boxes for protocol ``objectron``.

    Visibility: the record's ``gt_visibility`` (G,) fractions, 1 for every box when absent.
    Centre test: computed by :func:`_centres_inside` when the record has ``gt_corners``,
    ``K``, ``height`` and ``width``; otherwise ``~gt_ignore`` (the ignore mask marks exactly
    the boxes whose centre is behind the camera or projects outside the image)."""
    vis = rec.get("gt_visibility")
    if vis is None:
        vis = np.ones(n_gt)
    else:
        vis = np.asarray(vis, dtype=np.float64).reshape(-1)
        if vis.size != n_gt:
            raise EvaluationError(
                f"view {index}: gt_visibility has {vis.size} entries for {n_gt} boxes")
        if not np.all(np.isfinite(vis)):
            raise EvaluationError(f"view {index}: gt_visibility contains NaN or inf")
    if (n_gt and "gt_corners" in rec and rec.get("K") is not None
            and rec.get("height") is not None and rec.get("width") is not None):
        h, w = float(rec["height"]), float(rec["width"])
        if not (h > 0 and w > 0):
            raise EvaluationError(f"view {index}: image size {w} x {h} must be positive")
        centre_ok = _centres_inside(gt, rec["K"], h, w)
    else:
        centre_ok = ~ign
    return vis, centre_ok


def _parse_view(rec: Mapping[str, Any], index: int, protocol: Protocol) -> _View:
    ious = rec.get("ious")
    gt = _boxes(rec.get("gt_corners", np.zeros((0, 8, 3))), "gt_corners", index)
    pred = _boxes(rec.get("pred_corners", np.zeros((0, 8, 3))), "pred_corners", index)
    n_gt, n_pred = gt.shape[0], pred.shape[0]
    if ious is not None:
        ious = np.asarray(ious, dtype=np.float64)
        if "gt_corners" not in rec:
            n_gt = ious.shape[1] if ious.ndim == 2 else 0
        if "pred_corners" not in rec:
            n_pred = ious.shape[0] if ious.ndim == 2 else 0
        ious = _reshape(ious, (n_pred, n_gt), "ious", index)
        if np.isnan(ious).any():
            raise EvaluationError(f"view {index}: ious contains NaN")
    gt_cat = _labels(rec.get("gt_categories"), n_gt, "gt_categories", index)
    pred_cat = _labels(rec.get("pred_categories"), n_pred, "pred_categories", index)
    ign = rec.get("gt_ignore")
    ign = np.zeros(n_gt, bool) if ign is None else np.asarray(ign, dtype=bool).reshape(-1)
    if ign.size != n_gt:
        raise EvaluationError(f"view {index}: gt_ignore has {ign.size} entries for {n_gt} boxes")
    scores = rec.get("pred_scores")
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if scores.size != n_pred:
            raise EvaluationError(f"view {index}: {scores.size} scores for {n_pred} predictions")
    elif protocol.ranked and n_pred:
        raise EvaluationError(f"view {index}: protocol {protocol.name!r} needs pred_scores")
    gt_2d = pred_2d = gt_vis = centre_ok = None
    if not protocol.ranked:
        gt_vis, centre_ok = _objectron_gt(rec, gt, ign, n_gt, index)
    if not protocol.ranked and n_pred and n_gt:
        if rec.get("gt_2d") is not None and rec.get("pred_2d") is not None:
            gt_2d = _reshape(np.asarray(rec["gt_2d"], np.float64), (n_gt, -1, 2), "gt_2d", index)
            pred_2d = _reshape(np.asarray(rec["pred_2d"], np.float64), (n_pred, -1, 2),
                               "pred_2d", index)
            for what, arr in (("gt_2d", gt_2d), ("pred_2d", pred_2d)):
                if arr.shape[1] not in (8, 9):
                    raise EvaluationError(
                        f"view {index}: {what} needs 8 or 9 keypoints, got {arr.shape[1]}")
        elif rec.get("K") is not None and "gt_corners" in rec and "pred_corners" in rec:
            gt_2d, pred_2d = _project(gt, rec["K"]), _project(pred, rec["K"])
        else:
            raise EvaluationError(
                f"view {index}: protocol 'objectron' needs gt_2d and pred_2d, or K")
    return _View(gt if "gt_corners" in rec else None, gt_cat, ign,
                 pred if "pred_corners" in rec else None, pred_cat, scores, ious, gt_2d, pred_2d,
                 gt_vis, centre_ok)


# --------------------------------------------------------------------------------------------
# IoU
# --------------------------------------------------------------------------------------------
def _fill_ious(parsed: list[_View], class_list: list[str]) -> None:
    """Set ``view.ious`` (P, G) for every view that has none, with
    :func:`~nerflocbench.evaluation.ious.pair_ious` restricted to the scored classes (entries
    of different classes, or of classes not scored, are 0 and never read)."""
    from nerflocbench.evaluation.ious import pair_ious

    todo = [v for v in parsed if v.ious is None]
    records = []
    for v in todo:
        if len(v.pred_cat) and len(v.gt_cat) and (v.pred is None or v.gt is None):
            raise EvaluationError("a view needs pred_corners and gt_corners (or ious)")
        records.append({"pred_corners": v.pred, "pred_categories": v.pred_cat,
                        "gt_corners": v.gt, "gt_categories": v.gt_cat})
    for v, m in zip(todo, pair_ious(records, classes=class_list)):
        v.ious = m


def _class_iou(view: _View, pi: np.ndarray, gi: np.ndarray) -> np.ndarray:
    """(len(pi), len(gi)) IoU of the view's predictions ``pi`` with its gt boxes ``gi``."""
    if pi.size == 0 or gi.size == 0:
        return np.zeros((pi.size, gi.size))
    return view.ious[np.ix_(pi, gi)]


# --------------------------------------------------------------------------------------------
# evaluate -> accumulate -> summarise
# --------------------------------------------------------------------------------------------
@dataclass
class Evaluation:
    """Phase 1 (:func:`evaluate_matches`): ``matches`` per scored class (in scoring order) as
    the protocol walks them (:class:`~nerflocbench.evaluation.ap.ClassMatches`: true positives
    per step and threshold, counted gt), the ``protocol`` name, the rounded ``thresholds`` and
    ``num_views``."""

    protocol: str
    thresholds: tuple[float, ...]
    num_views: int
    matches: dict[str, ClassMatches]


@dataclass
class Accumulation:
    """Phase 2 (:func:`accumulate`): one precision and one recall array per class and
    threshold (``curves``: :class:`~nerflocbench.evaluation.ap.PRCurve` per class), with the
    ``protocol``, ``thresholds`` and ``num_views`` of its :class:`Evaluation`."""

    protocol: str
    thresholds: tuple[float, ...]
    num_views: int
    curves: dict[str, PRCurve]

    def pr_curves(self) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
        """``{class: {threshold key: (recall (N,), precision (N,))}}`` of the classes with
        counted ground truth (those in the mean); ``compute_ap(recall, precision)`` is the
        class's AP at that threshold."""
        keys = [threshold_key(t) for t in self.thresholds]
        return {cls: {k: (c.recall[j], c.precision[j]) for j, k in enumerate(keys)}
                for cls, c in self.curves.items() if c.num_gt > 0}


def _mean(values: Iterable[float]) -> float | None:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(vals)) if vals else None


def _none_if_nan(x: float) -> float | None:
    return None if x is None or math.isnan(x) else float(x)


def _thresholds(proto: Protocol, thresholds: Sequence[float] | None) -> tuple[float, ...]:
    # rounded to 10 decimals, so that computed thresholds (np.arange(0.1, 1, 0.1) gives
    # 0.30000000000000004) are the same doubles as the literals 0.3, ... an IoU is compared to
    thr = tuple(round(float(t), 10)
                for t in (proto.thresholds if thresholds is None else thresholds))
    if not thr or any(not (0.0 < t <= 1.0) for t in thr):
        raise EvaluationError(f"thresholds must be in (0, 1], got {list(thr)}")
    keys = [threshold_key(t) for t in thr]
    if len(set(keys)) != len(keys):
        raise EvaluationError(f"duplicate thresholds {keys}")
    return thr


def evaluate_matches(views: Sequence[Mapping[str, Any]], protocol: str = "ranked",
                     thresholds: Sequence[float] | None = None,
                     classes: Sequence[Any] | None = None) -> Evaluation:
    """Phase 1: the matches of every class at every threshold (arguments as for
    :func:`evaluate`)."""
    proto = get_protocol(protocol)
    thr = _thresholds(proto, thresholds)
    parsed = [_parse_view(rec, i, proto) for i, rec in enumerate(views)]
    if classes is None:
        seen = set()
        for v in parsed:
            seen.update(v.gt_cat)
            seen.update(v.pred_cat)
        class_list = sorted(seen)
    else:
        class_list = list(dict.fromkeys(str(c) for c in classes))

    _fill_ious(parsed, class_list)
    walk = _ranked_class if proto.ranked else _objectron_class
    matches = {cls: walk(parsed, cls, thr, proto) for cls in class_list}
    return Evaluation(proto.name, thr, len(parsed), matches)


def accumulate(evaluation: Evaluation) -> Accumulation:
    """Phase 2: the PR points of every class and threshold
    (:func:`~nerflocbench.evaluation.ap.accumulate_matches`)."""
    return Accumulation(evaluation.protocol, evaluation.thresholds, evaluation.num_views,
                        {cls: accumulate_matches(m) for cls, m in evaluation.matches.items()})


def summarise(accumulation: Accumulation) -> dict:
    """Phase 3: AP and recall per class (:func:`~nerflocbench.evaluation.ap.summarise_curve`),
    their means and the counts: the dict :func:`evaluate` returns."""
    thr = accumulation.thresholds
    keys = [threshold_key(t) for t in thr]
    per_class: dict[str, dict[str, float | None]] = {}
    per_class_recall: dict[str, dict[str, float | None]] = {}
    per_class_num_gt: dict[str, int] = {}
    num_ignored = 0
    num_pred = 0
    num_dup = 0
    for cls, curve in accumulation.curves.items():
        res = summarise_curve(curve)
        per_class[cls] = {k: _none_if_nan(a) for k, a in zip(keys, res.ap)}
        per_class_recall[cls] = {k: _none_if_nan(r) for k, r in zip(keys, res.recall)}
        per_class_num_gt[cls] = curve.num_gt
        num_ignored += curve.num_ignored
        num_pred += curve.num_predictions
        num_dup += curve.num_duplicates

    class_list = list(accumulation.curves)
    in_mean = [c for c in class_list if per_class_num_gt[c] > 0]
    m_ap = {k: _mean(per_class[c][k] for c in in_mean) for k in keys}
    m_rec = {k: _mean(per_class_recall[c][k] for c in in_mean) for k in keys}
    average = None if any(v is None for v in m_ap.values()) else float(np.mean(list(m_ap.values())))
    return {
        "protocol": accumulation.protocol,
        "thresholds": list(thr),
        "mAP": m_ap,
        "average": average,
        "per_class": per_class,
        "recall": m_rec,
        "per_class_recall": per_class_recall,
        "num_views": accumulation.num_views,
        "num_gt": int(sum(per_class_num_gt.values())),
        "num_gt_ignored": int(num_ignored),
        "num_predictions": int(num_pred),
        "duplicates": int(num_dup),
        "per_class_num_gt": per_class_num_gt,
        "classes_in_mean": in_mean,
    }


def evaluate(views: Sequence[Mapping[str, Any]], protocol: str = "ranked",
             thresholds: Sequence[float] | None = None,
             classes: Sequence[Any] | None = None) -> dict:
    """Score predicted boxes against ground truth over a split, with one protocol.

    Args:
        views: per-view records, in dataset order, each a mapping with
            ``gt_corners`` (G, 8|9, 3) gt keypoints (Objectron order; a leading centre is
            allowed), camera frame of the view, metres; ``gt_categories`` (G,) labels;
            ``gt_ignore`` (G,) bool, optional (default all False): gt whose centre is behind
            the camera or projects outside the image; ``pred_corners`` (P, 8|9, 3) predicted
            keypoints already fitted to true boxes, same frame and units;
            ``pred_categories`` (P,); ``pred_scores`` (P,) confidences (ranked protocols);
            for ``objectron`` either ``gt_2d`` (G, K, 2) and ``pred_2d`` (P, K, 2) projected
            keypoints in pixels (K = 8 or 9; only the last 8, the corners, are compared), or
            ``K`` (3, 3) OpenCV intrinsics (pixels) used to project the keypoints (OpenCV
            camera axes, z forward); optional ``gt_visibility`` (G,) fractions (default 1 for
            every box); optional ``height`` and ``width`` (pixels) of the image: with
            ``gt_corners`` and ``K`` they decide whether a box's centre (keypoint 0 of 9, else
            the mean of the corners) is in front of the camera (z > 0) and strictly inside the
            image (normalised coordinates in (0, 1)); without them ``~gt_ignore`` is used for
            that test. Optional ``ious`` (P, G): IoUs already computed (then the corners may
            be left out). Labels are compared as ``str``.
        protocol: ``ranked``, ``nerfloc-paper`` or ``objectron``.
        thresholds: IoU thresholds overriding the protocol's (fractions in (0, 1]; rounded
            to 10 decimals).
        classes: restrict scoring to these classes (others' boxes are left out); default:
            every class seen in gt or predictions, sorted.

    Returns:
        dict with ``protocol``; ``thresholds`` (list of floats); ``mAP`` {key: fraction or
        None}, keys from :func:`threshold_key` ("0.1", "0.25"); ``average`` (mean of the mAPs
        over the thresholds); ``per_class`` {class: {key: AP or None}}; ``recall`` {key: mean
        final recall over the classes in the mean}; ``per_class_recall``; ``num_views``;
        ``num_gt`` (counted gt boxes of the scored classes: non-ignored ones for the ranked
        protocols; for ``objectron`` every box of the class in the views that take part for
        that class); ``num_gt_ignored`` (the others: ignored boxes, resp. the class's boxes
        in views that do not take part); ``num_predictions`` (every prediction of the scored
        classes, also those dropped or in views that do not take part);
        ``duplicates`` (``objectron``: the predictions that the public evaluator would count
        as further hits on a box another prediction of their view already hits, at the lowest
        threshold, each scored as a miss here; 0 for the ranked protocols, which match one to
        one); ``per_class_num_gt``; ``classes_in_mean``. AP and recall are fractions in
        [0, 1] under every protocol.

    The three phases: :func:`evaluate_matches`, :func:`accumulate`, :func:`summarise`.
    IoUs (same-class pairs only) are computed with
    :func:`~nerflocbench.evaluation.ious.pair_ious` for records without ``ious``: pairs whose
    bounding spheres are apart are 0, the rest go to the exact ``iou_3d`` in one batch.
    Score ties (ranked protocols) are walked in view order, then in order within the view.
    """
    return summarise(accumulate(evaluate_matches(views, protocol, thresholds, classes)))


def _indices(labels: list[str], cls: str) -> np.ndarray:
    return np.asarray([i for i, c in enumerate(labels) if c == cls], dtype=np.int64)


def ranked_predictions(parsed: list[_View], cls: str, proto: Protocol) -> dict:
    """What the ranked walk of class ``cls`` reads of the views, in view order: each
    prediction's ``scores`` (K,), ``best_iou`` (K,) with its best box, that box's ``best_gt``
    index among the views' boxes of the class (-1: none) and whether it is ``dropped`` (its
    best box ignored), with the counted boxes ``num_gt``, the ignored ``num_ignored`` and all
    the class's boxes ``num_boxes``. Every prediction is decided within its view, so the
    bootstrap (:mod:`.bootstrap`) takes these per clip and merges them."""
    scores, best_iou, best_gt, dropped = [], [], [], []
    offset = n_gt = n_ign = 0
    for v in parsed:
        pi, gi = _indices(v.pred_cat, cls), _indices(v.gt_cat, cls)
        ign = v.gt_ign[gi] if proto.uses_ignore else np.zeros(gi.size, bool)
        n_gt += int(gi.size - ign.sum())
        n_ign += int(ign.sum())
        if pi.size:
            best, b_iou, b_ign = select_best_gt(_class_iou(v, pi, gi), ign)
            scores.append(v.scores[pi])
            best_iou.append(b_iou)
            best_gt.append(np.where(best >= 0, best + offset, -1))
            dropped.append(b_ign)
        offset += gi.size
    cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))
    return {"scores": cat(scores, np.float64), "best_iou": cat(best_iou, np.float64),
            "best_gt": cat(best_gt, np.int64), "dropped": cat(dropped, bool),
            "num_gt": n_gt, "num_ignored": n_ign, "num_boxes": offset}


def _ranked_class(parsed: list[_View], cls: str, thr, proto: Protocol) -> ClassMatches:
    """The ranked walk of one class over the split (:func:`~.ap.ranked_matches`), with its
    counts: counted gt, ignored gt, predictions (also the dropped ones)."""
    p = ranked_predictions(parsed, cls, proto)
    m = ranked_matches(p["scores"], p["best_iou"], p["best_gt"], p["num_gt"], thr,
                       dropped=p["dropped"], strict=proto.strict)
    return m._replace(num_ignored=p["num_ignored"], num_predictions=int(p["scores"].size))


def _frobenius_nearest(p2: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """(P,) int64 index of the nearest gt box of each prediction: ``p2`` (P, 8|9, 2) and ``g2``
    (G, 8|9, 2) projected keypoints in pixels; the last 8 (the corners) are compared, the
    distance is the Frobenius norm of the (8, 2) difference, ties go to the lowest index."""
    diff = p2[:, None, -8:, :] - g2[None, :, -8:, :]  # (P, G, 8, 2) px
    dist = np.sqrt(np.sum(diff * diff, axis=(-2, -1)))  # (P, G) px
    return np.argmin(dist, axis=1)  # first minimum


def _objectron_images(parsed: list[_View], cls: str) -> tuple[list[dict], int, int]:
    """The views of class ``cls`` that take part, as the public evaluator walks them:
    (images, gt boxes of the class in views that do not take part, predictions of the class).
    ``images`` is, in dataset order, ``{"ious": (p,) IoU of each prediction with its matched
    box, "matched": (p,) index of that box, "num_gt": int instances}`` per taking-part view
    (rules of :func:`_objectron_class`)."""
    vis_t = OBJECTRON_VISIBILITY_THRESHOLD
    images = []
    n_pred = n_out = 0
    for v in parsed:
        pi, gi = _indices(v.pred_cat, cls), _indices(v.gt_cat, cls)
        n_pred += pi.size
        if gi.size == 0:
            continue  # no gt of the class: the view does not take part
        vis = v.gt_vis[gi]  # (g,)
        if not np.any((vis > vis_t) & v.gt_centre_ok[gi]):
            n_out += gi.size
            continue
        ious = np.zeros(pi.size)
        nearest = np.zeros(pi.size, dtype=np.int64)
        if pi.size:
            nearest = _frobenius_nearest(v.pred_2d[pi], v.gt_2d[gi])  # (p,)
            full = _class_iou(v, pi, gi)  # (p, g)
            ious = np.where(vis[nearest] < vis_t, 0.0, full[np.arange(pi.size), nearest])
        images.append({"ious": ious, "matched": nearest, "num_gt": int(gi.size)})
    return images, n_out, n_pred


def _objectron_class(parsed: list[_View], cls: str, thr, proto: Protocol) -> ClassMatches:
    """The ``objectron`` walk of one class (:func:`~.ap.objectron_matches`), with its counts:
    instances, gt boxes of the class in views that do not take part, predictions of the class.

    Per view, in dataset order (docs/EVALUATION.md, protocol ``objectron``, rules 1-5): the
    view takes part iff one of its gt boxes of ``cls`` has visibility > 0.1 and its centre in
    front of the camera and strictly inside the image (``view.gt_centre_ok``); otherwise it
    adds nothing. In a taking-part view each prediction is matched to the gt box of ``cls``
    nearest by :func:`_frobenius_nearest`; its IoU is that box's (0 if the box's visibility
    is < 0.1); the view adds those IoUs and all its ``cls`` boxes as instances. A box matched
    more than once is hit at most once (the deviation: :func:`~.ap.objectron_matches` with
    ``matched``).
    """
    images, n_out, n_pred = _objectron_images(parsed, cls)
    return objectron_matches(images, thr)._replace(num_ignored=n_out,
                                                   num_predictions=int(n_pred))
