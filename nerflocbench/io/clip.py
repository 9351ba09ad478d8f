"""The in-memory clip every reader returns and every later stage consumes.

Conventions (see :mod:`nerflocbench.geometry.cameras`): world frame of the capture (ARKit
world for Objectron: +y up, metres); cameras in OpenCV axes (x right, y down, z forward);
pixels of the decoded (portrait) frame, continuous, pixel centres at +0.5; boxes as 9 keypoints
(centre, then the 8 corners in Objectron order).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np

from ..errors import NerfLocBenchError


class ClipFormatError(NerfLocBenchError):
    """A clip on disk is malformed: truncated, wrong framing, inconsistent counts, bad values.

    The message names the clip and the problem. Readers raise this and nothing else on bad files.
    """


@dataclass
class ClipObject:
    """One annotated object of a clip, in the world frame.

    Attributes:
        object_id: the clip's id of the object (``Object.id``).
        category: class name (one of the nine Objectron classes, or ``"unknown"``).
        rotation: (3, 3) object -> world rotation, orthonormalised (det +1).
        translation: (3,) box centre in the world, metres.
        scale: (3,) FULL edge lengths along the object's x, y, z axes, metres.
    """

    object_id: int
    category: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: np.ndarray

    def keypoints_world(self) -> np.ndarray:
        """(9, 3) float64 metres, world frame: centre then the 8 corners in Objectron order
        (:func:`nerflocbench.geometry.boxes.corners_from_box` of the box's pose)."""
        from ..geometry.boxes import corners_from_box
        return np.asarray(corners_from_box(np.array(self.rotation, dtype=np.float64),
                                           np.array(self.translation, dtype=np.float64),
                                           np.array(self.scale, dtype=np.float64)))


@dataclass
class FrameAnnotation:
    """Annotations of one object in one frame, as stored in the file.

    Attributes:
        keypoints_2d: (9, 2) pixels in the decoded portrait frame.
        keypoints_3d: (9, 3) metres in that frame's OpenCV camera frame.
        visibility: the annotated visibility value (float, as in the file).
    """

    keypoints_2d: np.ndarray
    keypoints_3d: np.ndarray
    visibility: float


@dataclass
class Clip:
    """A posed video clip with annotated 3D boxes.

    Attributes:
        clip_id: e.g. ``"chair/batch-24/33"`` or a folder name.
        width, height: size of the decoded (portrait) frames, pixels.
        intrinsics: (N, 3, 3) float64, pixels of the decoded portrait frames.
        cam_to_world: (N, 4, 4) float64, OpenCV camera axes -> world, metres.
        timestamps: (N,) float64 seconds (ARFrame timestamps for Objectron).
        objects: the annotated objects (world frame).
        annotations: per frame, a dict object_id -> :class:`FrameAnnotation` (may be empty for
            frames or objects without annotation).
        points_world: (P, 3) float64 metres, the capture's own 3D points (ARKit raw feature
            points of all frames, unique by identifier where ids exist), for scene bounds.
        plane_transforms: (A, 4, 4) float64, plane anchors' plane-to-world transforms.
        source_format: ``"objectron"``, ``"nerfstudio"`` or ``"memory"``.
        path: where the clip was read from (``None`` for in-memory clips).
        up_world: (3,) unit "up" (against gravity) in the world frame, from the capture
            (ARKit's world +y for Objectron and synthetic clips; readers of other formats
            set it from their own poses); ``None`` -> +y. Never from the annotations.
    """

    clip_id: str
    width: int
    height: int
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    timestamps: np.ndarray
    objects: list[ClipObject]
    annotations: list[dict[int, FrameAnnotation]] = field(default_factory=list)
    points_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    plane_transforms: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    source_format: str = "memory"
    path: str | None = None
    up_world: np.ndarray | None = None
    #: frame i -> (H, W, 3) uint8 RGB; ``None`` when the clip was read without its video.
    frame_reader: Callable[[int], np.ndarray] | None = field(default=None, repr=False)
    #: optional fast sequential iterator over all frames (a decoder reads in order cheaply).
    frame_iterator: Callable[[], Iterator[np.ndarray]] | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ frames
    @property
    def num_frames(self) -> int:
        """Number of frames N (video frames = ARFrames = frame annotations)."""
        return int(self.cam_to_world.shape[0])

    @property
    def has_video(self) -> bool:
        return self.frame_reader is not None

    def _require_video(self) -> None:
        if self.frame_reader is None:
            raise NerfLocBenchError(
                f"clip {self.clip_id}: frames are unavailable (read without its video)")

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as (H, W, 3) uint8 RGB, portrait, decoded on demand."""
        self._require_video()
        if not 0 <= i < self.num_frames:
            raise IndexError(f"clip {self.clip_id}: frame {i} out of range 0..{self.num_frames - 1}")
        return self.frame_reader(i)

    def iter_frames(self) -> Iterator[np.ndarray]:
        """Yield every frame in order, (H, W, 3) uint8 RGB, one at a time."""
        self._require_video()
        if self.frame_iterator is not None:
            yield from self.frame_iterator()
        else:
            for i in range(self.num_frames):
                yield self.frame_reader(i)

    # ------------------------------------------------------------- annotations
    def object(self, object_id: int) -> ClipObject:
        for obj in self.objects:
            if obj.object_id == object_id:
                return obj
        raise KeyError(f"clip {self.clip_id}: no object with id {object_id}")

    def _annotation(self, i: int, object_id: int) -> FrameAnnotation:
        if not 0 <= i < self.num_frames:
            raise IndexError(f"clip {self.clip_id}: frame {i} out of range 0..{self.num_frames - 1}")
        ann = self.annotations[i].get(object_id) if i < len(self.annotations) else None
        if ann is None:
            raise KeyError(f"clip {self.clip_id}: frame {i} has no annotation of object {object_id}")
        return ann

    def keypoints_2d(self, i: int, object_id: int) -> np.ndarray:
        """(9, 2) annotated keypoints of the object in frame ``i``, pixels of the portrait frame."""
        return self._annotation(i, object_id).keypoints_2d

    def keypoints_3d(self, i: int, object_id: int) -> np.ndarray:
        """(9, 3) annotated keypoints in frame ``i``'s OpenCV camera frame, metres."""
        return self._annotation(i, object_id).keypoints_3d

    def visibility(self, i: int, object_id: int) -> float:
        """The annotated visibility of the object in frame ``i`` (value from the file)."""
        return float(self._annotation(i, object_id).visibility)

    # ----------------------------------------------------------------- helpers
    def world_up(self) -> np.ndarray:
        """(3,) unit up direction in the world frame (``up_world``, default ARKit's +y)."""
        up = np.array([0.0, 1.0, 0.0]) if self.up_world is None else \
            np.asarray(self.up_world, dtype=np.float64).reshape(3)
        return up / max(float(np.linalg.norm(up)), 1e-12)

    def world_to_camera(self, i: int) -> np.ndarray:
        """(4, 4) world -> OpenCV camera of frame ``i``."""
        from ..geometry.cameras import invert_pose
        return invert_pose(self.cam_to_world[i])

    def trajectory_length(self) -> float:
        """Total path length of the camera centres, metres."""
        c = self.cam_to_world[:, :3, 3]
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0


def frames_from_arrays(frames: Sequence[np.ndarray]) -> Callable[[int], np.ndarray]:
    """A ``frame_reader`` over frames held in memory (for in-memory and test clips)."""
    return lambda i: frames[i]
