"""The trainer shared by NeRF-Loc and every baseline, and decoding their outputs.

The normalised frame, the matcher and the set loss every method trains with live below the
networks, in :mod:`nerflocbench.detection` (re-exported here: ``reference_frame``,
``hungarian_match``, ``SetCriterion``).

- :mod:`.detections` - decoding and ``predict`` (the views of a
  ``predictions.json``, which :mod:`nerflocbench.evaluation.predictions` reads and writes);
- :mod:`.trainer` - ``train`` (``TrainConfig``; typed ``TrainOptions``), the method registry
  ``METHODS`` / ``register_method``.

The small fabricated benchmark the tests train on is a test fixture
(``tests/fixtures/fake_bench.py``), not part of the package.
"""

from .detections import predict
from ..detection.frame import reference_frame
from ..geometry.giou import aligned_iou_giou
from ..detection.losses import SetCriterion
from ..detection.matcher import hungarian_match
from .trainer import (METHODS, PRESETS, TrainConfig, TrainOptions, load_model, register_method,
                      train)

__all__ = ["METHODS", "PRESETS", "SetCriterion", "TrainConfig", "TrainOptions", "aligned_iou_giou",
           "hungarian_match", "load_model", "predict", "reference_frame", "register_method",
           "train"]
