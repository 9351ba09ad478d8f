"""95 % intervals of a score by a bootstrap over clips.

The boxes of one clip are not independent (the same objects, seen from 20 views of one
capture), so the unit resampled is the clip, never the box or the view: a replicate draws as
many clips as the split holds, with replacement, and scores the views of the drawn clips (a
clip drawn twice counts twice) with the same protocol, the same thresholds and the same IoUs
as the score itself (``records[i]["ious"]``, computed once). The interval of a figure is the
2.5th and 97.5th percentile of its replicates (the percentile bootstrap; numpy's linear
interpolation between order statistics). The draws come from a fixed seed, so an interval
depends on the records only, never on the machine or its load.

Two methods are compared by a paired bootstrap (:func:`paired_intervals`): the same draws
score both on the same clips, and the interval is that of the replicates' differences (two
rows' own intervals may overlap while the paired difference lies wholly above 0).

Within a replicate, drawn clips keep the order they were drawn in and each clip its views'
dataset order (the protocols break score ties by view order). A class without counted ground
truth in a replicate is left out of that replicate's mean, as the protocols do for a split.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from .protocols import threshold_key

__all__ = ["BOOTSTRAP_REPLICATES", "BOOTSTRAP_SEED", "BOOTSTRAP_LEVEL", "bootstrap_intervals",
           "paired_intervals"]

#: Replicates of every interval: the percentiles' own sampling error is then about a
#: percentage point or less for these figures.
BOOTSTRAP_REPLICATES = 1000
BOOTSTRAP_SEED = 0
BOOTSTRAP_LEVEL = 0.95


def _clip_tables(views: Sequence[Mapping], protocol: str, thresholds, classes: list[str]):
    """Per class, what one clip's views contribute to the protocol's walk, so that a
    replicate only merges: for the ranked protocols the clip's own walk (the kept
    predictions' scores in walk order and their hits at each threshold,
    :func:`~.protocols.ranked_predictions` then :func:`~.ap.ranked_matches`) with its counted
    boxes; for ``objectron`` the clip's steps (one per taking-part view). Both walks decide a
    prediction within its view, so merging the clips' parts is the walk over their views."""
    from .ap import ranked_matches
    from .protocols import (_fill_ious, _parse_view, evaluate_matches, get_protocol,
                            ranked_predictions)

    proto = get_protocol(protocol)
    if not proto.ranked:
        ev = evaluate_matches(views, protocol, thresholds, classes)
        return {cls: ("steps", m.tp, m.step_predictions, m.num_gt)
                for cls, m in ev.matches.items()}
    parsed = [_parse_view(rec, i, proto) for i, rec in enumerate(views)]
    _fill_ious(parsed, classes)
    out = {}
    for cls in classes:
        p = ranked_predictions(parsed, cls, proto)
        m = ranked_matches(p["scores"], p["best_iou"], p["best_gt"], p["num_gt"], thresholds,
                           dropped=p["dropped"], strict=proto.strict)
        kept = p["scores"][~p["dropped"]]
        walk = kept[np.argsort(-kept, kind="stable")]      # ranked_matches' walk order
        out[cls] = ("walk", walk, np.asarray(m.tp, np.int64), p["num_gt"])
    return out


def _replicate_ap(tables: list[dict], cls: str, n_thr: int) -> np.ndarray | None:
    """(T,) AP of class ``cls`` over the drawn clips' ``tables`` (None: no counted ground
    truth in the replicate).

    Ranked protocols: a prediction's hit or miss is decided within its view, so each clip's
    walk (scores and hits in its own order) is merged by a stable sort on the scores (the
    drawn order, then each clip's walk order, breaks ties, as the protocol's view order
    does), and the all-point AP of :func:`~.ap.compute_ap` is taken at every threshold at
    once. ``objectron``: the clips' steps (one per taking-part view) are concatenated in the
    drawn order, the protocol's own accumulation."""
    from .ap import ClassMatches, accumulate_matches, summarise_curve

    rows = [t[cls] for t in tables]
    n_gt = int(sum(r[3] for r in rows))
    if n_gt <= 0:
        return None
    if rows[0][0] == "steps":
        tp = np.concatenate([np.asarray(r[1]).reshape(-1, n_thr) for r in rows])
        steps = np.concatenate([np.asarray(r[2]).reshape(-1) for r in rows])
        return summarise_curve(accumulate_matches(
            ClassMatches(tp.astype(np.int64), steps.astype(np.int64), n_gt))).ap
    scores = np.concatenate([r[1] for r in rows])
    tp = np.concatenate([r[2].reshape(-1, n_thr) for r in rows])[
        np.argsort(-scores, kind="stable")]
    cum = np.cumsum(tp, axis=0).astype(np.float64)                  # (K, T)
    count = np.arange(1, len(tp) + 1, dtype=np.float64)[:, None]
    mrec = np.concatenate([np.zeros((1, n_thr)), cum / n_gt, np.ones((1, n_thr))])
    mpre = np.concatenate([np.zeros((1, n_thr)), cum / count, np.zeros((1, n_thr))])
    mpre = np.maximum.accumulate(mpre[::-1], axis=0)[::-1]
    return np.sum(np.diff(mrec, axis=0) * mpre[1:], axis=0)


def _replicates(records: Sequence[Mapping], protocol: str, thresholds, replicates: int,
                seed: int, ious_key: str, clips: Sequence[str] | None = None) -> dict:
    """The bootstrap replicates of one split's records: ``clips`` (their order: the records'
    unless given, the draws index it), ``keys`` (threshold keys), ``maps`` (R, T) mAP per
    replicate and threshold (NaN: no counted ground truth), ``class_aps`` (C, R, T),
    ``classes`` and each clip's ``tables``. The draws depend on ``seed`` and the number of
    clips only, so two record lists of the same clips in the same order get the same draws."""
    from .protocols import _thresholds, get_protocol

    proto = get_protocol(protocol)
    thr = _thresholds(proto, thresholds)
    keys = [threshold_key(t) for t in thr]
    groups: dict[str, list[dict]] = {}
    for r in records:
        rec = {k: v for k, v in r.items() if k not in ("ious", "ious_symmetric")}
        rec["ious"] = r[ious_key]
        groups.setdefault(str(r["shard"]), []).append(rec)
    if clips is None:
        clips = list(groups)
    elif set(clips) != set(groups):
        raise ValueError(f"the records hold other clips than the ones to pair them with "
                         f"({len(groups)} against {len(clips)})")
    classes = sorted({str(c) for r in records for c in list(r["gt_categories"])
                      + list(r["pred_categories"])})
    tables = [_clip_tables(groups[c], protocol, thr, classes) for c in clips]
    maps = np.full((int(replicates), len(keys)), np.nan)
    class_aps = np.full((len(classes), int(replicates), len(keys)), np.nan)
    if clips:
        rng = np.random.default_rng(seed)
        draws = rng.integers(0, len(clips), size=(int(replicates), len(clips)))
        for b, row in enumerate(draws):
            drawn = [tables[i] for i in row]
            aps = []
            for c, cls in enumerate(classes):
                ap = _replicate_ap(drawn, cls, len(thr))
                if ap is not None:      # the classes with counted ground truth in the replicate
                    class_aps[c, b] = ap
                    aps.append(ap)
            if aps:
                maps[b] = np.mean(np.stack(aps), axis=0)
    return {"clips": list(clips), "keys": keys, "maps": maps, "class_aps": class_aps,
            "classes": classes, "tables": tables}


def _percentiles(level: float):
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    lo_q, hi_q = 50.0 * (1.0 - level), 100.0 - 50.0 * (1.0 - level)

    def interval(values: np.ndarray) -> list[float] | None:
        if not np.all(np.isfinite(values)):
            return None
        lo, hi = np.percentile(values, [lo_q, hi_q])
        return [float(lo), float(hi)]

    return interval


def bootstrap_intervals(records: Sequence[Mapping], protocol: str,
                        thresholds: Sequence[float] | None = None, *,
                        replicates: int = BOOTSTRAP_REPLICATES, seed: int = BOOTSTRAP_SEED,
                        level: float = BOOTSTRAP_LEVEL, ious_key: str = "ious") -> dict:
    """Percentile intervals of mAP at every threshold and of the Average.

    Args:
        records: the per-view records of a split (:func:`~.scoring.build_records`, in dataset
            order), each with ``shard`` (its clip id) and ``ious_key`` (P, G) IoUs.
        protocol, thresholds: those of the score.
        replicates: bootstrap replicates; seed: of their draws; level: the interval's
            coverage (0.95: the 2.5th and 97.5th percentiles).

    Returns:
        ``{"method": "bootstrap over clips, percentile", "unit": "clip", "level",
        "replicates", "seed", "num_clips", "mAP": {threshold key: [lo, hi]}, "average":
        [lo, hi]}``; fractions; ``None`` for a figure some replicate leaves undefined (no
        counted ground truth at all).
    """
    interval = _percentiles(level)
    rep = _replicates(records, protocol, thresholds, replicates, seed, ious_key)
    clips, keys, maps = rep["clips"], rep["keys"], rep["maps"]
    classes, class_aps, tables = rep["classes"], rep["class_aps"], rep["tables"]
    out = {"method": "bootstrap over clips, percentile", "unit": "clip", "level": level,
           "replicates": int(replicates), "seed": int(seed), "num_clips": len(clips),
           "mAP": {}, "average": None, "per_class": {}}
    if not clips:
        return out
    averages = maps.mean(axis=1)
    out["mAP"] = {k: interval(maps[:, j]) for j, k in enumerate(keys)}
    out["average"] = interval(averages)
    # a class no drawn clip holds is left out of a replicate: its interval is over the
    # replicates that hold it (None if none does)
    out["per_class"] = {cls: {k: interval(v[np.isfinite(v)]) if np.isfinite(v).any() else None
                              for k, v in zip(keys, class_aps[c].T)}
                        for c, cls in enumerate(classes)
                        if any(t[cls][3] > 0 for t in tables)}
    return out


def paired_intervals(records_a: Sequence[Mapping], records_b: Sequence[Mapping], protocol: str,
                     thresholds: Sequence[float] | None = None, *,
                     replicates: int = BOOTSTRAP_REPLICATES, seed: int = BOOTSTRAP_SEED,
                     level: float = BOOTSTRAP_LEVEL, ious_key: str = "ious") -> dict:
    """Percentile intervals of the difference A - B of mAP at every threshold and of the
    Average, by a paired bootstrap: each replicate draws clips once and scores both methods
    on them (the draws of :func:`bootstrap_intervals`, so each side's replicates are those
    of its own interval). A difference whose interval lies above 0 says A is above B on
    resamples of these clips; two overlapping per-row intervals do not say the opposite.

    Args:
        records_a, records_b: two methods' per-view records of the same split (the same
            clips; ``ValueError`` otherwise), each with ``shard`` and ``ious_key`` IoUs.
        protocol, thresholds, replicates, seed, level: as :func:`bootstrap_intervals`.

    Returns:
        ``{"method": "paired bootstrap over clips, percentile", "unit": "clip", "level",
        "replicates", "seed", "num_clips", "mAP": {threshold key: [lo, hi]}, "average":
        [lo, hi], "share_above": {"mAP": {threshold key: share}, "average": share}}``:
        fractions; ``share_above`` the share of replicates in which A's figure is above B's.
    """
    interval = _percentiles(level)
    rep_a = _replicates(records_a, protocol, thresholds, replicates, seed, ious_key)
    rep_b = _replicates(records_b, protocol, thresholds, replicates, seed, ious_key,
                        clips=rep_a["clips"])
    keys = rep_a["keys"]
    diff = rep_a["maps"] - rep_b["maps"]
    avg = rep_a["maps"].mean(axis=1) - rep_b["maps"].mean(axis=1)

    def share(d: np.ndarray) -> float | None:
        return float(np.mean(d > 0)) if np.all(np.isfinite(d)) else None

    return {"method": "paired bootstrap over clips, percentile", "unit": "clip",
            "level": level, "replicates": int(replicates), "seed": int(seed),
            "num_clips": len(rep_a["clips"]),
            "mAP": {k: interval(diff[:, j]) for j, k in enumerate(keys)},
            "average": interval(avg),
            "share_above": {"mAP": {k: share(diff[:, j]) for j, k in enumerate(keys)},
                            "average": share(avg)}}
