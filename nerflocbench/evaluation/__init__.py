"""Scoring: average precision and the protocols of ``EVALUATION.md``.

- :func:`compute_ap` - all-point (VOC 2010+) interpolation of one PR curve.
- :func:`objectron_sequence_ap` - protocol ``objectron`` on per-image IoU lists.
- :func:`ranked_class_ap` / :func:`ranked_ap_from_matches` / :func:`select_best_gt` -
  protocols ``ranked`` and ``nerfloc-paper`` on IoU matrices (no geometry needed).
- :func:`evaluate` - score boxes over a split (computes 3D IoUs with
  :mod:`nerflocbench.geometry.iou`).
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
    Protocol,
    evaluate,
    get_protocol,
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
    "evaluate",
    "get_protocol",
    "threshold_key",
]
