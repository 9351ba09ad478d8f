"""NeRFLocBench: a benchmark toolkit for 3D object localization inside Neural Radiance Fields.

Sub-packages, one concept each:

- :mod:`nerflocbench.io`          clip formats (Objectron, nerfstudio) and the synthetic generator
- :mod:`nerflocbench.geometry`    cameras, oriented boxes, exact 3D IoU
- :mod:`nerflocbench.nerf`        radiance field, volume rendering, fitting
- :mod:`nerflocbench.dataset`     shard builder and reader
- :mod:`nerflocbench.training`    matcher, losses, trainer shared by every method
- :mod:`nerflocbench.evaluation`  AP, protocols, reports, leaderboard
- :mod:`nerflocbench.model`       NeRF-Loc (installed from the top-level ``model/`` folder)
- :mod:`nerflocbench.baselines`   3DETR-, CDPN-, DETR3D-style methods (from ``baselines/``)
"""

__version__ = "0.1.0"
