"""NeRF-Loc: coarse and fine transformer streams, cross-attention fusion, DETR-style decoder.

Installed as ``nerflocbench.model``. See :mod:`.tokens` (input adapters), :mod:`.nerfloc`
(the network) and :mod:`.heads` (corner and box heads).
"""

from .heads import BoxHead, CornerHead, rotation_6d
from .nerfloc import NeRFLoc, NeRFLocConfig, build_nerfloc
from .tokens import PatchTokenizer, SliceTokenizer, pixel_features

__all__ = ["BoxHead", "CornerHead", "NeRFLoc", "NeRFLocConfig", "PatchTokenizer",
           "SliceTokenizer", "build_nerfloc", "pixel_features", "rotation_6d"]
