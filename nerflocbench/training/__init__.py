"""Matcher, losses and trainer shared by NeRF-Loc and every baseline.

- :mod:`.matcher` - Hungarian matching (class, L1 and GIoU costs);
- :mod:`.losses` - the set loss with a differentiable aligned 3D GIoU;
- :mod:`.detections` - the normalised target frame and ``predict`` (the views of a
  ``predictions.json``, which :mod:`nerflocbench.evaluation.predictions` reads and writes);
- :mod:`.trainer` - ``train`` (``TrainConfig``; typed ``TrainOptions``), the method registry
  ``METHODS`` / ``register_method``.

The small fabricated benchmark the tests train on is a test fixture
(``tests/fixtures/fake_bench.py``), not part of the package.
"""

from .detections import predict, reference_frame
from ..geometry.giou import aligned_iou_giou
from .losses import SetCriterion
from .matcher import hungarian_match
from .trainer import (METHODS, PRESETS, TrainConfig, TrainOptions, load_model, register_method,
                      train)

__all__ = ["METHODS", "PRESETS", "SetCriterion", "TrainConfig", "TrainOptions", "aligned_iou_giou",
           "hungarian_match", "load_model", "predict", "reference_frame", "register_method",
           "train"]
