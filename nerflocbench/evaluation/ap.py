"""Average precision: the all-point interpolation and the two ways of tracing a PR curve.

Everything here works on IoU values that the caller has already computed, so it does not
depend on the geometry module (:mod:`nerflocbench.evaluation.protocols` computes the IoUs).

Scoring runs in three phases, as COCOeval does; per class:

1. *evaluate* - the protocol's walk as counts per step (:class:`ClassMatches`):
   :func:`ranked_matches` (protocols ``ranked`` and ``nerfloc-paper``: predictions ranked by
   confidence, each matched to its best ground-truth box - :func:`select_best_gt` - one to one
   per threshold, VOC style; one step per prediction) or :func:`objectron_matches` (protocol
   ``objectron``: no ranking, one step per image in dataset order; an object matched by
   several predictions of its image is one hit, the others misses - the toolkit's one
   deviation from the public evaluator);
2. *accumulate* - :func:`accumulate_matches`: one precision and one recall array per
   threshold (:class:`PRCurve`, the points of the PR curve);
3. *summarise* - :func:`summarise_curve`: AP (:func:`compute_ap`, the VOC 2010+ all-point
   interpolation) and final recall per threshold (:class:`ClassAP`).

:func:`objectron_sequence_ap`, :func:`ranked_ap_from_matches` and :func:`ranked_class_ap` run
the three phases of one class in one call.

IoUs are dimensionless fractions in [0, 1]; AP and recall are fractions in [0, 1] (never
percentages). See ``docs/EVALUATION.md`` for the written protocols.
"""

from __future__ import annotations

from typing import Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from nerflocbench.errors import NerfLocBenchError

__all__ = [
    "EvaluationError",
    "ClassAP",
    "ClassMatches",
    "PRCurve",
    "compute_ap",
    "ranked_matches",
    "objectron_matches",
    "keep_best_match",
    "accumulate_matches",
    "summarise_curve",
    "objectron_sequence_ap",
    "select_best_gt",
    "ranked_ap_from_matches",
    "ranked_class_ap",
]


class EvaluationError(NerfLocBenchError, ValueError):
    """Bad input to the scorer (shapes that disagree, NaN scores, unknown protocol...)."""


# --------------------------------------------------------------------------------------------
# interpolation
# --------------------------------------------------------------------------------------------
def compute_ap(recall, precision) -> float:
    """All-point (VOC 2010+) interpolated average precision of one PR curve.

    Args:
        recall: (N,) recall after each step of the walk, fractions (non-decreasing in a real
            walk; not checked). N may be 0.
        precision: (N,) precision at the same steps, fractions.

    Returns:
        AP as a fraction: with the sentinels recall 0 / precision 0 prepended and recall 1 /
        precision 0 appended, precision is made non-increasing from the right (running maximum
        taken from the end), and AP = sum over the indices i where recall changes
        (r[i+1] != r[i]) of (r[i+1] - r[i]) * p[i+1]. The terms are summed with ``np.sum``.
        An empty curve gives 0.
    """
    r = np.asarray(recall, dtype=np.float64).reshape(-1)
    p = np.asarray(precision, dtype=np.float64).reshape(-1)
    if r.shape != p.shape:
        raise EvaluationError(f"recall {r.shape} and precision {p.shape} differ in length")
    mrec = np.concatenate(([0.0], r, [1.0]))
    mpre = np.concatenate(([0.0], p, [0.0]))
    # make precision non-increasing from the right: p[i] = max(p[i:])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    change = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[change + 1] - mrec[change]) * mpre[change + 1]))


# --------------------------------------------------------------------------------------------
# the three phases of one class
# --------------------------------------------------------------------------------------------
class ClassMatches(NamedTuple):
    """Phase 1 (*evaluate*) of one class: the protocol's walk as counts per step.

    ``tp`` (S, T) int64: the true positives (hits) step s adds at threshold t; ``step_predictions``
    (S,) int64: the predictions step s adds. The ranked protocols take one step per prediction
    in walk order (decreasing score, dropped predictions left out); ``objectron`` one step per
    taking-part image in dataset order. ``num_gt``: counted ground-truth boxes of the class;
    ``num_ignored`` and ``num_predictions``: the class's boxes that are not counted and all its
    predictions (see :func:`~nerflocbench.evaluation.protocols.evaluate`; bookkeeping only, the
    curve does not use them); ``num_duplicates``: protocol ``objectron``, the hits the public
    evaluator would count beyond one per object (:func:`objectron_matches`), 0 otherwise."""

    tp: np.ndarray
    step_predictions: np.ndarray
    num_gt: int
    num_ignored: int = 0
    num_predictions: int = 0
    num_duplicates: int = 0


class PRCurve(NamedTuple):
    """Phase 2 (*accumulate*) of one class: ``recall`` (T, S) and ``precision`` (T, S), the PR
    point after each step of the walk at each threshold, fractions (``compute_ap(recall[t],
    precision[t])`` is the AP at threshold t); the counts of its :class:`ClassMatches`."""

    recall: np.ndarray
    precision: np.ndarray
    num_gt: int
    num_ignored: int = 0
    num_predictions: int = 0
    num_duplicates: int = 0


class ClassAP(NamedTuple):
    """Phase 3 (*summarise*) of one class: ``ap`` (T,) and final ``recall`` (T,), fractions;
    NaN if the class has no (non-ignored) ground truth."""

    ap: np.ndarray
    recall: np.ndarray


def accumulate_matches(matches: ClassMatches) -> PRCurve:
    """The PR points of a walk: after step k, recall = TP_k / num_gt (0 when num_gt is 0) and
    precision = TP_k / N_k (0 while N_k = 0), with TP_k and N_k the true positives and
    predictions of steps 0..k. All the counts are integers, so every point is one correctly
    rounded division."""
    tp = np.asarray(matches.tp, dtype=np.int64)
    n_steps = tp.shape[0]
    cum_tp = np.cumsum(tp, axis=0).astype(np.float64)  # (S, T)
    cum_pred = np.cumsum(np.asarray(matches.step_predictions, dtype=np.int64).reshape(n_steps)
                         ).astype(np.float64)  # (S,)
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(cum_pred[:, None] > 0, cum_tp / cum_pred[:, None], 0.0)
    num_gt = int(matches.num_gt)
    recall = cum_tp / num_gt if num_gt > 0 else np.zeros_like(cum_tp)
    return PRCurve(np.ascontiguousarray(recall.T), np.ascontiguousarray(precision.T), num_gt,
                   int(matches.num_ignored), int(matches.num_predictions),
                   int(matches.num_duplicates))


def summarise_curve(curve: PRCurve) -> ClassAP:
    """AP (:func:`compute_ap`) and final recall (the last point; 0 for an empty walk) at each
    threshold; both NaN when the class has no counted ground truth (it is then left out of
    mAP)."""
    n_thr = curve.recall.shape[0]
    if curve.num_gt <= 0:
        nan = np.full(n_thr, np.nan)
        return ClassAP(nan, nan.copy())
    aps = np.empty(n_thr)
    recalls = np.empty(n_thr)
    for j in range(n_thr):
        aps[j] = compute_ap(curve.recall[j], curve.precision[j])
        recalls[j] = curve.recall[j, -1] if curve.recall.shape[1] else 0.0
    return ClassAP(aps, recalls)


# --------------------------------------------------------------------------------------------
# protocol "objectron": one PR point per image, dataset order
# --------------------------------------------------------------------------------------------
def keep_best_match(ious, matched) -> np.ndarray:
    """(n,) bool: for each prediction of one image, whether it is the match an object keeps.

    Args:
        ious: (n,) IoU of each prediction with the box it was matched to (fractions).
        matched: (n,) int index of that box in the image (any integers; equal = same box).

    Each box keeps one of the predictions matched to it: the one of highest IoU, the first
    in the image's order among equal IoUs. The others are the duplicates that the public
    Objectron evaluator would count as further hits on the same object.
    """
    ious = np.asarray(ious, dtype=np.float64).reshape(-1)
    matched = np.asarray(matched).reshape(-1)
    if matched.shape != ious.shape:
        raise EvaluationError(f"{matched.size} matched boxes for {ious.size} predictions")
    keep = np.zeros(ious.size, dtype=bool)
    if ious.size:
        # by box, then highest IoU, then order within the image: the first of each box kept
        order = np.lexsort((np.arange(ious.size), -ious, matched))
        first = np.ones(order.size, dtype=bool)
        first[1:] = matched[order[1:]] != matched[order[:-1]]
        keep[order[first]] = True
    return keep


def objectron_matches(images: Sequence[Mapping], thresholds: Iterable[float]) -> ClassMatches:
    """Phase 1 of protocol ``objectron``: one step per image.

    Args:
        images: in dataset order, each ``{"ious": (n_i,) IoU of each prediction of the image
            with the ground-truth box it was matched to (0 for a prediction with nothing to
            match), "num_gt": number of ground-truth boxes in the image}``, optionally with
            ``"matched": (n_i,) int`` the index of that box in the image. n_i and num_gt may
            be 0.
        thresholds: (T,) IoU thresholds; a prediction is a hit at t iff its IoU >= t.

    Returns:
        :class:`ClassMatches`: ``tp`` (I, T) the hits of each image, ``step_predictions`` (I,)
        its n_i, ``num_gt`` the boxes of the whole sequence, ``num_duplicates``. With
        ``matched`` (what :mod:`.protocols` passes), a box matched by several predictions is
        hit at most once: by its match of highest IoU (:func:`keep_best_match`); the others
        are misses at every threshold, and ``num_duplicates`` counts those the public
        evaluator would have counted as hits at the lowest threshold (the most over the
        thresholds). So hits <= boxes, and recall and AP stay in [0, 1]. Without
        ``matched`` every hit counts, as in the public evaluator (its arithmetic, which
        ``tests/data/objectron_ap_vectors.json`` pins; recall can then pass 1).
    """
    thr = np.asarray(list(thresholds), dtype=np.float64).reshape(-1)
    lowest = float(thr.min()) if thr.size else np.inf
    n_img = len(images)
    hits = np.zeros((n_img, thr.size), dtype=np.int64)  # (I, T)
    n_pred = np.zeros(n_img, dtype=np.int64)  # (I,)
    total_gt = 0
    duplicates = 0
    for k, image in enumerate(images):
        ious = np.asarray(image["ious"], dtype=np.float64).reshape(-1)
        n_pred[k] = ious.size
        if image.get("matched") is not None and ious.size:
            keep = keep_best_match(ious, image["matched"])
            duplicates += int(np.count_nonzero(~keep & (ious >= lowest)))
            ious = np.where(keep, ious, 0.0)
        if ious.size:
            hits[k] = (ious[:, None] >= thr[None, :]).sum(axis=0)
        num_gt = int(image["num_gt"])
        if num_gt < 0:
            raise EvaluationError(f"image {k}: num_gt {num_gt} < 0")
        total_gt += num_gt
    return ClassMatches(hits, n_pred, total_gt, num_duplicates=duplicates)


def objectron_sequence_ap(images: Sequence[Mapping], thresholds: Iterable[float]) -> list[float]:
    """AP per threshold of a sequence of images, the public Objectron evaluator's way.

    Args:
        images, thresholds: as for :func:`objectron_matches`.

    Returns:
        list of T APs (fractions). For each threshold, image k adds the PR point
        recall_k = H_k / G and precision_k = H_k / N_k (0 while N_k = 0), where H_k and N_k are
        the hits and predictions of images 0..k and G is the number of ground-truth boxes of
        the whole sequence (recall 0 if G = 0); then :func:`compute_ap`. An image with no
        predictions repeats the previous point (or adds (0, 0) before any prediction), which
        changes nothing. There is no confidence ranking; images without ``matched`` have no
        one-to-one matching either, so several hits on one box all count (recall can then
        pass 1, as in the public evaluator); with ``matched``, one hit per box
        (:func:`objectron_matches`).
        All the counts are integers, so every PR point is one correctly rounded division.
    """
    curve = accumulate_matches(objectron_matches(images, thresholds))
    return [compute_ap(curve.recall[j], curve.precision[j]) for j in range(curve.recall.shape[0])]


# --------------------------------------------------------------------------------------------
# protocols "ranked" and "nerfloc-paper": confidence ranking, VOC matching
# --------------------------------------------------------------------------------------------
def select_best_gt(iou, ignored=None):
    """Best ground-truth box of each prediction of one view and one class.

    Args:
        iou: (P, G) IoU of each prediction with each same-class ground-truth box of the view.
        ignored: (G,) bool, True for an ignored ground-truth box (centre behind the camera or
            projecting outside the image); None = none ignored.

    Returns:
        ``(best_index (P,) int64, best_iou (P,) float64, best_ignored (P,) bool)``. The best
        box is the one with the highest IoU, matched or not; ties go to a non-ignored box, then
        to the lowest index. A prediction with IoU 0 against every box (or in a view with
        G = 0) has no best box: index -1, IoU 0, not ignored - it is a false positive at every
        threshold, never dropped.
    """
    iou = np.asarray(iou, dtype=np.float64)
    if iou.ndim != 2:
        raise EvaluationError(f"iou must be (P, G), got shape {iou.shape}")
    n_pred, n_gt = iou.shape
    ign = np.zeros(n_gt, dtype=bool) if ignored is None else np.asarray(ignored, dtype=bool)
    if ign.shape != (n_gt,):
        raise EvaluationError(f"ignored mask {ign.shape} does not match {n_gt} boxes")
    if n_pred == 0 or n_gt == 0:
        return (np.full(n_pred, -1, dtype=np.int64), np.zeros(n_pred), np.zeros(n_pred, bool))
    if np.isnan(iou).any():
        raise EvaluationError("IoU matrix contains NaN")
    best_iou = iou.max(axis=1)
    at_max = iou == best_iou[:, None]
    # prefer non-ignored among the maxima; argmax returns the lowest index
    pick = at_max & ~ign[None, :]
    has_kept = pick.any(axis=1)
    best = np.where(has_kept, np.argmax(pick, axis=1), np.argmax(at_max, axis=1))
    none = best_iou <= 0.0
    best = np.where(none, -1, best).astype(np.int64)
    best_ignored = np.where(none, False, ign[np.maximum(best, 0)])
    return best, np.where(none, 0.0, best_iou), best_ignored


def ranked_matches(scores, best_iou, best_gt, num_gt: int, thresholds, *, dropped=None,
                   strict: bool = False) -> ClassMatches:
    """Phase 1 of the ranked protocols for one class, from each prediction's best box.

    Args:
        scores: (P,) confidences of all the class's predictions over the split (finite).
        best_iou: (P,) IoU with the best box (see :func:`select_best_gt`).
        best_gt: (P,) int id of the best box, unique over the split for this class (e.g. a
            running offset per view plus the index in the view); -1 = no box (a false
            positive at every threshold).
        num_gt: number of non-ignored ground-truth boxes of the class in the split.
        thresholds: (T,) IoU thresholds.
        dropped: (P,) bool, predictions whose best box is ignored: removed from the walk
            (neither true nor false positive). None = none.
        strict: False: TP needs IoU >= t (``ranked``); True: IoU > t (``nerfloc-paper``).

    Returns:
        :class:`ClassMatches` with one step per kept prediction: ``tp`` (K, T) 1 for a true
        positive.

    The walk is in decreasing score; ties keep the input order (a stable sort), so callers
    decide ties by the order they pass predictions in (protocols.evaluate: dataset view order,
    then the order within the view). At threshold t a prediction is a TP iff its IoU passes t
    and its best box has not been matched at t by an earlier prediction. Matching is done
    independently per threshold. Because a box is matched exactly by the first passing
    prediction that picks it, the TPs at t are the first occurrences of each box id among the
    passing predictions, which is what is computed (no Python loop over predictions).
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    best_iou = np.asarray(best_iou, dtype=np.float64).reshape(-1)
    best_gt = np.asarray(best_gt, dtype=np.int64).reshape(-1)
    thr = np.asarray(list(np.atleast_1d(thresholds)), dtype=np.float64).reshape(-1)
    n = scores.size
    if best_iou.size != n or best_gt.size != n:
        raise EvaluationError(
            f"scores ({n}), best_iou ({best_iou.size}) and best_gt ({best_gt.size}) differ")
    if not np.all(np.isfinite(scores)):
        raise EvaluationError("prediction scores must be finite")
    drop = np.zeros(n, dtype=bool) if dropped is None else np.asarray(dropped, bool).reshape(-1)
    if drop.size != n:
        raise EvaluationError(f"dropped mask ({drop.size}) does not match {n} predictions")

    order = np.argsort(-scores, kind="stable")
    order = order[~drop[order]]
    iou_s = best_iou[order]
    gt_s = best_gt[order]
    k = iou_s.size
    tp = np.zeros((k, thr.size), dtype=np.int64)
    for j, t in enumerate(thr):
        passing = (iou_s > t) if strict else (iou_s >= t)
        passing &= gt_s >= 0
        idx = np.flatnonzero(passing)
        if idx.size:
            _, first = np.unique(gt_s[idx], return_index=True)  # first occurrence per box
            tp[idx[first], j] = 1
    return ClassMatches(tp, np.ones(k, dtype=np.int64), int(num_gt))


def ranked_ap_from_matches(scores, best_iou, best_gt, num_gt: int, thresholds, *,
                           dropped=None, strict: bool = False) -> ClassAP:
    """AP and recall of one class from each prediction's best box: the three phases
    (:func:`ranked_matches`, :func:`accumulate_matches`, :func:`summarise_curve`).

    Arguments as for :func:`ranked_matches`. Returns :class:`ClassAP` with ``ap`` (T,) and the
    final ``recall`` (T,) = TP / num_gt; both NaN when num_gt = 0 (the class is then left out
    of mAP).
    """
    return summarise_curve(accumulate_matches(ranked_matches(
        scores, best_iou, best_gt, num_gt, thresholds, dropped=dropped, strict=strict)))


def ranked_class_ap(scores, ious, ignored=None, *, thresholds,
                    strict: bool = False) -> ClassAP:
    """AP and recall of one class over the views of a split, from per-view IoU matrices.

    Args:
        scores: list over views of (P_v,) confidences of the class's predictions in view v.
        ious: list over views of (P_v, G_v) IoU of those predictions with the class's
            ground-truth boxes in view v (G_v may be 0: every prediction there is a FP).
        ignored: list over views of (G_v,) bool ignore masks; None = nothing ignored.
        thresholds: (T,) IoU thresholds (keyword; ``protocols.RANKED_THRESHOLDS`` are the
            leaderboard's).
        strict: IoU > t instead of IoU >= t (protocol ``nerfloc-paper``).

    Returns:
        :class:`ClassAP` (``ap`` (T,), ``recall`` (T,)); NaN when no non-ignored gt.
        Score ties are walked in view order, then in order within the view.
    """
    n_views = len(scores)
    if len(ious) != n_views or (ignored is not None and len(ignored) != n_views):
        raise EvaluationError("scores, ious and ignored must have one entry per view")
    all_scores, all_iou, all_gt, all_drop = [], [], [], []
    offset = 0
    num_gt = 0
    for v in range(n_views):
        s = np.asarray(scores[v], dtype=np.float64).reshape(-1)
        m = np.asarray(ious[v], dtype=np.float64)
        ign = None if ignored is None else np.asarray(ignored[v], dtype=bool).reshape(-1)
        if m.ndim != 2 and m.size == 0:  # e.g. [] for a view with no predictions
            m = np.zeros((s.size, 0 if ign is None else ign.size))
        if m.ndim != 2 or m.shape[0] != s.size:
            raise EvaluationError(f"view {v}: iou shape {m.shape} does not match {s.size} scores")
        best, best_iou, best_ign = select_best_gt(m, ign)
        all_scores.append(s)
        all_iou.append(best_iou)
        all_gt.append(np.where(best >= 0, best + offset, -1))
        all_drop.append(best_ign)
        g = m.shape[1]
        offset += g
        num_gt += g - (int(ign.sum()) if ign is not None else 0)
    cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))
    return ranked_ap_from_matches(cat(all_scores, np.float64), cat(all_iou, np.float64),
                                  cat(all_gt, np.int64), num_gt, thresholds,
                                  dropped=cat(all_drop, bool), strict=strict)
