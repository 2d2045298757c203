"""Helpers the test modules share: where the real data is, small synthetic roots (the flow world with
exact simulator truth, a tracking root with scans, a label-only root of given tracks), perfect detections
and the invariants of an augmented pair."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_bench.model.config import BackboneConfig, ModelConfig
from dft_data.atomic import write_npz
from dft_data.flow.pairs import FramePair
from dft_data.geometry import SE3, bev_intersection, box_motion, points_in_boxes
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import lidar_boxes_to_labels, write_tracking_labels
from dft_data.kitti.oxts import world_from_imu_to_oxts, write_oxts
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import write_velodyne

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
KITTI_TRACKING = SHARED_DATA / "kitti_tracking"
KITTI_OBJECT = SHARED_DATA / "kitti_object_samples"
REAL_CALIB = KITTI_TRACKING / "calib" / "0000.txt"

#: A joint-model config small enough to train a few steps in a test (set-abstraction backbone).
SMALL_MODEL = ModelConfig(
    num_keypoints=96,
    input_points=900,
    point_range=(-40.0, -40.0, -3.0, 40.0, 40.0, 1.0),
    backbone=BackboneConfig(sa1_k=8, sa1_channels=(8, 16), sa2_k=8, sa2_channels=(16, 16)),
    det_channels=16,
    flow_channels=16,
    cost_channels=(16,),
    flow_k=8,
    flow_conv_weights=4,
    flow_conv_channels=(16,),
    flow_mlp_channels=(16,),
    min_votes=1,
)


# --- the flow world: boxes with fixed surface points, exact flow truth in training/sim_flow -----------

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


def ego_pose(t: int) -> SE3:
    """world_SE3_lidar: the lidar 1.73 m above the ground, driving and turning."""
    return SE3.from_yaw(0.02 * t, [1.1 * t, 0.06 * t * t, 1.73])


def _object_pose(k: int, t: int) -> SE3:
    """world_SE3_box of object k at frame t (box centre at h/2 above the ground)."""
    _, _, _, h, x0, y0, yaw0, vx, vy, rate = OBJECTS[k]
    return SE3.from_yaw(yaw0 + np.deg2rad(rate) * t, [x0 + vx * t, y0 + vy * t, h / 2])


def build_world(root: Path, seqs: int = 1, frames: int = 6, seed: int = 0, oxts: bool = True) -> Path:
    """Write the tiny world (``seqs`` sequences of ``frames`` frames) under root; returns root."""
    calib = read_calib(REAL_CALIB)
    base = root / "training"
    lidar_SE3_imu = calib.lidar_SE3_imu
    for s in range(seqs):
        seq = f"{s:04d}"
        rng = np.random.default_rng([seed, s])
        local = [_surface_points(o[1], o[2], o[3], 400, rng) for o in OBJECTS]
        rows = []
        for t in range(frames):
            lidar_SE3_world = ego_pose(t).inverse()
            poses = [lidar_SE3_world @ _object_pose(k, t) for k in range(len(OBJECTS))]
            sizes = [o[1:4] for o in OBJECTS]
            all_boxes = np.array([[*q.translation, *d, q.yaw] for q, d in zip(poses, sizes, strict=True)])
            ks = [k for k in range(len(OBJECTS)) if not (k == ENDING_TRACK and t == frames - 1)]
            types = [OBJECTS[k][0] for k in ks]
            rows.append(lidar_boxes_to_labels(all_boxes[ks], calib, types, track_ids=ks, frames=t))
            # ground around the ego vehicle, minus the objects' footprints (they hide it)
            ego = ego_pose(t).translation
            ground = np.column_stack([rng.uniform(-35, 35, (3000, 2)) + ego[:2], np.zeros(3000)])
            ground_l = lidar_SE3_world.transform_from(ground)
            clear = np.hstack([all_boxes[:, :3], all_boxes[:, 3:6] + 2 * 0.3, all_boxes[:, 6:]])  # every way
            ground_l = ground_l[points_in_boxes(ground_l, clear) < 0]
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
            world_from_imu = np.array([(ego_pose(t) @ lidar_SE3_imu).as_matrix() for t in range(frames)])
            oxts_rows = world_from_imu_to_oxts(world_from_imu, 49.01, 8.43, 116.4)
            write_oxts(base / "oxts" / f"{seq}.txt", oxts_rows)
    return root


def _true_flow(p: NDArray[np.float64], ids: NDArray[np.int64], t: int) -> NDArray[np.float32]:
    """Exact motion of the points (N, 3) of frame t (lidar t) to frame t+1 (lidar t+1)."""
    lidar1_SE3_lidar0 = ego_pose(t + 1).inverse() @ ego_pose(t)
    moved = lidar1_SE3_lidar0.transform_from(p)
    for k in range(len(OBJECTS)):
        sel = ids == k
        motion = ego_pose(t + 1).inverse() @ _object_pose(k, t + 1)
        motion = motion @ _object_pose(k, t).inverse() @ ego_pose(t)
        moved[sel] = motion.transform_from(p[sel])
    return (moved - p).astype(np.float32)


def true_yaw_change_deg(k: int) -> float:
    """The world yaw rate of object k (deg per frame)."""
    return float(OBJECTS[k][9])


# --- a tracking root with scans, labels, calib and oxts ---------------------------------------------


def make_root(
    base: Path, nested: bool = True, frames: dict[str, int] | None = None,
    missing: dict[str, list[int]] | None = None, oxts: bool = True, seed: int = 0,
) -> Path:
    """A small KITTI tracking root: per sequence two tracked cars driving ahead and a DontCare row per
    frame, 60-point scans (half on the cars, half on the ground), oxts of a straight 10 m/s drive and
    the real calibration of sequence 0000."""
    frames = frames if frames is not None else {"0000": 12, "0001": 10}
    missing = missing or {}
    part = base / "training" if nested else base
    calib = read_calib(REAL_CALIB)
    for si, (seq, n) in enumerate(frames.items()):
        rng = np.random.default_rng([seed, si])
        write_calib(part / "calib" / f"{seq}.txt", calib)
        rows = []
        for f in range(n):
            boxes = np.array([[10.0 + 0.5 * f, 2.0, -0.9, 4.0, 1.8, 1.5, 0.02 * f],
                              [20.0 - 0.3 * f, -3.0, -0.8, 4.2, 1.9, 1.6, np.pi]])
            df = lidar_boxes_to_labels(boxes, calib, ["Car", "Van"], [0, 1], f)
            dontcare = df.iloc[:1].assign(type="DontCare", track_id=-1, h=-1000.0, w=-1000.0, l=-1000.0,
                                          x=-10.0, y=-1.0, z=-1.0, ry=-10.0, alpha=-10.0)
            rows += [df, dontcare]
            if f in missing.get(seq, []):
                continue
            on_cars = np.concatenate([b[:3] + rng.uniform(-0.4, 0.4, (15, 3)) for b in boxes])
            background = np.column_stack([rng.uniform(-40, 40, (30, 2)), np.full(30, -1.75)])  # ground
            pts = np.column_stack([np.vstack([on_cars, background]), rng.uniform(0, 1, 60)])
            write_velodyne(part / "velodyne" / seq / f"{f:06d}.bin", pts)
        write_tracking_labels(part / "label_02" / f"{seq}.txt", pd.concat(rows, ignore_index=True))
        if oxts:
            poses = np.tile(np.eye(4), (n, 1, 1))
            poses[:, 0, 3] = np.arange(n) * 1.0
            write_oxts(part / "oxts" / f"{seq}.txt", world_from_imu_to_oxts(poses, 49.0, 8.4, 110.0))
    return base


# --- a label-only root of given tracks, and perfect detections ---------------------------------------


def make_label_root(
    path: Path, tracks: list[dict], seq: str = "0000", frames: int | None = None
) -> TrackingRoot:
    """A label-only KITTI tracking root: each track dict has id, type, frames, start (x, y) lidar,
    velocity (m/frame), occluded; boxes of the type's usual size heading along +x (real calibration of
    sequence 0000)."""
    calib = read_calib(REAL_CALIB)
    sizes = {
        "Car": (4.0, 1.7, 1.5),
        "Pedestrian": (0.8, 0.6, 1.75),
        "Cyclist": (1.8, 0.6, 1.7),
        "Van": (5.0, 2.0, 2.2),
    }
    rows = []
    for t in tracks:
        f = np.asarray(t["frames"])
        x = t["start"][0] + t.get("v", (0.0, 0.0))[0] * f
        y = t["start"][1] + t.get("v", (0.0, 0.0))[1] * f
        ln, w, h = sizes[t["type"]]
        boxes = np.column_stack(
            [x, y, np.full(len(f), -1.73 + h / 2), np.full((len(f), 3), (ln, w, h)), np.zeros(len(f))]
        )
        rows.append(
            lidar_boxes_to_labels(
                boxes,
                calib,
                t["type"],
                track_ids=np.full(len(f), t["id"]),
                frames=f,
                occluded=np.full(len(f), t.get("occluded", 0)),
            )
        )
    lab = pd.concat(rows, ignore_index=True).sort_values(["frame", "track_id"], kind="stable")
    if frames is not None and lab["frame"].max() < frames - 1:
        # a DontCare row in the last frame fixes the sequence length
        last = lab.iloc[[0]].assign(frame=frames - 1, type="DontCare", track_id=-1)
        lab = pd.concat([lab, last], ignore_index=True)
    write_tracking_labels(path / "training" / "label_02" / f"{seq}.txt", lab.reset_index(drop=True))
    write_calib(path / "training" / "calib" / f"{seq}.txt", calib)
    return TrackingRoot(path)


def write_dets(
    root: TrackingRoot, out: Path, seq: str, keep: dict[int, set[int]] | None = None, score: float = 5.0
) -> None:
    """Perfect detections (the labels with a score), only frames ``keep[track]`` of the tracks in ``keep``."""
    lab = root.labels(seq)
    lab = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])]
    if keep is not None:
        ok = [
            keep.get(int(t), None) is None or int(f) in keep[int(t)]
            for t, f in zip(lab["track_id"], lab["frame"], strict=True)
        ]
        lab = lab[ok]
    write_tracking_labels(out / f"{seq}.txt", lab.assign(score=score, track_id=-1).reset_index(drop=True))


# --- augmented pairs ---------------------------------------------------------------------------------


def assert_pair_invariants(pair: FramePair, margin: float = 1e-3) -> None:
    """No BEV overlap inside a frame; object points of frame 1 moved by their flow lie in their box at t;
    that flow is the box transformation. Object points are those deeper than ``margin`` inside a box:
    float32 rounding of the global maps may carry a ground point that touched a box face just inside."""
    for boxes in (pair.boxes1, pair.boxes2):
        inter = bev_intersection(boxes, boxes)
        np.fill_diagonal(inter, 0.0)
        assert (inter <= 1e-9).all()
    inner = pair.boxes1.copy()
    inner[:, 3:6] -= 2.0 * margin  # shrunk on every side, height included
    idx = points_in_boxes(pair.points1, inner)
    row_t = {int(t): j for j, t in enumerate(pair.track_ids2)}
    for m in np.unique(idx[idx >= 0]):
        j = row_t.get(int(pair.track_ids1[m]))
        sel = (idx == m) & pair.valid
        if j is None or not sel.any():
            continue
        p = pair.points1[sel, :3].astype(np.float64)
        moved = p + pair.flow[sel]
        outer = pair.boxes2[j : j + 1].copy()
        outer[:, 3:6] += 2.0 * margin
        assert (points_in_boxes(moved, outer) == 0).all()
        expect = box_motion(pair.boxes1[m], pair.boxes2[j]).transform_from(p)
        np.testing.assert_allclose(moved, expect, atol=1e-3)
