"""A tiny KITTI tracking root with exact simulator truth for the flow tests (and checks of it).

Objects are boxes whose surface points are fixed in the box frame, moving with chosen yaw rates and
velocities in a world with a flat ground; the ego vehicle drives and turns. Labels are written with
KITTI's 1 cm precision, oxts through the devkit conversion, truth in ``training/sim_flow``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.atomic import write_npz
from dft_data.geometry import SE3, points_in_boxes
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, lidar_boxes_to_labels, write_tracking_labels
from dft_data.kitti.oxts import world_SE3_imu_to_oxts, write_oxts
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import write_velodyne

CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_tracking" / "calib" / "0000.txt"

# (type, l, w, h, start x, start y, yaw0, velocity x, velocity y (m/frame), yaw rate (deg/frame))
OBJECTS = (
    ("Car", 4.2, 1.8, 1.5, 12.0, 4.0, 0.3, 0.9, 0.1, 0.0),
    ("Car", 4.0, 1.7, 1.4, 15.0, -6.0, -0.5, 0.4, 0.6, 3.0),
    ("Van", 5.0, 2.0, 2.1, 25.0, 2.0, 1.2, -0.3, 0.5, 8.0),
    ("Pedestrian", 0.8, 0.6, 1.7, 8.0, -2.0, 2.0, 0.1, 0.1, 15.0),
    ("Cyclist", 1.8, 0.6, 1.7, 18.0, 9.0, -2.5, 0.5, -0.2, 5.0),
)
ENDING_TRACK = 4  # the cyclist's track has no box in the last frame


def _surface_points(l: float, w: float, h: float, n: int, rng: np.random.Generator) -> NDArray[np.float64]:  # noqa: E741
    """n points on the four sides and the top of a box (box frame), 1 cm inside the faces."""
    hl, hw, hh = l / 2 - 0.01, w / 2 - 0.01, h / 2 - 0.01
    u = rng.uniform(-1, 1, (n, 3)) * [hl, hw, hh]
    face = rng.integers(0, 5, n)
    u[face == 0, 0], u[face == 1, 0] = hl, -hl
    u[face == 2, 1], u[face == 3, 1] = hw, -hw
    u[face == 4, 2] = hh
    return u


def _ego_pose(t: int) -> SE3:
    """world_SE3_lidar: the lidar 1.73 m above the ground, driving and turning."""
    return SE3.from_yaw(0.02 * t, [1.1 * t, 0.06 * t * t, 1.73])


def _object_pose(k: int, t: int) -> SE3:
    """world_SE3_box of object k at frame t (box centre at h/2 above the ground)."""
    _, _, _, h, x0, y0, yaw0, vx, vy, rate = OBJECTS[k]
    return SE3.from_yaw(yaw0 + np.deg2rad(rate) * t, [x0 + vx * t, y0 + vy * t, h / 2])


def build_world(root: Path, seqs: int = 1, frames: int = 6, seed: int = 0, oxts: bool = True) -> Path:
    """Write the tiny world (``seqs`` sequences of ``frames`` frames) under root; returns root."""
    calib = read_calib(CALIB)
    base = root / "training"
    lidar_SE3_imu = calib.lidar_SE3_imu
    for s in range(seqs):
        seq = f"{s:04d}"
        rng = np.random.default_rng([seed, s])
        local = [_surface_points(o[1], o[2], o[3], 400, rng) for o in OBJECTS]
        rows = []
        for t in range(frames):
            lidar_SE3_world = _ego_pose(t).inverse()
            poses = [lidar_SE3_world @ _object_pose(k, t) for k in range(len(OBJECTS))]
            sizes = [o[1:4] for o in OBJECTS]
            all_boxes = np.array([[*q.translation, *d, q.yaw] for q, d in zip(poses, sizes, strict=True)])
            ks = [k for k in range(len(OBJECTS)) if not (k == ENDING_TRACK and t == frames - 1)]
            types = [OBJECTS[k][0] for k in ks]
            rows.append(lidar_boxes_to_labels(all_boxes[ks], calib, types, track_ids=ks, frames=t))
            # ground around the ego vehicle, minus the objects' footprints (they hide it)
            ego = _ego_pose(t).translation
            ground = np.column_stack([rng.uniform(-35, 35, (3000, 2)) + ego[:2], np.zeros(3000)])
            ground_l = lidar_SE3_world.transform_from(ground)
            ground_l = ground_l[points_in_boxes(ground_l, all_boxes, 0.3) < 0]
            pts = np.vstack([ground_l, *[q.transform_from(u) for q, u in zip(poses, local, strict=True)]])
            owner = [np.full(len(ground_l), -1), *(np.full(len(u), k) for k, u in enumerate(local))]
            ids = np.concatenate(owner)
            order = rng.permutation(len(pts))
            pts, ids = pts[order], ids[order]
            scan = np.column_stack([pts, rng.uniform(0, 1, len(pts))]).astype(np.float32)
            write_velodyne(base / "velodyne" / seq / f"{t:06d}.bin", scan)
            if t + 1 < frames:
                truth = _true_flow(scan[:, :3].astype(np.float64), ids, t)
                write_npz(base / "sim_flow" / seq / f"{t:06d}.npz", flow=truth, track_id=ids.astype(np.int32))
        df = pd.concat(rows, ignore_index=True)
        write_tracking_labels(base / "label_02" / f"{seq}.txt", df, precision=2)
        write_calib(base / "calib" / f"{seq}.txt", calib)
        if oxts:
            world_SE3_imu = np.array([(_ego_pose(t) @ lidar_SE3_imu).as_matrix() for t in range(frames)])
            write_oxts(base / "oxts" / f"{seq}.txt", world_SE3_imu_to_oxts(world_SE3_imu, 49.01, 8.43, 116.4))
    return root


def _true_flow(p: NDArray[np.float64], ids: NDArray[np.int64], t: int) -> NDArray[np.float32]:
    """Exact motion of the points (N, 3) of frame t (lidar t) to frame t+1 (lidar t+1)."""
    lidar1_SE3_lidar0 = _ego_pose(t + 1).inverse() @ _ego_pose(t)
    moved = lidar1_SE3_lidar0.transform_from(p)
    for k in range(len(OBJECTS)):
        sel = ids == k
        motion = _ego_pose(t + 1).inverse() @ _object_pose(k, t + 1)
        motion = motion @ _object_pose(k, t).inverse() @ _ego_pose(t)
        moved[sel] = motion.transform_from(p[sel])
    return (moved - p).astype(np.float32)


def true_yaw_change_deg(k: int) -> float:
    """The world yaw rate of object k (deg per frame)."""
    return float(OBJECTS[k][9])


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
    want = (_ego_pose(1).inverse() @ _ego_pose(0)).as_matrix()
    np.testing.assert_allclose(np.linalg.inv(poses[1]) @ poses[0], want, atol=1e-6)
