"""Scoring: average precision and the protocols of ``docs/EVALUATION.md``.

- :func:`compute_ap` - all-point (VOC 2010+) interpolation of one PR curve.
- :func:`objectron_sequence_ap` - protocol ``objectron`` on per-image IoU lists.
- :func:`ranked_class_ap` / :func:`ranked_ap_from_matches` / :func:`select_best_gt` -
  protocols ``ranked`` and ``nerfloc-paper`` on IoU matrices (no geometry needed).
- :func:`evaluate` - score boxes over a split in three phases, as COCOeval does:
  :func:`evaluate_matches` (the matches of every class and threshold) -> :func:`accumulate`
  (one precision and one recall array per class and threshold) -> :func:`summarise` (AP,
  recall, mAP); IoUs from :func:`~.ious.pair_ious` (:mod:`nerflocbench.geometry.iou`).
- :mod:`.ground_truth` - :func:`load_ground_truth` (the views of a split, read once per
  scoring).
- :mod:`.predictions` - ``predictions.json``: :func:`read_predictions`,
  :func:`write_predictions`, :func:`check_predictions`.
- :mod:`.scoring` - the harness of ``nerflocbench score``: :func:`score_predictions`
  (a ``predictions.json`` against a benchmark split), :func:`score_checkpoint`,
  :func:`save_result` (``metrics.json``, ``predictions.json``); :mod:`.metadata` - the run
  metadata in ``metrics.json``.
- :mod:`.validation` - :func:`score_views`, :func:`validation_callback` (the trainer's
  validation hook: mAP, ``best.pt``, ``predictions_val.json``).
- :mod:`.reports` - printed table, ``per_class.csv``, PR-curve and qualitative PNGs.
- :mod:`.leaderboard` - :func:`export_leaderboard` (one row per scored run).
- :mod:`.reference` - :func:`score_reference`, :func:`reference_predictions` (the ``prior``,
  ``gt-snapped`` and ``geometric`` reference rows).
- :mod:`.geometric` - the classical occupancy detector of the ``geometric`` row
  (:func:`choose_geometric` on val, :func:`score_geometric`).
- :mod:`.bootstrap` - :func:`bootstrap_intervals` (95 % intervals over clips).
- :mod:`.refine` - :func:`refine_boxes`, :func:`refine_predictions`, :class:`RefineConfig`
  (test-time refinement of boxes against the NeRF density).
- :mod:`.track` - :func:`track_clip` (a model along a clip's trajectory), :func:`write_track`,
  :func:`write_overlay`.

The harness modules are imported lazily (attribute access), so ``evaluate`` stays light.
"""

from nerflocbench.evaluation.ap import (
    ClassAP,
    EvaluationError,
    compute_ap,
    objectron_sequence_ap,
    ranked_ap_from_matches,
    ranked_class_ap,
    select_best_gt,
)
from nerflocbench.evaluation.protocols import (
    OBJECTRON_THRESHOLDS,
    PAPER_THRESHOLDS,
    PROTOCOLS,
    RANKED_THRESHOLDS,
    Accumulation,
    Evaluation,
    Protocol,
    accumulate,
    evaluate,
    evaluate_matches,
    get_protocol,
    summarise,
    threshold_key,
)

__all__ = [
    "ClassAP",
    "EvaluationError",
    "compute_ap",
    "objectron_sequence_ap",
    "ranked_ap_from_matches",
    "ranked_class_ap",
    "select_best_gt",
    "OBJECTRON_THRESHOLDS",
    "PAPER_THRESHOLDS",
    "PROTOCOLS",
    "RANKED_THRESHOLDS",
    "Protocol",
    "Evaluation",
    "Accumulation",
    "evaluate_matches",
    "accumulate",
    "summarise",
    "evaluate",
    "get_protocol",
    "threshold_key",
    "ScoreResult",
    "PredictionsError",
    "load_ground_truth",
    "score_predictions",
    "score_checkpoint",
    "save_result",
    "format_table",
    "export_leaderboard",
    "reference_predictions",
    "score_reference",
    "read_predictions",
    "write_predictions",
    "check_predictions",
    "score_views",
    "validation_callback",
    "RefineConfig",
    "refine_boxes",
    "refine_predictions",
    "track_clip",
    "write_track",
    "write_overlay",
]

_LAZY = {
    "ScoreResult": "scoring", "PredictionsError": "predictions",
    "load_ground_truth": "ground_truth", "read_predictions": "predictions",
    "write_predictions": "predictions", "check_predictions": "predictions",
    "score_predictions": "scoring", "score_checkpoint": "scoring", "save_result": "scoring",
    "score_views": "validation", "validation_callback": "validation",
    "format_table": "reports", "export_leaderboard": "leaderboard",
    "reference_predictions": "reference", "score_reference": "reference",
    "RefineConfig": "refine", "refine_boxes": "refine", "refine_predictions": "refine",
    "track_clip": "track", "write_track": "track", "write_overlay": "track",
}


def __getattr__(name):  # PEP 562: the harness loads only when asked for
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
