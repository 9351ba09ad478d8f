"""3DETR-, CDPN- and DETR3D-style baselines on NeRF inputs. Installed as ``nerflocbench.baselines``.

The methods ``3detr``, ``cdpn`` and ``detr3d`` (``nerflocbench train-model --method
3detr|cdpn|detr3d``) are rows of the trainer's method table
(:data:`nerflocbench.training.registry.METHOD_TABLE`), which imports their modules on first
use; this package imports nothing of the trainer. Single-view mode is
``--streams fine`` (the fine render only), multi-view mode ``--streams both`` (fine and coarse
renders; the coarse view shares the fine pose with focal f / 1.5).

All three share the trainer's presets for the common options (``d_model``, ``num_heads``,
``enc_layers``, ``dec_layers``, ``ff_dim``, ``dropout``, ``num_queries``); their own options
(point counts, radii, CNN widths, ...) take the values of the size preset the model option
``baseline_sizes`` names (``tiny`` in the ``tiny`` preset, ``full`` in ``default``;
:class:`.common.BaselineConfig`), and can be overridden through the model options. Each
method's options are a frozen dataclass (``ThreeDETRConfig``, ``CDPNConfig``,
``DETR3DConfig``) built from the run's options, an unknown key refused; the method table
names it: the trainer refuses an override outside them (a
NeRF-Loc-only option such as ``tokens`` included) and hands the network only them. Outputs
are the shared ``{"logits", "corners"}`` in the normalised frame of
:mod:`nerflocbench.training.detections`, so matching, detection files and scoring are
NeRF-Loc's. Modules: :mod:`.common` (rays, rendering weights, FPS, ball query, set
abstraction, projection), :mod:`.threedetr`, :mod:`.cdpn`, :mod:`.detr3d`.
"""

from .cdpn import build_cdpn
from .detr3d import build_detr3d
from .threedetr import build_3detr

__all__ = ["build_3detr", "build_cdpn", "build_detr3d"]
