"""The trainer shared by NeRF-Loc and every baseline, and decoding their outputs.

The normalised frame, the matcher and the set loss every method trains with live below the
networks, in :mod:`nerflocbench.detection` (re-exported here: ``reference_frame``,
``hungarian_match``, ``SetCriterion``).

- :mod:`.detections` - decoding and ``predict`` (the views of a
  ``predictions.json``, which :mod:`nerflocbench.evaluation.predictions` reads and writes);
- :mod:`.registry` - the method registry ``METHODS`` / ``register_method`` (one table of
  import paths, loaded on first use);
- :mod:`.config` - ``TrainConfig``, the typed ``TrainOptions`` and the ``PRESETS``;
- :mod:`.checkpoint` - ``Checkpoint`` (one file read once), ``load_model``;
- :mod:`.trainer` - ``train``, the loop.

The small fabricated benchmark the tests train on is a test fixture
(``tests/fixtures/fake_bench.py``), not part of the package.
"""

from .detections import predict
from ..detection.frame import reference_frame
from ..geometry.giou import aligned_iou_giou
from ..detection.losses import SetCriterion
from ..detection.matcher import hungarian_match
from .checkpoint import Checkpoint, load_model
from .config import PRESETS, TrainConfig, TrainOptions
from .registry import METHODS, register_method
from .trainer import train

__all__ = ["METHODS", "PRESETS", "Checkpoint", "SetCriterion", "TrainConfig", "TrainOptions",
           "aligned_iou_giou", "hungarian_match", "load_model", "predict", "reference_frame",
           "register_method", "train"]
