"""Applications above evaluation (layer 8, beside :mod:`nerflocbench.demo`): studies that
train models and score them, built from the layers below and imported by none of them.

- :mod:`.ablate` - :func:`~nerflocbench.apps.ablate.run_ablation`, the paper's ablation grid
  (``nerflocbench ablate``).
"""
