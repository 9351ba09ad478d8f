"""Geometry: camera conventions, oriented boxes (Objectron keypoints) and exact 3D IoU.

Everything accepts numpy arrays or torch tensors, batched over leading dimensions.
"""

from .boxes import (BOX_EDGES, BOX_FACES, UNIT_BOX_KEYPOINTS, box_from_corners, box_volume,
                    corners_from_box, fit_box_corners)
from .cameras import (ARKIT_TO_OPENCV, OPENGL_TO_OPENCV, arkit_to_opencv_points,
                      arkit_to_opencv_pose, camera_rays, camera_to_world, invert_pose,
                      landscape_intrinsics, opencv_to_arkit_points, opencv_to_arkit_pose,
                      opencv_to_opengl_pose, opengl_to_opencv_pose, pixel_centers,
                      portrait_intrinsics, project, scale_intrinsics, transform_points,
                      world_to_camera)
from .iou import (intersection_volume_3d, iou_3d, iou_3d_matrix, reference_iou_3d,
                  symmetric_iou_3d)

__all__ = [
    "UNIT_BOX_KEYPOINTS", "BOX_EDGES", "BOX_FACES", "corners_from_box", "box_from_corners",
    "fit_box_corners", "box_volume",
    "iou_3d", "iou_3d_matrix", "intersection_volume_3d", "symmetric_iou_3d", "reference_iou_3d",
    "ARKIT_TO_OPENCV", "OPENGL_TO_OPENCV", "arkit_to_opencv_pose", "opencv_to_arkit_pose",
    "arkit_to_opencv_points", "opencv_to_arkit_points", "opengl_to_opencv_pose",
    "opencv_to_opengl_pose", "portrait_intrinsics", "landscape_intrinsics", "scale_intrinsics",
    "invert_pose", "transform_points", "world_to_camera", "camera_to_world", "project",
    "pixel_centers", "camera_rays",
]
