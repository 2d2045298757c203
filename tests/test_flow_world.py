"""The tiny flow world of :func:`helpers.build_world` (KITTI tracking root with exact simulator truth)
checked against itself: its labels hold its points, its oxts give its ego motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from helpers import build_world, ego_pose

from dft_data.geometry import points_in_boxes
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.root import TrackingRoot


def test_world_labels_hold_their_points(tmp_path: Path) -> None:
    root = TrackingRoot(build_world(tmp_path, frames=3))
    assert root.scan_frames("0000") == [0, 1, 2] and root.has_oxts("0000")
    df = root.labels("0000")
    f0 = df[df["frame"] == 0]
    boxes = labels_to_lidar_boxes(f0, root.calib("0000"))
    truth = np.load(tmp_path / "training" / "sim_flow" / "0000" / "000000.npz")
    idx = points_in_boxes(root.read_scan("0000", 0), boxes, 0.02)
    obj = truth["track_id"] >= 0
    np.testing.assert_array_equal(f0["track_id"].to_numpy()[idx[obj]], truth["track_id"][obj])
    assert (idx[~obj] == -1).all()
    poses = root.lidar_poses("0000")
    want = (ego_pose(1).inverse() @ ego_pose(0)).as_matrix()
    np.testing.assert_allclose(np.linalg.inv(poses[1]) @ poses[0], want, atol=1e-6)
