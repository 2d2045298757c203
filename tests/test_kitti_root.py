"""Tracking and object roots (nested and flat layouts) and root validation, on small synthetic roots
written with the project's own writers and on the real label-only root."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import REAL_CALIB, make_root

from dft_data.errors import DftInputError
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import read_tracking_labels, write_tracking_labels
from dft_data.kitti.oxts import lidar_poses
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.splits import write_seqmap
from dft_data.kitti.validate import frame_ranges, validate_object_root, validate_tracking_root
from dft_data.kitti.velodyne import read_velodyne, write_velodyne

FRAMES = [154, 447, 233, 144, 314, 297, 270, 800, 390, 803, 294, 373, 78, 340, 106, 376, 209, 145, 339,
          1059, 837]


@pytest.mark.parametrize("nested", [True, False])
def test_synthetic_root(tmp_path: Path, nested: bool) -> None:
    make_root(tmp_path, nested=nested, missing={"0001": [4, 5]})
    root = TrackingRoot(tmp_path)
    assert root.nested == nested and root.base == (tmp_path / "training" if nested else tmp_path)
    assert root.sequences() == ["0000", "0001"]
    assert root.num_frames("0000") == 12 and root.num_frames("0001") == 10
    assert root.scan_frames("0001") == [0, 1, 2, 3, 6, 7, 8, 9]
    # the pairs with both scans (frames 4 and 5 missing), by stride: counted by hand
    assert root.scan_pairs("0001") == [0, 1, 2, 6, 7, 8]
    assert root.scan_pairs("0001", 2) == [0, 1, 6, 7] and root.scan_pairs("0001", 3) == [0, 3, 6]
    assert root.missing_scans("0001") == [4, 5] and root.missing_scans("0000") == []
    scan = root.read_scan("0000", 3)
    assert scan.shape == (60, 4) and scan.dtype == np.float32
    np.testing.assert_array_equal(scan, read_velodyne(root.velodyne_path("0000", 3)))
    assert root.velodyne_path("0000", 3).name == "000003.bin"
    with pytest.raises(DftInputError, match="no scan for sequence 0001 frame 4") as e:
        root.read_scan("0001", 4)
    assert e.value.path == root.velodyne_path("0001", 4)
    labels = root.labels("0000")
    assert len(labels) == 36 and set(labels["type"]) == {"Car", "Van", "DontCare"}
    labels.loc[0, "x"] = 999.0  # the returned frame is a copy
    assert root.labels("0000")["x"][0] != 999.0
    assert root.has_oxts("0000") and root.has_calib("0000") and root.has_labels("0000")
    poses = root.lidar_poses("0000")
    assert poses is not None and poses.shape == (12, 4, 4)
    np.testing.assert_allclose(poses, lidar_poses(root.oxts("0000"), root.calib("0000")), atol=0)
    # 1 m forward per frame: the lidar moves with the IMU.
    np.testing.assert_allclose(np.diff(poses[:, 0, 3]), 1.0, atol=1e-6)
    assert root.label_path("0001").name == "0001.txt" and root.oxts_path("0001").parent.name == "oxts"


def test_testing_subset_and_partial_roots(tmp_path: Path) -> None:
    make_root(tmp_path / "a", frames={"0003": 4}, oxts=False)
    (tmp_path / "a" / "training").rename(tmp_path / "a" / "testing")
    root = TrackingRoot(tmp_path / "a", subset="testing")
    assert root.nested and root.sequences() == ["0003"]
    assert root.lidar_poses("0003") is None and not root.has_oxts("0003")
    assert root.num_frames("0003") == 4
    scans_only = tmp_path / "b" / "velodyne" / "0002"
    write_velodyne(scans_only / "000000.bin", np.zeros((3, 4)))
    write_velodyne(scans_only / "000004.bin", np.zeros((3, 4)))
    root = TrackingRoot(tmp_path / "b")
    assert root.sequences() == ["0002"] and root.num_frames("0002") == 5
    assert root.missing_scans("0002") == [1, 2, 3]
    with pytest.raises(DftInputError, match="label file missing"):
        root.labels("0002")


def test_real_label_only_root(kitti_tracking: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    assert not root.nested
    assert root.sequences() == [f"{i:04d}" for i in range(21)]
    assert [root.num_frames(s) for s in root.sequences()] == FRAMES
    assert root.scan_frames("0001") == [] and root.missing_scans("0001") == [] and not root.has_scans("0001")
    assert root.lidar_poses("0005") is None
    assert root.calib("0020").P2.shape == (3, 4)


def test_not_a_root(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="not a KITTI tracking root"):
        TrackingRoot(tmp_path)
    (tmp_path / "f.txt").write_text("x")
    with pytest.raises(DftInputError, match="not a directory"):
        TrackingRoot(tmp_path / "f.txt")
    with pytest.raises(DftInputError, match="not a KITTI object root"):
        ObjectRoot(tmp_path)


def test_object_root(kitti_object: Path, tmp_path: Path) -> None:
    root = ObjectRoot(kitti_object)
    assert root.nested and root.frames() == [0, 1, 2]
    assert [len(root.read_scan(f)) for f in root.frames()] == [115384, 120268, 126891]
    assert root.calib(2).P2.shape == (3, 4)
    flat = tmp_path / "obj"
    write_velodyne(flat / "velodyne" / "000010.bin", np.asarray(root.read_scan(0)))
    write_calib(flat / "calib" / "000010.txt", root.calib(0), style="object")
    root2 = ObjectRoot(flat)
    assert not root2.nested and root2.frames() == [10]
    np.testing.assert_array_equal(root2.read_scan(10), root.read_scan(0))
    with pytest.raises(DftInputError, match="label file missing"):
        root2.labels(10)


def test_frame_ranges() -> None:
    assert frame_ranges([177, 178, 179, 180]) == "177-180"
    assert frame_ranges([5, 1, 2, 3, 9]) == "1-3, 5, 9"
    assert frame_ranges([]) == ""


# --- validation -----------------------------------------------------------------------------------------


def test_validate_clean_roots(tmp_path: Path, kitti_tracking: Path) -> None:
    report = validate_tracking_root(TrackingRoot(make_root(tmp_path)))
    assert report.problems == () and report.exit_code == 0
    s = report.sequences[0]
    assert (s.seq, s.frames, s.scans, s.oxts_frames, s.label_rows, s.tracks) == ("0000", 12, 12, 12, 36, 2)
    assert s.class_rows == {"Car": 12, "DontCare": 12, "Van": 12} and s.class_tracks == {"Car": 1, "Van": 1}
    real = validate_tracking_root(TrackingRoot(kitti_tracking))
    assert real.problems == () and real.exit_code == 0
    assert sum(s.label_rows for s in real.sequences) == 65301
    assert sum(s.frames for s in real.sequences) == 8008


def _problems(base: Path) -> list[tuple[str, str, int | None, str]]:
    report = validate_tracking_root(TrackingRoot(base))
    return [(p.severity, p.path.name, p.line, p.message) for p in report.problems]


def test_validate_finds_problems(tmp_path: Path) -> None:
    base = make_root(tmp_path, missing={"0001": [3, 4, 5]})
    part = base / "training"
    assert _problems(base) == [("note", "0001", None, "3 frame(s) without a scan: 3-5")]

    lines = (part / "label_02" / "0000.txt").read_text().splitlines()
    (part / "label_02" / "0000.txt").write_text("\n".join(lines[:4] + [lines[4] + " 1 2"] + lines[5:]) + "\n")
    (part / "velodyne" / "0001" / "000001.bin").write_bytes(b"\0" * 20)
    nan_scan = part / "velodyne" / "0001" / "000007.bin"
    pts = np.fromfile(nan_scan, dtype=np.float32).reshape(-1, 4)
    pts[5, 1] = np.nan
    pts.tofile(nan_scan)
    found = _problems(base)
    assert ("error", "0000.txt", 5, "expected 17 or 18 columns (the same on every line), got 19") in found
    assert ("error", "000001.bin", None, "size 20 bytes is not a multiple of 16 (float32 x y z r)") in found
    nan_errors = [p for p in found if p[1] == "000007.bin"]
    assert len(nan_errors) == 1 and nan_errors[0][0] == "error"
    assert nan_errors[0][3].startswith(f"point 5 of {len(pts)} is not finite (x y z r = ")
    assert validate_tracking_root(TrackingRoot(base)).exit_code == 2


def test_validate_mismatches(tmp_path: Path) -> None:
    base = make_root(tmp_path)
    part = base / "training"
    lpath = part / "label_02" / "0000.txt"
    df = read_tracking_labels(lpath)
    extra = df.iloc[[0]].assign(frame=15)  # a label beyond the 12 scans and oxts lines
    changed = df.iloc[[6]].assign(type="Truck", track_id=7)  # track 7 of frame 2 is a Car, then a Truck
    write_tracking_labels(lpath, pd.concat([df, changed.assign(type="Car", track_id=7, frame=1), changed,
                                            extra], ignore_index=True))
    (part / "calib" / "0001.txt").unlink()
    oxts_lines = (part / "oxts" / "0001.txt").read_text().splitlines()
    (part / "oxts" / "0001.txt").write_text("\n".join(oxts_lines[:8]) + "\n")
    found = _problems(base)
    n = len(df)
    assert ("mismatch", "0000.txt", n + 2, "track 7 changes type to Truck (was Car)") in found
    assert ("mismatch", "0000.txt", n + 3, "label frame 15 beyond the last scan 11") in found
    assert ("mismatch", "0000.txt", n + 3, "label frame 15 beyond the 12 oxts lines") in found
    assert ("mismatch", "0001.txt", None, "calibration missing") in found
    assert ("mismatch", "0001.txt", None, "8 oxts lines but scans up to frame 9") in found
    assert ("mismatch", "0001.txt", 25, "label frame 8 beyond the 8 oxts lines") in found
    assert ("note", "0000", None, "4 frame(s) without a scan: 12-15") in found
    report = validate_tracking_root(TrackingRoot(base))
    assert report.count("error") == 0 and report.exit_code == 1
    assert report.sequences[0].frames == 16
    # a track twice in one frame is refused by the reader: an error of that file and line
    write_tracking_labels(lpath, pd.concat([df, df.iloc[[3]]], ignore_index=True))  # frame 1, track 0
    found = _problems(base)
    assert ("error", "0000.txt", n + 1, "track id 0 appears twice in frame 1 (first on line 4)") in found


def test_box_check_catches_a_wrong_calibration(tmp_path: Path) -> None:
    base = make_root(tmp_path, frames={"0004": 30})
    report = validate_tracking_root(TrackingRoot(base))
    s = report.sequences[0]
    assert (s.boxes_checked, s.boxes_with_points) == (20, 20)  # 10 frames of 2 boxes
    assert validate_tracking_root(TrackingRoot(base), box_check_frames=-1).sequences[0].boxes_checked == 60
    # Labels written with one calibration, checked with another that shifts the lidar by 8 m.
    calib = read_calib(REAL_CALIB)
    shifted = calib.Tr_velo_to_cam.copy()
    shifted[:, 3] += calib.Tr_velo_to_cam[:, :3] @ [8.0, 0.0, 0.0]
    wrong = dataclasses.replace(calib, Tr_velo_to_cam=shifted)
    write_calib(base / "training" / "calib" / "0004.txt", wrong)
    report = validate_tracking_root(TrackingRoot(base))
    msg = "only 0 of 20 labelled boxes hold any scan point: labels, scans and calibration disagree"
    assert [(p.severity, p.path.name, p.message) for p in report.problems] == [("mismatch", "0004.txt", msg)]
    assert validate_tracking_root(TrackingRoot(base), box_check_frames=0).problems == ()


def test_seqmaps_checked(tmp_path: Path) -> None:
    base = make_root(tmp_path)
    write_seqmap(base / "evaluate_tracking.seqmap.training", {"0000": 12, "0001": 10})
    assert validate_tracking_root(TrackingRoot(base)).problems == ()
    (base / "training" / "evaluate_tracking.seqmap.val").write_text(
        "0000 empty 000000 000012\n\n0001 empty 000000 000011\n0005 empty 000000 000010"
    )
    assert _problems(base) == [
        ("mismatch", "evaluate_tracking.seqmap.val", 3, "sequence 0001: 11 frames, the root has 10"),
        ("mismatch", "evaluate_tracking.seqmap.val", 4, "sequence 0005 is not in the root"),
    ]
    (base / "evaluate_tracking.seqmap.training").write_text("0000 empty 000000\n")
    bad = ("error", "evaluate_tracking.seqmap.training", 1, "expected 'SSSS empty 000000 NNNNNN'")
    assert bad in _problems(base)


def test_validate_object_root(kitti_object: Path, tmp_path: Path) -> None:
    report = validate_object_root(ObjectRoot(kitti_object), box_check_frames=-1)
    assert report.problems == () and (report.boxes_checked, report.boxes_with_points) == (6, 6)
    assert (report.frames, report.scans, report.label_files, report.calib_files) == (3, 3, 3, 3)
    assert report.class_rows == {"Car": 2, "Cyclist": 1, "DontCare": 4, "Misc": 1, "Pedestrian": 1,
                                 "Truck": 1}
    # The same frames with calibrations that put the lidar 8 m off: the boxes miss the points.
    src = ObjectRoot(kitti_object)
    for f in src.frames():
        calib = src.calib(f)
        shifted = calib.Tr_velo_to_cam.copy()
        shifted[:, 3] += calib.Tr_velo_to_cam[:, :3] @ [8.0, 8.0, 0.0]
        write_calib(tmp_path / "training" / "calib" / f"{f:06d}.txt",
                    dataclasses.replace(calib, Tr_velo_to_cam=shifted))
        write_velodyne(tmp_path / "training" / "velodyne" / f"{f:06d}.bin", np.asarray(src.read_scan(f)))
        (tmp_path / "training" / "label_2").mkdir(exist_ok=True)
        (tmp_path / "training" / "label_2" / f"{f:06d}.txt").write_text(src.label_path(f).read_text())
    report = validate_object_root(ObjectRoot(tmp_path))
    assert [(p.severity, p.path.name) for p in report.problems] == [("mismatch", "label_2")]
    assert report.boxes_with_points < 3 and report.exit_code == 1
