"""Build a GT database from a KITTI object root or a KITTI tracking root, on :mod:`dft_data.jobs`.

Every labelled object but DontCare is cut out of its scan: the points inside its lidar box (each box
tested on its own, so overlapping boxes both keep their shared points), moved into box-local
coordinates. Tracking roots also give a table of each track's consecutive-frame pairs with the real
rigid motion between them (ego motion removed where oxts are known).

One unit is a tracking sequence, or :data:`OBJECT_CHUNK` frames of an object root: it writes its rows and
points to ``OUT/.gtdb_parts/KEY.npz``; once every unit is done the parts are joined in unit order into the
database files (the same bytes whatever ran the units) and removed. The rerun rule is the job layer's: the
same root resumes (a finished database is left as it is), another root needs ``overwrite``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.atomic import write_json, write_npz
from dft_data.errors import DftInputError
from dft_data.geometry import SE3, box_poses, points_in_boxes, rot_z, transform_boxes, wrap_angle
from dft_data.gtdb.database import (
    BOX_COLUMNS,
    FORMAT_VERSION,
    MANIFEST_FILE,
    OBJECT_COLUMNS,
    OBJECTS_FILE,
    PAIR_COLUMNS,
    PAIRS_FILE,
    POINTS_FILE,
    GTDatabase,
    write_gtdb,
)
from dft_data.gtdb.difficulty import kitti_difficulty
from dft_data.jobs import Job, Progress, Record, Unit, read_manifest, run_job
from dft_data.jobs.manifest import rerun_decision
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import ObjectRoot, TrackingRoot

Source = Literal["object", "tracking"]
SOURCES: tuple[str, ...] = ("object", "tracking")
PARTS_DIR = ".gtdb_parts"
#: Frames of an object root a unit cuts.
OBJECT_CHUNK = 64
#: Expected seconds to read one scan and cut its objects (the pool threshold of
#: :func:`dft_data.jobs.pool_size`).
FRAME_SECONDS = 0.03
_PART_COLUMNS = tuple(c for c in OBJECT_COLUMNS if c != "offset")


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


def track_pairs(objects: pd.DataFrame, poses: dict[str, NDArray[np.float64] | None]) -> pd.DataFrame:
    """Consecutive-frame pairs (t-1, t) of every track in the object table, with the track's motion in
    the t-1 box frame: ``dx dy dz`` (m) and ``dyaw`` (rad) of ``inv(lidar_tm1_SE3_box_tm1) @
    lidar_tm1_SE3_lidar_t @ lidar_t_SE3_box_t``; ``poses[seq]`` are ``world_from_lidar`` (F, 4, 4) or None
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


@dataclass(frozen=True)
class GtdbPart:
    """One unit: the frames of one sequence (tracking) or a chunk of an object root, and its part file."""

    source: Source
    root: str
    subset: str
    seq: str
    frames: tuple[int, ...]
    path: str


# The root of the run in progress, per process: a worker opens it at its first unit; build_gtdb puts the
# caller's own root here, so a serial run opens nothing again.
_ROOTS: dict[tuple[str, str, str], ObjectRoot | TrackingRoot] = {}


def _root(part: GtdbPart) -> ObjectRoot | TrackingRoot:
    key = (part.source, part.root, part.subset)
    found = _ROOTS.get(key)
    if found is None:
        found = (TrackingRoot if part.source == "tracking" else ObjectRoot)(part.root, part.subset)
        _ROOTS.clear()
        _ROOTS[key] = found
    return found


def _cut_frames(part: GtdbPart) -> tuple[list[pd.DataFrame], list[NDArray[np.float32]]]:
    root = _root(part)
    tables: list[pd.DataFrame] = []
    points: list[NDArray[np.float32]] = []
    if isinstance(root, TrackingRoot):
        labels, calib = root.labels(part.seq), root.calib(part.seq)
        for f in part.frames:
            rows, pts, kept = _frame(root.read_scan(part.seq, f), labels[labels["frame"] == f], calib)
            rows["source"], rows["seq"], rows["frame"] = "tracking", part.seq, f
            rows["track_id"] = kept["track_id"].to_numpy(dtype=np.int64)
            tables.append(rows)
            points += pts
    else:
        for f in part.frames:
            rows, pts, _ = _frame(root.read_scan(f), root.labels(f), root.calib(f))
            rows["source"], rows["seq"], rows["frame"], rows["track_id"] = "object", "", f, -1
            tables.append(rows)
            points += pts
    return tables, points


def cut_part(part: GtdbPart) -> Record:
    """Cut the objects of one unit's frames into its part file; returns its frames, objects and points."""
    tables, points = _cut_frames(part)
    rows = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=list(_PART_COLUMNS))
    pts = np.concatenate(points) if points else np.zeros((0, 4), dtype=np.float32)
    columns = {c: (np.asarray(rows[c].to_numpy(dtype=str), dtype=np.str_) if OBJECT_COLUMNS[c].kind == "U"
                   else rows[c].to_numpy(dtype=OBJECT_COLUMNS[c])) for c in _PART_COLUMNS}
    write_npz(part.path, points=pts.astype(np.float32), **columns)
    return {"frames": len(part.frames), "objects": len(rows), "points": int(len(pts))}


def _read_part(path: Path) -> tuple[pd.DataFrame, NDArray[np.float32]]:
    with np.load(path, allow_pickle=False) as z:
        return pd.DataFrame({c: z[c] for c in _PART_COLUMNS}), z["points"]


def _summary(records: Mapping[str, Record]) -> dict[str, Any]:
    return {"counts": {k: sum(int(r[k]) for r in records.values()) for k in ("frames", "objects", "points")}}


def gtdb_job(root: ObjectRoot | TrackingRoot, out: str | Path) -> tuple[Job, list[str]]:
    """The job layer's description of cutting every labelled frame of ``root`` into ``out``, and the
    notes on the input left out (frames or sequences without a scan or labels)."""
    out = Path(out)
    source: Source = "tracking" if isinstance(root, TrackingRoot) else "object"
    if isinstance(root, TrackingRoot):
        frames, skipped = _tracking_jobs(root)
        by_seq: dict[str, list[int]] = {}
        for seq, f in frames:
            by_seq.setdefault(seq, []).append(f)
        groups = list(by_seq.items())
    else:
        object_frames, skipped = _object_frames(root)
        chunks = range(0, len(object_frames), OBJECT_CHUNK)
        groups = [("", object_frames[i : i + OBJECT_CHUNK]) for i in chunks]
    where = str(root.path.resolve())
    units = []
    for seq, fs in groups:
        key = seq if source == "tracking" else f"{fs[0]:06d}"
        rel = f"{PARTS_DIR}/{key}.npz"
        part = GtdbPart(source, where, root.subset, seq, tuple(fs), str((out / rel).resolve()))
        units.append(Unit(key, (rel,), part))
    per_unit = max(len(u.payload.frames) for u in units)
    job = Job(
        command="gtdb", method=source, options={"source": source},
        inputs={"root": where, "subset": root.subset}, out=out, units=units, fn=cut_part,
        summarise=_summary, files=(OBJECTS_FILE, POINTS_FILE, PAIRS_FILE),
        unit_seconds=FRAME_SECONDS * per_unit, version=FORMAT_VERSION,
    )
    return job, skipped


def _finished_database(job: Job, overwrite: bool) -> bool:
    """Whether OUT already holds the database of this job (same options, joined, files present); another
    command's or other options' OUT raises as :func:`dft_data.jobs.run_job` would."""
    old = read_manifest(job.out)
    if rerun_decision(job, old, overwrite) != "resume" or old is None:
        return False
    return bool(old.get("complete")) and "objects" in old and (job.out / OBJECTS_FILE).is_file() and (
        job.out / POINTS_FILE).is_file()


def build_gtdb(
    root: ObjectRoot | TrackingRoot,
    out: str | Path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> GTDatabase:
    """Cut every labelled object of ``root`` into a database folder ``out`` and open it.

    An :class:`ObjectRoot` (``training/{velodyne,label_2,calib}``) gives an object database; a
    :class:`TrackingRoot` a tracking one, with the consecutive-frame pairs of each track. Frames without
    a scan or labels are skipped and listed in the manifest's ``skipped``. ``workers`` > 1 uses a process
    pool when the job is big enough; ``scheduler`` (``tcp://HOST:PORT``) sends the units to a Dask
    cluster. The rerun rule, ``overwrite`` and ``progress(done, total)`` are
    :func:`dft_data.jobs.run_job`'s.
    """
    job, skipped = gtdb_job(root, out)
    if _finished_database(job, overwrite):
        return GTDatabase.open(job.out)
    _ROOTS.clear()
    _ROOTS[(job.method, job.inputs["root"], root.subset)] = root
    result = run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)
    parts = [_read_part(job.out / u.outputs[0]) for u in job.units]
    objects = pd.concat([t for t, _ in parts], ignore_index=True)
    counts = objects["num_points"].to_numpy(dtype=np.int64)
    objects["offset"] = (
        np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else counts
    )
    objects = objects[list(OBJECT_COLUMNS)]
    all_points = np.concatenate([p for _, p in parts])
    pairs = None
    if isinstance(root, TrackingRoot):
        poses = {seq: root.lidar_poses(seq) for seq in np.unique(objects["seq"].to_numpy(dtype=str))}
        pairs = track_pairs(objects, poses)
    write_gtdb(job.out, objects, all_points, pairs, job.method, root.path, skipped)
    database = json.loads((job.out / MANIFEST_FILE).read_text())
    write_json(job.out / MANIFEST_FILE, {**database, **result.manifest})
    shutil.rmtree(job.out / PARTS_DIR, ignore_errors=True)
    return GTDatabase.open(job.out)
