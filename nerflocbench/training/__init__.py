"""Matcher, losses and trainer shared by NeRF-Loc and every baseline.

- :mod:`.matcher` - Hungarian matching (class, L1 and GIoU costs);
- :mod:`.losses` - the set loss with a differentiable aligned 3D GIoU;
- :mod:`.detections` - the normalised target frame and ``predict`` (the views of a
  ``predictions.json``, which :mod:`nerflocbench.evaluation.predictions` reads and writes);
- :mod:`.trainer` - ``train``, the method registry ``METHODS`` / ``register_method``;
- :mod:`.fake_bench` - a small fabricated benchmark for tests and demos.
"""

from .detections import predict, reference_frame
from .losses import SetCriterion, aligned_iou_giou
from .matcher import hungarian_match
from .trainer import METHODS, PRESETS, TrainConfig, load_model, register_method, train

__all__ = ["METHODS", "PRESETS", "SetCriterion", "TrainConfig", "aligned_iou_giou",
           "hungarian_match", "load_model", "predict", "reference_frame", "register_method",
           "train"]
