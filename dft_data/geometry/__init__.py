"""The one geometry module: SE3, boxes, points in boxes, rotated IoU, camera projection."""

from dft_data.geometry.boxes import (
    as_boxes,
    bev_corners,
    box_corners,
    box_motion,
    box_motions,
    box_pose,
    box_poses,
    grow_boxes,
    kernel_points,
    points_in_boxes,
    points_in_boxes_mask,
    points_in_boxes_reference,
    points_to_box_local,
    transform_boxes,
)
from dft_data.geometry.camera import (
    KITTI_IMAGE_SIZE,
    alpha_from_ry,
    camera_to_lidar_boxes,
    lidar_to_camera_boxes,
    project_boxes,
)
from dft_data.geometry.iou import bev_intersection, bev_iou, bev_iou_reference, giou_3d, iou_3d
from dft_data.geometry.se3 import SE3, rot_z, wrap_angle

__all__ = [
    "SE3",
    "KITTI_IMAGE_SIZE",
    "alpha_from_ry",
    "as_boxes",
    "bev_corners",
    "bev_intersection",
    "bev_iou",
    "bev_iou_reference",
    "box_corners",
    "box_motion",
    "box_motions",
    "box_pose",
    "box_poses",
    "camera_to_lidar_boxes",
    "giou_3d",
    "grow_boxes",
    "iou_3d",
    "kernel_points",
    "lidar_to_camera_boxes",
    "points_in_boxes",
    "points_in_boxes_mask",
    "points_in_boxes_reference",
    "points_to_box_local",
    "project_boxes",
    "rot_z",
    "transform_boxes",
    "wrap_angle",
]
