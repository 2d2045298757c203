"""Build a GT database from a KITTI object root or a KITTI tracking root.

Every labelled object but DontCare is cut out of its scan: the points inside its lidar box (each box
tested on its own, so overlapping boxes both keep their shared points), moved into box-local
coordinates. Tracking roots also give a table of each track's consecutive-frame pairs with the real
rigid motion between them (ego motion removed where oxts are known).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from rich.progress import Progress

from dft_data.errors import DftInputError
from dft_data.geometry import SE3, box_poses, points_in_boxes, rot_z, transform_boxes, wrap_angle
from dft_data.gtdb.database import BOX_COLUMNS, OBJECT_COLUMNS, PAIR_COLUMNS, GTDatabase, write_gtdb
from dft_data.gtdb.difficulty import kitti_difficulty
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import ObjectRoot, TrackingRoot

Source = Literal["object", "tracking"]
SOURCES: tuple[str, ...] = ("object", "tracking")


def cut_objects(
    scan: NDArray[np.floating], boxes: NDArray[np.float64]
) -> tuple[list[NDArray[np.float32]], NDArray[np.int64]]:
    """The points of each box (M, 7) in a scan (N, 4), in box-local coordinates: a list of M float32
    arrays (n_m, 4) (x y z in the box frame, reflectance) and their sizes (M,)."""
    pts = np.asarray(scan, dtype=np.float32)
    poses = box_poses(boxes) if len(boxes) else np.zeros((0, 4, 4))
    out: list[NDArray[np.float32]] = []
    for j in range(len(boxes)):
        sel = pts[points_in_boxes(pts, boxes[j : j + 1]) == 0]
        local = (sel[:, :3].astype(np.float64) - poses[j, :3, 3]) @ poses[j, :3, :3]
        out.append(np.column_stack([local, sel[:, 3]]).astype(np.float32))
    return out, np.array([len(o) for o in out], dtype=np.int64)


def _object_rows(labels: pd.DataFrame, counts: NDArray[np.int64], boxes: NDArray[np.float64]) -> pd.DataFrame:
    """Table rows (without offsets) for the non-DontCare labels of one frame."""
    rows = pd.DataFrame(
        {
            "class": labels["type"].to_numpy(dtype=str),
            "difficulty": kitti_difficulty(
                (labels["y2"] - labels["y1"]).to_numpy(),
                labels["occluded"].to_numpy(),
                labels["truncated"].to_numpy(),
            ),
            "num_points": counts,
            "truncated": labels["truncated"].to_numpy(dtype=np.float64),
            "occluded": labels["occluded"].to_numpy(dtype=np.int64),
            **{c: labels[c].to_numpy(dtype=np.float64) for c in ("alpha", "x1", "y1", "x2", "y2")},
        }
    )
    for i, c in enumerate(BOX_COLUMNS):
        rows[c] = boxes[:, i]
    return rows


def _frame(
    scan: NDArray[np.float32], labels: pd.DataFrame, calib: Calib
) -> tuple[pd.DataFrame, list[NDArray[np.float32]], pd.DataFrame]:
    labels = labels[labels["type"] != "DontCare"].reset_index(drop=True)
    boxes = labels_to_lidar_boxes(labels, calib) if len(labels) else np.zeros((0, 7))
    pts, counts = cut_objects(scan, boxes)
    return _object_rows(labels, counts, boxes), pts, labels


def _object_frames(root: ObjectRoot) -> tuple[list[int], list[str]]:
    """Frames with a scan and labels, and a note for each frame that lacks one of them."""
    frames, skipped = [], []
    for f in root.frames():
        scan, labels = root.velodyne_path(f).is_file(), root.label_path(f).is_file()
        if scan and labels:
            frames.append(f)
        elif scan or labels:
            skipped.append(f"frame {f:06d}: {'no labels' if scan else 'no scan'}")
    if not frames:
        raise DftInputError(root.path, "no frame with both a scan and labels")
    return frames, skipped


def _iter_object(
    root: ObjectRoot, frames: list[int], progress: Progress
) -> Iterator[tuple[pd.DataFrame, list[NDArray[np.float32]]]]:
    task = progress.add_task("gtdb object frames", total=len(frames))
    for f in frames:
        rows, pts, _ = _frame(root.read_scan(f), root.labels(f), root.calib(f))
        rows["source"], rows["seq"], rows["frame"], rows["track_id"] = "object", "", f, -1
        yield rows, pts
        progress.advance(task)


def _tracking_jobs(root: TrackingRoot) -> tuple[list[tuple[str, int]], list[str]]:
    """(sequence, frame) of every labelled frame with a scan, and a note per sequence on the rest."""
    jobs, skipped = [], []
    for seq in root.sequences():
        if not (root.has_labels(seq) and root.has_calib(seq) and root.has_scans(seq)):
            skipped.append(f"sequence {seq}: needs labels, a calibration and scans")
            continue
        labelled = set(root.labels(seq)["frame"].tolist())
        scans = set(root.scan_frames(seq))
        jobs += [(seq, f) for f in sorted(labelled & scans)]
        missing = sorted(labelled - scans)
        if missing:
            shown = ", ".join(str(f) for f in missing[:6]) + (", ..." if len(missing) > 6 else "")
            skipped.append(f"sequence {seq}: {len(missing)} labelled frames without a scan ({shown})")
    if not jobs:
        raise DftInputError(root.path, "no sequence with scans, labels and a calibration")
    return jobs, skipped


def _iter_tracking(
    root: TrackingRoot, jobs: list[tuple[str, int]], progress: Progress
) -> Iterator[tuple[pd.DataFrame, list[NDArray[np.float32]]]]:
    task = progress.add_task("gtdb tracking frames", total=len(jobs))
    current: tuple[str, pd.DataFrame, Calib] | None = None
    for seq, f in jobs:
        if current is None or current[0] != seq:
            current = (seq, root.labels(seq), root.calib(seq))
        _, labels, calib = current
        rows, pts, kept = _frame(root.read_scan(seq, f), labels[labels["frame"] == f], calib)
        rows["source"], rows["seq"], rows["frame"] = "tracking", seq, f
        rows["track_id"] = kept["track_id"].to_numpy(dtype=np.int64)
        yield rows, pts
        progress.advance(task)


def track_pairs(objects: pd.DataFrame, poses: dict[str, NDArray[np.float64] | None]) -> pd.DataFrame:
    """Consecutive-frame pairs (t-1, t) of every track in the object table, with the track's motion in
    the t-1 box frame: ``dx dy dz`` (m) and ``dyaw`` (rad) of ``inv(lidar_tm1_SE3_box_tm1) @
    lidar_tm1_SE3_lidar_t @ lidar_t_SE3_box_t``; ``poses[seq]`` are ``world_SE3_lidar`` (F, 4, 4) or None
    (then the ego motion is taken as identity and ``ego_known`` is False)."""
    o = objects.reset_index(drop=True)
    o = o.assign(entry=np.arange(len(o)))
    t = o[o["track_id"] >= 0][["seq", "track_id", "frame", "entry"]]
    nxt = t.assign(frame=t["frame"] - 1)
    m = t.merge(nxt, on=["seq", "track_id", "frame"], suffixes=("_tm1", "_t")).sort_values(
        ["seq", "track_id", "frame"], kind="stable"
    )
    out = pd.DataFrame(
        {
            "seq": m["seq"].to_numpy(dtype=str),
            "track_id": m["track_id"].to_numpy(dtype=np.int64),
            "frame_tm1": m["frame"].to_numpy(dtype=np.int64),
            "frame_t": m["frame"].to_numpy(dtype=np.int64) + 1,
            "entry_tm1": m["entry_tm1"].to_numpy(dtype=np.int64),
            "entry_t": m["entry_t"].to_numpy(dtype=np.int64),
        }
    )
    boxes = o[list(BOX_COLUMNS)].to_numpy(dtype=np.float64)
    b0 = boxes[out["entry_tm1"].to_numpy()]
    b1 = boxes[out["entry_t"].to_numpy()].copy()
    known = np.zeros(len(out), dtype=bool)
    for seq in np.unique(out["seq"].to_numpy()):
        p = poses.get(str(seq))
        if p is None:
            continue
        for i in np.flatnonzero(out["seq"].to_numpy() == seq):
            tm1, tt = int(out.at[i, "frame_tm1"]), int(out.at[i, "frame_t"])
            if tt < len(p):
                lidar_tm1_SE3_lidar_t: SE3 = ego_motion(p, tt, tm1)
                b1[i] = transform_boxes(lidar_tm1_SE3_lidar_t, b1[i])[0]
                known[i] = True
    rel = (
        np.einsum("kji,kj->ki", rot_z(b0[:, 6]).reshape(-1, 3, 3), b1[:, :3] - b0[:, :3])
        if len(out)
        else np.zeros((0, 3))
    )
    out["dx"], out["dy"], out["dz"] = rel[:, 0], rel[:, 1], rel[:, 2]
    out["dyaw"] = wrap_angle(b1[:, 6] - b0[:, 6]) if len(out) else np.zeros(0)
    out["ego_known"] = known
    return out[list(PAIR_COLUMNS)]


def build_gtdb(
    root: str | Path, out: str | Path, source: Source = "object", progress: bool = True
) -> GTDatabase:
    """Cut every labelled object of ``root`` into a database folder ``out`` and open it.

    ``source="object"``: a KITTI object root (``training/{velodyne,label_2,calib}``);
    ``source="tracking"``: a KITTI tracking root, with the consecutive-frame pairs of each track.
    Frames without a scan or labels are skipped and listed in the manifest's ``skipped``.
    """
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    tables: list[pd.DataFrame] = []
    points: list[NDArray[np.float32]] = []
    with Progress(disable=not progress, transient=True) as bar:
        if source == "object":
            oroot = ObjectRoot(root)
            frames, skipped = _object_frames(oroot)
            it = _iter_object(oroot, frames, bar)
        else:
            troot = TrackingRoot(root)
            jobs, skipped = _tracking_jobs(troot)
            it = _iter_tracking(troot, jobs, bar)
        for rows, pts in it:
            tables.append(rows)
            points += pts
    objects = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=list(OBJECT_COLUMNS))
    counts = objects["num_points"].to_numpy(dtype=np.int64)
    objects["offset"] = (
        np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else counts
    )
    objects = objects[list(OBJECT_COLUMNS)]
    all_points = np.concatenate(points) if points else np.zeros((0, 4), dtype=np.float32)
    pairs = None
    if source == "tracking":
        poses = {seq: troot.lidar_poses(seq) for seq in np.unique(objects["seq"].to_numpy(dtype=str))}
        pairs = track_pairs(objects, poses)
    write_gtdb(out, objects, all_points, pairs, source, root, skipped)
    return GTDatabase.open(out)
