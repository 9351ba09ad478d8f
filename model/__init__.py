"""NeRF-Loc: coarse and fine transformer streams, cross-attention fusion, DETR-style decoder.

Installed as ``nerflocbench.model``.
"""
