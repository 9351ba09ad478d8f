"""The scorer's side of training: mAP of predicted views, and the trainer's validation hook.

The trainer (:func:`nerflocbench.training.trainer.train`) does not import the evaluation; a
caller that wires the two passes :func:`validation_callback` as its ``score_val``::

    train(TrainConfig(...), score_val=validation_callback())

which gives each validation its ``val_mAP`` / ``val_average`` (``ranked`` protocol, the fitted
corners; ``best.pt`` is the checkpoint of the highest ``val_average``) and writes
``predictions_val.json`` after the last epoch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .predictions import write_predictions
from .protocols import evaluate

__all__ = ["VAL_PREDICTIONS_FILE", "score_views", "validation_callback"]

#: Where :func:`validation_callback` writes the last validation's predictions, in the run folder.
VAL_PREDICTIONS_FILE = "predictions_val.json"


def score_views(views: list[dict], protocol: str = "ranked",
                thresholds: Sequence[float] | None = None) -> dict:
    """:func:`~nerflocbench.evaluation.protocols.evaluate` of
    :func:`~nerflocbench.training.detections.predict` output (with ``include_gt``: each view's
    ``boxes`` and ``gt_corners``, ``gt_categories``, ``gt_ignore``), scoring the boxes'
    ``fitted_corners``."""
    records = []
    for v in views:
        boxes = v["boxes"]
        records.append({
            "gt_corners": v["gt_corners"], "gt_categories": v["gt_categories"],
            "gt_ignore": v["gt_ignore"],
            "pred_corners": np.asarray([b["fitted_corners"] for b in boxes]).reshape(-1, 8, 3),
            "pred_categories": [b["category"] for b in boxes],
            "pred_scores": np.asarray([b["score"] for b in boxes], dtype=np.float64),
        })
    return evaluate(records, protocol=protocol, thresholds=thresholds)


def validation_callback(protocol: str = "ranked", thresholds: Sequence[float] | None = None,
                        predictions_file: str | None = VAL_PREDICTIONS_FILE
                        ) -> Callable[..., Mapping]:
    """The trainer's ``score_val`` hook: ``score_val(views, *, epoch, last, out) -> dict``.

    Args:
        protocol, thresholds: of :func:`score_views` (the trainer's default: ``ranked``).
        predictions_file: name, in the run folder ``out``, of the file the last validation's
            views are written to (:func:`~.predictions.write_predictions`); None: not written.

    The hook returns ``{"val_mAP": {threshold key: mAP}, "val_average": mean mAP}`` (nothing
    for a validation without views), entries the trainer adds to the epoch's record.
    """
    def score_val(views: list[dict], *, epoch: int, last: bool, out) -> dict:
        scores = {}
        if views:
            scored = score_views(views, protocol, thresholds)
            scores = {"val_mAP": scored["mAP"], "val_average": scored["average"]}
        if last and predictions_file is not None:
            write_predictions(Path(out) / predictions_file, views)
        return scores

    return score_val
