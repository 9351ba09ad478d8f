"""The conventions every part of the toolkit shares, each defined once.

This module holds the Objectron class list; the other conventions live beside the code that
uses them, one home each (``shared/OBJECTRON_FORMAT.md`` is the source of all of them):

- camera axes (OpenCV inside, ARKit / OpenGL converted at the edge), pixel centres at +0.5,
  rigid inverse, look-at and the visibility rule of points and box corners:
  :mod:`nerflocbench.geometry.cameras` (``invert_pose``, ``look_at``, ``in_image``,
  ``outside_image``, ``corner_visibility``);
- box keypoints (centre, then the 8 unit-cube corners in Objectron order) from a pose:
  :mod:`nerflocbench.geometry.boxes` (``UNIT_BOX_KEYPOINTS``, ``corners_from_box``);
- rotations about the axes (yaw about +y) and the nearest rotation to a matrix:
  :mod:`nerflocbench.geometry.rotations`;
- the files of a built benchmark (``manifest.json``, ``shards/``, ``fields/<stem>/field.pt``):
  :class:`nerflocbench.dataset.manifest.BenchLayout`.
"""

from __future__ import annotations

#: The nine Objectron classes, alphabetical (every shard's ``classes`` attribute starts with
#: them, in this order; a class id is an index into it).
OBJECTRON_CLASSES = ("bike", "book", "bottle", "camera", "cereal_box", "chair", "cup", "laptop",
                     "shoe")

__all__ = ["OBJECTRON_CLASSES"]
