"""KITTI ``label_02`` rows of one simulated frame: boxes from the exact poses, 2D boxes from P2,
truncation from the image and occlusion from the lidar hits.

Rules: an actor is labelled when it is in front of the camera, inside the image and hit by at least one
ray. It becomes a DontCare region (2D box only) when it is farther than ``dontcare_range_m`` or its 2D
box is lower than ``min_box_height_px``. Truncation levels: 0 when under 2 % of the projected box is
outside the image, 1 under 50 %, else 2. Occlusion from the share of the rays meeting the actor that hit
it first: 0 for >= 95 % (fully visible), 1 for >= 50 %, 2 for >= 10 %, else 3.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.geometry import project_boxes
from dft_data.kitti.labels import LABEL_COLUMNS, lidar_boxes_to_labels
from dft_data.synth.config import SynthConfig
from dft_data.synth.world import SequenceWorld


def lidar_boxes_at(world: SequenceWorld, t: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Boxes (K, 7) of all actors in frame t's lidar coordinates and whether each is present."""
    lidar_from_world = np.linalg.inv(world.world_from_lidar[t])
    boxes = np.zeros((len(world.agents), 7))
    present = np.zeros(len(world.agents), dtype=bool)
    for i, a in enumerate(world.agents):
        m = lidar_from_world @ a.world_from_box[t]
        boxes[i, :3] = m[:3, 3]
        boxes[i, 3:6] = a.dims
        boxes[i, 6] = np.arctan2(m[1, 0], m[0, 0])
        present[i] = a.present[t]
    return boxes, present


def truncation_level(fraction: NDArray[np.floating]) -> NDArray[np.float64]:
    f = np.asarray(fraction, dtype=np.float64)
    return np.where(f < 0.02, 0.0, np.where(f < 0.5, 1.0, 2.0))


def occlusion_level(hits: NDArray[np.integer], expected: NDArray[np.integer]) -> NDArray[np.int64]:
    share = np.asarray(hits, dtype=np.float64) / np.maximum(np.asarray(expected, dtype=np.float64), 1.0)
    level = np.where(share >= 0.95, 0, np.where(share >= 0.5, 1, np.where(share >= 0.1, 2, 3)))
    return level.astype(np.int64)


def frame_labels(
    world: SequenceWorld,
    t: int,
    hits: NDArray[np.integer],
    expected: NDArray[np.integer],
    config: SynthConfig,
) -> pd.DataFrame:
    """Label rows (:data:`LABEL_COLUMNS`) of frame t, objects by track id, then DontCare regions."""
    calib = world.calib
    boxes, present = lidar_boxes_at(world, t)
    xyxy, trunc, visible = project_boxes(boxes, calib.cam_from_lidar, calib.P2)
    cam_z = (
        (boxes[:, :3] @ calib.cam_from_lidar[:3, :3].T + calib.cam_from_lidar[:3, 3])[:, 2]
        if len(boxes)
        else np.zeros(0)
    )
    seen = present & visible & (cam_z > 0) & (np.asarray(hits) > 0)
    far = np.linalg.norm(boxes[:, :2], axis=1) > config.dontcare_range_m
    tiny = (xyxy[:, 3] - xyxy[:, 1]) < config.min_box_height_px
    obj = np.nonzero(seen & ~far & ~tiny)[0]
    dc = np.nonzero(seen & (far | tiny))[0]
    rows = lidar_boxes_to_labels(
        boxes[obj],
        calib,
        [world.agents[i].kind for i in obj],
        track_ids=[world.agents[i].track_id for i in obj],
        frames=t,
        truncated=truncation_level(trunc[obj]),
        occluded=occlusion_level(np.asarray(hits)[obj], np.asarray(expected)[obj]),
    )
    dontcare = pd.DataFrame(
        {
            "frame": np.full(len(dc), t, dtype=np.int64),
            "track_id": np.full(len(dc), -1, dtype=np.int64),
            "type": np.array(["DontCare"] * len(dc), dtype=object),
            "truncated": np.full(len(dc), -1.0),
            "occluded": np.full(len(dc), -1, dtype=np.int64),
            "alpha": np.full(len(dc), -10.0),
            "x1": xyxy[dc, 0],
            "y1": xyxy[dc, 1],
            "x2": xyxy[dc, 2],
            "y2": xyxy[dc, 3],
            "h": np.full(len(dc), -1000.0),
            "w": np.full(len(dc), -1000.0),
            "l": np.full(len(dc), -1000.0),
            "x": np.full(len(dc), -10.0),
            "y": np.full(len(dc), -1.0),
            "z": np.full(len(dc), -1.0),
            "ry": np.full(len(dc), -1.0),
        }
    )
    return pd.concat([rows[LABEL_COLUMNS], dontcare[LABEL_COLUMNS]], ignore_index=True)
