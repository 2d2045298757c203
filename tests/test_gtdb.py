"""GT database: difficulty rules, cutting objects, storage round trips (real KITTI object frames and a
hand-made tracking root with known motion), lazy loading and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from dft_cli.main import app
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dft_data.errors import DftInputError
from dft_data.geometry import SE3, box_poses, points_in_boxes, transform_boxes
from dft_data.gtdb import GTDatabase, build_gtdb, cut_objects, kitti_difficulty
from dft_data.gtdb.database import OBJECT_COLUMNS, PAIR_COLUMNS, STRING, write_gtdb
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, lidar_boxes_to_labels, write_tracking_labels
from dft_data.kitti.oxts import world_from_imu_to_oxts, write_oxts
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.velodyne import write_velodyne


def _difficulty_reference(h: float, occ: int, trunc: float) -> int:
    if h >= 40 and occ <= 0 and trunc <= 0.15:
        return 0
    if h >= 25 and occ <= 1 and trunc <= 0.30:
        return 1
    if h >= 25 and occ <= 2 and trunc <= 0.50:
        return 2
    return -1


def test_difficulty_hand_cases() -> None:
    h = [40.0, 39.99, 25.0, 24.99, 100.0, 100.0, 100.0, 100.0, 30.0]
    occ = [0, 0, 1, 0, 2, 3, 0, 0, 2]
    trunc = [0.15, 0.0, 0.30, 0.0, 0.5, 0.0, 0.16, 0.51, 0.31]
    assert kitti_difficulty(h, occ, trunc).tolist() == [0, 1, 1, -1, 2, -1, 1, -1, 2]


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0, 200, allow_nan=False),
    st.integers(0, 3),
    st.sampled_from([0.0, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0, 2.0]),
)
def test_difficulty_matches_reference(h: float, occ: int, trunc: float) -> None:
    assert int(kitti_difficulty([h], [occ], [trunc])[0]) == _difficulty_reference(h, occ, trunc)


def test_cut_objects_local_frame() -> None:
    box = np.array([[10.0, 5.0, -1.0, 4.0, 2.0, 1.5, 0.7]])
    local = np.array([[1.0, 0.5, 0.2], [-1.9, -0.9, -0.7], [3.0, 0.0, 0.0]])
    world = SE3.from_yaw(0.7, box[0, :3]).transform_from(local)
    scan = np.column_stack([world, [0.1, 0.2, 0.3]]).astype(np.float32)
    pts, counts = cut_objects(scan, box)
    assert counts.tolist() == [2]
    np.testing.assert_allclose(pts[0][:, :3], local[:2], atol=1e-5)
    np.testing.assert_allclose(pts[0][:, 3], [0.1, 0.2], atol=1e-7)


def test_object_database_round_trip(kitti_object: Path, tmp_path: Path) -> None:
    db = build_gtdb(ObjectRoot(kitti_object), tmp_path / "db")
    again = GTDatabase.open(tmp_path / "db")
    pd.testing.assert_frame_equal(db.objects, again.objects)
    assert isinstance(again.all_points, np.memmap)
    o = db.objects
    assert o["class"].tolist() == ["Pedestrian", "Truck", "Car", "Cyclist", "Misc", "Car"]
    assert o["difficulty"].tolist() == [0, 1, -1, -1, 0, 1]
    assert o["frame"].tolist() == [0, 1, 1, 1, 2, 2]
    root = ObjectRoot(kitti_object)
    for frame in (0, 1, 2):
        labels = root.labels(frame)
        labels = labels[labels["type"] != "DontCare"].reset_index(drop=True)
        rows = np.flatnonzero(o["frame"].to_numpy() == frame)
        boxes = labels_to_lidar_boxes(labels, root.calib(frame))
        np.testing.assert_allclose(db.boxes(rows), boxes, atol=1e-12)
        for c in ("truncated", "occluded", "alpha", "x1", "y1", "x2", "y2"):
            np.testing.assert_allclose(o[c].to_numpy()[rows], labels[c].to_numpy(dtype=np.float64))
        scan = np.asarray(root.read_scan(frame))
        poses = box_poses(boxes)
        for k, i in enumerate(rows):
            # Every scan point inside the box, and nothing else, is stored (back in lidar coordinates).
            inside = scan[points_in_boxes(scan, boxes[k : k + 1]) == 0]
            local = db.points(int(i)).astype(np.float64)
            back = local[:, :3] @ poses[k, :3, :3].T + poses[k, :3, 3]
            assert len(local) == o["num_points"].iloc[i] == len(inside)
            np.testing.assert_allclose(back, inside[:, :3], atol=1e-4)
            np.testing.assert_array_equal(local[:, 3], inside[:, 3])
            half = boxes[k, 3:6] / 2 + 1e-4
            assert (np.abs(local[:, :3]) <= half).all()
    s = db.summary()
    assert s["objects"].sum() == 6 and s["points"].sum() == db.all_points.shape[0]
    assert s.loc[s["class"] == "Car", "difficulty"].tolist() == ["moderate", "unknown"]
    assert db.select("Car", min_points=10).tolist() == [5]
    assert db.select("Car", difficulties=[-1]).tolist() == [2]
    assert db.pairs is None


def _world_boxes(f: int) -> np.ndarray:
    """Two tracks in the world: a car turning and a pedestrian walking."""
    return np.array(
        [
            [12.0 + 2.0 * f, 3.0, -0.9, 4.0, 1.8, 1.5, 0.1 + 0.05 * f],
            [15.0, -4.0 + 0.3 * f, -0.8, 0.8, 0.6, 1.8, 1.2],
        ]
    )


def _world_SE3_lidar(f: int) -> SE3:
    return SE3.from_yaw(0.02 * f, [1.0 * f, 0.2 * f, 0.0])


def make_tracking_root(path: Path, kitti_tracking: Path, n_frames: int = 4, seed: int = 0) -> Path:
    """A tiny KITTI tracking root (sequence 0000) with two tracks of known world motion and oxts."""
    rng = np.random.default_rng(seed)
    calib = read_calib(kitti_tracking / "calib" / "0000.txt")
    base = path / "training"
    write_calib(base / "calib" / "0000.txt", calib)
    rows = []
    lidar_SE3_imu = calib.lidar_SE3_imu
    world_imu = np.stack([(_world_SE3_lidar(f) @ lidar_SE3_imu).as_matrix() for f in range(n_frames)])
    write_oxts(base / "oxts" / "0000.txt", world_from_imu_to_oxts(world_imu, 49.0, 8.4, 110.0))
    for f in range(n_frames):
        boxes = transform_boxes(_world_SE3_lidar(f).inverse(), _world_boxes(f))
        ground = np.column_stack([rng.uniform(-30, 30, (3000, 2)), np.full(3000, -1.73), rng.random(3000)])
        obj = []
        for b in boxes:
            local = rng.uniform(-0.45, 0.45, (200, 3)) * b[3:6]
            obj.append(np.column_stack([SE3.from_yaw(b[6], b[:3]).transform_from(local), rng.random(200)]))
        write_velodyne(base / "velodyne" / "0000" / f"{f:06d}.bin", np.vstack([ground, *obj]))
        lab = lidar_boxes_to_labels(
            boxes, calib, ["Car", "Pedestrian"], track_ids=[0, 1], frames=f, truncated=[0, 0]
        )
        dc = lidar_boxes_to_labels(
            np.array([[40.0, 0, -1, 2, 2, 2, 0]]), calib, "DontCare", track_ids=[-1], frames=f
        )
        rows += [lab, dc]
    write_tracking_labels(base / "label_02" / "0000.txt", pd.concat(rows, ignore_index=True))
    return path


def test_tracking_database_pairs(kitti_tracking: Path, tmp_path: Path) -> None:
    root = make_tracking_root(tmp_path / "root", kitti_tracking)
    db = build_gtdb(TrackingRoot(root), tmp_path / "db")
    o = db.objects
    assert len(o) == 8 and set(o["class"]) == {"Car", "Pedestrian"}
    assert (o["num_points"] == 200).all()
    assert o["seq"].unique().tolist() == ["0000"]
    assert db.pairs is not None and len(db.pairs) == 6
    p = db.pairs
    assert p["ego_known"].all()
    np.testing.assert_array_equal(p["frame_t"] - p["frame_tm1"], 1)
    np.testing.assert_array_equal(o["track_id"].to_numpy()[p["entry_tm1"]], p["track_id"])
    np.testing.assert_array_equal(o["frame"].to_numpy()[p["entry_t"]], p["frame_t"])
    for _, r in p.iterrows():
        w0 = _world_boxes(int(r["frame_tm1"]))[int(r["track_id"])]
        w1 = _world_boxes(int(r["frame_t"]))[int(r["track_id"])]
        expect = SE3.from_yaw(w0[6], w0[:3]).inverse().transform_from(w1[:3])
        np.testing.assert_allclose([r["dx"], r["dy"], r["dz"]], expect, atol=2e-4)
        assert r["dyaw"] == pytest.approx(w1[6] - w0[6], abs=1e-5)
    again = GTDatabase.open(tmp_path / "db")
    pd.testing.assert_frame_equal(again.pairs, db.pairs)
    np.testing.assert_array_equal(np.asarray(again.all_points), np.asarray(db.all_points))


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="not a GT database"):
        GTDatabase.open(tmp_path)
    (tmp_path / "objects.npz").write_bytes(b"not a zip")
    with pytest.raises(DftInputError, match="objects.npz"):
        GTDatabase.open(tmp_path)
    empty = tmp_path / "empty" / "training" / "label_2"
    empty.mkdir(parents=True)
    with pytest.raises(DftInputError, match="no frame"):
        build_gtdb(ObjectRoot(tmp_path / "empty"), tmp_path / "db")


def test_missing_scans_are_reported(kitti_tracking: Path, tmp_path: Path) -> None:
    root = make_tracking_root(tmp_path / "root", kitti_tracking)
    (root / "training" / "velodyne" / "0000" / "000002.bin").unlink()
    db = build_gtdb(TrackingRoot(root), tmp_path / "db")
    assert sorted(set(db.objects["frame"])) == [0, 1, 3]
    assert db.pairs is not None and db.pairs["frame_tm1"].tolist() == [0, 0]
    assert db.skipped == ("sequence 0000: 1 labelled frames without a scan (2)",)
    assert GTDatabase.open(tmp_path / "db").skipped == db.skipped


def test_object_frame_without_labels_is_reported(kitti_object: Path, tmp_path: Path) -> None:
    base = tmp_path / "obj" / "training"
    for part, suffix in (("velodyne", "bin"), ("label_2", "txt"), ("calib", "txt")):
        (base / part).mkdir(parents=True)
        for f in (0, 2):
            if part == "label_2" and f == 2:
                continue
            name = f"{f:06d}.{suffix}"
            (base / part / name).write_bytes((kitti_object / "training" / part / name).read_bytes())
    db = build_gtdb(ObjectRoot(tmp_path / "obj"), tmp_path / "db")
    assert db.objects["frame"].tolist() == [0] and db.skipped == ("frame 000002: no labels",)


def _hand_tables() -> tuple[pd.DataFrame, np.ndarray, pd.DataFrame]:
    """Two objects of a tracking database (3 and 2 points) and the pair between them."""
    objects = pd.DataFrame(
        {
            "class": ["Car", "Pedestrian"],
            "difficulty": np.array([0, -1], dtype=np.int8),
            "num_points": [3, 2],
            "offset": [0, 3],
            "source": ["tracking", "tracking"],
            "seq": ["0007", "0007"],
            "frame": [4, 5],
            "track_id": [2, 2],
            **{c: [0.5 + i, -1.25 * i] for i, c in enumerate(("x", "y", "z", "l", "w", "h", "yaw"))},
            "truncated": [0.0, 2.0],
            "occluded": [1, 3],
            "alpha": [0.1, -3.0],
            "x1": [1.5, 2.5],
            "y1": [3.5, 4.5],
            "x2": [10.0, 20.0],
            "y2": [30.0, 40.0],
        }
    )
    points = np.arange(20, dtype=np.float32).reshape(5, 4) / 7
    pairs = pd.DataFrame(
        {
            "seq": ["0007"],
            "track_id": [2],
            "frame_tm1": [4],
            "frame_t": [5],
            "entry_tm1": [0],
            "entry_t": [1],
            "dx": [1.0 / 3],
            "dy": [-0.25],
            "dz": [0.0],
            "dyaw": [0.125],
            "ego_known": [True],
        }
    )
    return objects, points, pairs


def test_tables_round_trip_typed(tmp_path: Path) -> None:
    objects, points, pairs = _hand_tables()
    write_gtdb(tmp_path / "db", objects, points, pairs, "tracking", "/nowhere")
    db = GTDatabase.open(tmp_path / "db")
    for table, schema, src in ((db.objects, OBJECT_COLUMNS, objects), (db.pairs, PAIR_COLUMNS, pairs)):
        assert table is not None and list(table.columns) == list(schema)
        for c, t in schema.items():
            got = table[c].to_numpy()
            if t == STRING:
                assert got.tolist() == src[c].tolist()
            else:
                assert got.dtype == t, c
                np.testing.assert_array_equal(got, src[c].to_numpy(dtype=t))
    with np.load(tmp_path / "db" / "objects.npz", allow_pickle=False) as z:
        assert z["class"].dtype == np.dtype("<U10") and z["seq"].dtype == np.dtype("<U4")
    np.testing.assert_array_equal(db.points(1), points[3:5])
    assert db.source == "tracking" and db.select("Car").tolist() == [0]
    # The same tables give the same bytes; a database without pairs removes a stale pairs file.
    first = (tmp_path / "db" / "objects.npz").read_bytes()
    write_gtdb(tmp_path / "db", db.objects, points, None, "tracking", "/nowhere")
    assert (tmp_path / "db" / "objects.npz").read_bytes() == first
    assert GTDatabase.open(tmp_path / "db").pairs is None


def test_corrupt_tables_name_the_file(tmp_path: Path) -> None:
    objects, points, pairs = _hand_tables()
    db = tmp_path / "db"
    write_gtdb(db, objects, points, pairs, "tracking", "/nowhere")
    with np.load(db / "pairs.npz", allow_pickle=False) as z:
        cols = {c: z[c] for c in z.files}
    cases = {
        "missing columns: dyaw": {c: a for c, a in cols.items() if c != "dyaw"},
        "column 'frame_t' has dtype float64, expected int64": {**cols, "frame_t": cols["frame_t"] * 1.0},
        "column 'seq' has dtype int64, expected unicode": {**cols, "seq": np.array([7])},
        "not 1-D arrays of one length": {**cols, "dx": np.zeros(2)},
        "cannot read": {**cols, "dx": np.array([None], dtype=object)},
    }
    for message, arrays in cases.items():
        np.savez(db / "pairs.npz", **arrays)
        with pytest.raises(DftInputError, match=message) as err:
            GTDatabase.open(db)
        assert err.value.path == db / "pairs.npz"
    (db / "objects.npz").write_bytes((db / "objects.npz").read_bytes()[:100])
    with pytest.raises(DftInputError, match="cannot read the GT database table") as err:
        GTDatabase.open(db)
    assert err.value.path == db / "objects.npz"


def _folder_bytes(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir()) if p.is_file()}


def test_same_bytes_on_one_or_two_workers(
    kitti_object: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Units of one frame each, on a forced pool of two: the database and manifest of a serial run."""
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    monkeypatch.setattr("dft_data.gtdb.build.OBJECT_CHUNK", 1)
    one = build_gtdb(ObjectRoot(kitti_object), tmp_path / "one")
    build_gtdb(ObjectRoot(kitti_object), tmp_path / "two", workers=2)
    assert sorted(_folder_bytes(tmp_path / "one")) == ["manifest.json", "objects.npz", "points.npy"]
    assert _folder_bytes(tmp_path / "one") == _folder_bytes(tmp_path / "two")
    assert not (tmp_path / "two" / ".gtdb_parts").exists()
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert manifest["objects"] == len(one) == manifest["counts"]["objects"] == 6
    assert len(manifest["units"]) == 3 and manifest["skipped"] == []


def test_rerun_keeps_a_finished_database_refuses_another_root(
    kitti_object: Path, kitti_tracking: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "db"
    build_gtdb(ObjectRoot(kitti_object), out)
    stamp = (out / "points.npy").stat().st_mtime_ns
    build_gtdb(ObjectRoot(kitti_object), out)
    assert (out / "points.npy").stat().st_mtime_ns == stamp
    track = TrackingRoot(make_tracking_root(tmp_path / "root", kitti_tracking))
    with pytest.raises(DftInputError, match=r"manifest.json: written with other options \(source 'object' "):
        build_gtdb(track, out)
    db = build_gtdb(track, out, overwrite=True)
    assert db.source == "tracking" and db.pairs is not None
    assert _folder_bytes(out) == _folder_bytes(build_gtdb(track, tmp_path / "fresh").path)


def test_interrupted_build_resumes_to_the_same_database(
    kitti_object: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dft_data.gtdb import build

    monkeypatch.setattr(build, "OBJECT_CHUNK", 1)
    full = build_gtdb(ObjectRoot(kitti_object), tmp_path / "full")
    real = build.cut_part

    def stop_at_the_last(part: build.GtdbPart) -> dict:
        if part.frames == (2,):
            raise KeyboardInterrupt
        return real(part)

    with monkeypatch.context() as m:
        m.setattr(build, "cut_part", stop_at_the_last)
        with pytest.raises(KeyboardInterrupt):
            build_gtdb(ObjectRoot(kitti_object), tmp_path / "cut")
    parts = sorted(p.name for p in (tmp_path / "cut" / ".gtdb_parts").iterdir())
    assert parts == ["000000.npz", "000001.npz"]
    assert not (tmp_path / "cut" / "objects.npz").exists()
    build_gtdb(ObjectRoot(kitti_object), tmp_path / "cut")
    assert _folder_bytes(tmp_path / "cut") == _folder_bytes(full.path)


def test_dask_cluster_gives_the_bytes_of_one_and_two_workers(
    kitti_object: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Three one-frame units serially, on a forced pool of two and on a Dask cluster (through the API and
    the command line's --scheduler): the same database and manifest bytes."""
    from dask.distributed import LocalCluster

    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    monkeypatch.setattr("dft_data.gtdb.build.OBJECT_CHUNK", 1)
    build_gtdb(ObjectRoot(kitti_object), tmp_path / "one")
    build_gtdb(ObjectRoot(kitti_object), tmp_path / "two", workers=2)
    one = _folder_bytes(tmp_path / "one")
    assert len(json.loads(one["manifest.json"])["units"]) == 3 and _folder_bytes(tmp_path / "two") == one
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        build_gtdb(ObjectRoot(kitti_object), tmp_path / "dask", scheduler=address)
        seen = len(cluster.scheduler.transition_log)
        assert seen > 0  # a fresh cluster: these are the API run's units
        args = ["gtdb", str(kitti_object), str(tmp_path / "dask_cli"), "--scheduler", address,
                "--no-progress"]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        assert len(cluster.scheduler.transition_log) > seen  # the frames were cut on the cluster
    assert _folder_bytes(tmp_path / "dask") == one
    assert _folder_bytes(tmp_path / "dask_cli") == one
    assert not (tmp_path / "dask" / ".gtdb_parts").exists()
