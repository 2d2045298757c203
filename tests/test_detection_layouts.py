"""Detection folder layouts: one file per sequence, TrackEval's data/, and AB3DMOT's per-class folders."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from dft_bench.detections import (
    detection_sequences,
    has_sequence_detections,
    load_sequence_detections,
    per_class_folders,
    read_detection_file,
    read_sequence_detection_rows,
)
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot

CAR = (
    "0,2,100,120,200,180,4.5,1.5,1.6,3.9,1.0,1.5,20.0,0.1,0.05\n"
    "1,2,100,120,200,180,4.2,1.5,1.6,3.9,1.0,1.5,20.5,0.1,0.05\n"
)
PED = "1,1,300,120,320,200,-0.4,1.7,0.6,0.8,-3.0,1.6,15.0,1.2,1.4\n"


def _per_class(root: Path, det: str = "pointrcnn", split: str = "val") -> Path:
    (root / f"{det}_Car_{split}").mkdir(parents=True)
    (root / f"{det}_Pedestrian_{split}").mkdir()
    (root / f"{det}_Cyclist_{split}").mkdir()
    (root / f"{det}_Car_{split}" / "0003.txt").write_text(CAR)
    (root / f"{det}_Pedestrian_{split}" / "0003.txt").write_text(PED)
    (root / f"{det}_Car_{split}" / "0004.txt").write_text(CAR)
    return root


def test_per_class_folders_are_read_and_concatenated(tmp_path: Path) -> None:
    d = _per_class(tmp_path / "dets")
    assert [p.name for p in per_class_folders(d)] == ["pointrcnn_Car_val", "pointrcnn_Cyclist_val",
                                                      "pointrcnn_Pedestrian_val"]
    assert detection_sequences(d) == ["0003", "0004"]
    rows = read_sequence_detection_rows(d, "0003")
    assert rows["type"].tolist() == ["Car", "Car", "Pedestrian"]
    assert rows["score"].tolist() == [4.5, 4.2, -0.4]  # the detector's own scale, negatives kept
    only_car = read_sequence_detection_rows(d, "0004")
    assert only_car["type"].tolist() == ["Car", "Car"]
    assert has_sequence_detections(d, "0004") and not has_sequence_detections(d, "0005")
    with pytest.raises(DftInputError, match="missing"):
        read_sequence_detection_rows(d, "0005")


def test_per_class_equals_the_concatenated_file(tmp_path: Path, kitti_tracking: Path) -> None:
    d = _per_class(tmp_path / "dets")
    flat = tmp_path / "flat"
    flat.mkdir()
    (flat / "0003.txt").write_text(CAR + PED)
    calib = TrackingRoot(kitti_tracking).calib("0003")
    a = load_sequence_detections(d, "0003", calib)
    b = load_sequence_detections(flat, "0003", calib)
    assert sorted(a) == sorted(b) == [0, 1]
    for f in a:
        assert (a[f].boxes == b[f].boxes).all() and a[f].classes.tolist() == b[f].classes.tolist()


def test_two_detection_sets_are_ambiguous(tmp_path: Path) -> None:
    d = _per_class(tmp_path / "dets")
    _per_class(d, split="test")
    with pytest.raises(DftInputError, match="several per-class detection sets"):
        detection_sequences(d)


def test_trackeval_data_folder_and_flat_layout(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "0007.txt").write_text(CAR)
    assert detection_sequences(tmp_path) == ["0007"]
    assert len(read_sequence_detection_rows(tmp_path, "0007")) == 2


def test_the_released_pointrcnn_folders(shared_data: Path) -> None:
    d = shared_data / "detections" / "pointrcnn"
    assert detection_sequences(d) == ["0001", "0006", "0008", "0010", "0012"]
    rows = read_sequence_detection_rows(d, "0001")
    classes = ("Car", "Cyclist", "Pedestrian")
    parts = [read_detection_file(d / f"pointrcnn_{c}_val" / "0001.txt") for c in classes]
    assert len(rows) == sum(len(p) for p in parts)
    assert rows["score"].min() < 0


def test_a_copied_class_folder_alone_is_read(tmp_path: Path, shared_data: Path) -> None:
    src = shared_data / "detections" / "pointrcnn" / "pointrcnn_Car_val"
    shutil.copytree(src, tmp_path / "d" / "pointrcnn_Car_val")
    rows = read_sequence_detection_rows(tmp_path / "d", "0006")
    assert set(rows["type"]) == {"Car"}
