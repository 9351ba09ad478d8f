"""Geometry: camera conventions, oriented boxes (Objectron keypoints) and exact 3D IoU.

Everything accepts numpy arrays or torch tensors, batched over leading dimensions (the
rotation constructors and ``look_at``: numpy). Where each convention lives:
:mod:`nerflocbench.geometry.conventions`.
"""

from .boxes import (BOX_EDGES, BOX_FACES, UNIT_BOX_KEYPOINTS, box_from_corners, box_volume,
                    corners_from_box, fit_box_corners)
from .cameras import (ARKIT_TO_OPENCV, OPENGL_TO_OPENCV, arkit_to_opencv_points,
                      arkit_to_opencv_pose, camera_rays, camera_to_world, corner_visibility,
                      in_image, invert_pose, is_torch, landscape_intrinsics, look_at,
                      opencv_to_arkit_points, opencv_to_arkit_pose, opencv_to_opengl_pose,
                      opengl_to_opencv_pose, outside_image, pixel_centers, portrait_intrinsics,
                      project, scale_intrinsics, transform_points, world_to_camera)
from .conventions import OBJECTRON_CLASSES
from .iou import (intersection_volume_3d, iou_3d, iou_3d_matrix, reference_iou_3d,
                  symmetric_iou_3d)
from .rotations import nearest_rotation, rot_x, rot_y, rot_z

__all__ = [
    "UNIT_BOX_KEYPOINTS", "BOX_EDGES", "BOX_FACES", "corners_from_box", "box_from_corners",
    "fit_box_corners", "box_volume",
    "iou_3d", "iou_3d_matrix", "intersection_volume_3d", "symmetric_iou_3d", "reference_iou_3d",
    "ARKIT_TO_OPENCV", "OPENGL_TO_OPENCV", "arkit_to_opencv_pose", "opencv_to_arkit_pose",
    "arkit_to_opencv_points", "opencv_to_arkit_points", "opengl_to_opencv_pose",
    "opencv_to_opengl_pose", "portrait_intrinsics", "landscape_intrinsics", "scale_intrinsics",
    "invert_pose", "transform_points", "world_to_camera", "camera_to_world", "project",
    "pixel_centers", "camera_rays", "look_at", "in_image", "outside_image", "corner_visibility",
    "is_torch", "rot_x", "rot_y", "rot_z", "nearest_rotation", "OBJECTRON_CLASSES",
]

# Issue 28: every function exported here runs under the toolkit's thread policy (one torch and
# one BLAS thread for the call, restored after: nerflocbench.threads.one_thread_kernels); the
# IoUs already do so in iou.py. Inside the toolkit the submodules are called directly.
from ..threads import kernel as _kernel  # noqa: E402

for _name in __all__:
    _f = globals()[_name]
    if _name != "is_torch" and callable(_f) and not hasattr(_f, "__wrapped__"):
        globals()[_name] = _kernel(_f, module=__name__)
del _name, _f
