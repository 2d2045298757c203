"""KITTI readers and writers: velodyne, label_02 / label_2, calib, oxts and poses, seqmaps and splits,
AB3DMOT detections, tracking and object roots."""

from dft_data.kitti.calib import Calib, format_calib, read_calib, write_calib
from dft_data.kitti.detections import read_ab3dmot_detections, write_ab3dmot_detections
from dft_data.kitti.labels import (
    LABEL_COLUMNS,
    OBJECT_COLUMNS,
    OBJECT_TYPES,
    TRACKING_TYPES,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
    read_object_labels,
    read_tracking_labels,
    write_object_labels,
    write_tracking_labels,
)
from dft_data.kitti.oxts import (
    OXTS_FIELDS,
    ego_motion,
    lidar_poses,
    oxts_to_world_from_imu,
    read_oxts,
    world_from_imu_to_oxts,
    write_oxts,
)
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.splits import SPLITS, read_seqmap, resolve_sequences, split_sequences, write_seqmap
from dft_data.kitti.validate import validate_object_root, validate_tracking_root
from dft_data.kitti.velodyne import read_velodyne, write_velodyne

__all__ = [
    "LABEL_COLUMNS",
    "OBJECT_COLUMNS",
    "OBJECT_TYPES",
    "OXTS_FIELDS",
    "SPLITS",
    "TRACKING_TYPES",
    "Calib",
    "ObjectRoot",
    "TrackingRoot",
    "ego_motion",
    "format_calib",
    "labels_to_lidar_boxes",
    "lidar_boxes_to_labels",
    "lidar_poses",
    "oxts_to_world_from_imu",
    "read_ab3dmot_detections",
    "read_calib",
    "read_object_labels",
    "read_oxts",
    "read_seqmap",
    "read_tracking_labels",
    "read_velodyne",
    "resolve_sequences",
    "split_sequences",
    "validate_object_root",
    "validate_tracking_root",
    "world_from_imu_to_oxts",
    "write_ab3dmot_detections",
    "write_calib",
    "write_object_labels",
    "write_oxts",
    "write_seqmap",
    "write_tracking_labels",
    "write_velodyne",
]
