"""KITTI readers and writers: velodyne, label_02 / label_2, calib, oxts and poses, seqmaps and splits,
AB3DMOT detections, tracking and object roots."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # every name, for static type checkers
    from dft_data.kitti.calib import Calib, format_calib, read_calib, write_calib  # noqa: F401
    from dft_data.kitti.detections import read_ab3dmot_detections, write_ab3dmot_detections  # noqa: F401
    from dft_data.kitti.labels import (  # noqa: F401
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
    from dft_data.kitti.oxts import (  # noqa: F401
        OXTS_FIELDS,
        ego_motion,
        lidar_poses,
        oxts_to_world_from_imu,
        read_oxts,
        world_from_imu_to_oxts,
        write_oxts,
    )
    from dft_data.kitti.root import ObjectRoot, TrackingRoot  # noqa: F401
    from dft_data.kitti.splits import (  # noqa: F401
        SPLITS,
        read_seqmap,
        resolve_sequences,
        split_sequences,
        write_seqmap,
    )
    from dft_data.kitti.validate import validate_object_root, validate_tracking_root  # noqa: F401
    from dft_data.kitti.velodyne import read_velodyne, write_velodyne  # noqa: F401

# Each name is imported from its module on first use (PEP 562), so that importing one submodule (a pool
# worker reading scans through dft_data.kitti.velodyne) does not import them all (pandas, scipy).
_SOURCE = {
    "calib": ("Calib", "format_calib", "read_calib", "write_calib"),
    "detections": ("read_ab3dmot_detections", "write_ab3dmot_detections"),
    "labels": ("LABEL_COLUMNS", "OBJECT_COLUMNS", "OBJECT_TYPES", "TRACKING_TYPES", "labels_to_lidar_boxes",
               "lidar_boxes_to_labels", "read_object_labels", "read_tracking_labels", "write_object_labels",
               "write_tracking_labels"),
    "oxts": ("OXTS_FIELDS", "ego_motion", "lidar_poses", "oxts_to_world_from_imu", "read_oxts",
             "world_from_imu_to_oxts", "write_oxts"),
    "root": ("ObjectRoot", "TrackingRoot"),
    "splits": ("SPLITS", "read_seqmap", "resolve_sequences", "split_sequences", "write_seqmap"),
    "validate": ("validate_object_root", "validate_tracking_root"),
    "velodyne": ("read_velodyne", "write_velodyne"),
}
_MODULE_OF = {name: module for module, names in _SOURCE.items() for name in names}


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = sorted(_MODULE_OF)
