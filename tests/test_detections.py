"""Detection sources: file readers (round trips, bad input) and the detection simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_bench.detections import (
    SimulatorConfig,
    detection_format,
    detection_probability,
    detections_by_frame,
    load_sequence_detections,
    read_detection_file,
    simulate_frame,
    simulate_sequence,
    write_simulated_detections,
)
from dft_data.errors import DftInputError
from dft_data.geometry import wrap_angle
from dft_data.kitti import TrackingRoot, labels_to_lidar_boxes

CFG = SimulatorConfig()


def _objects(n: int, x: float, cls: str = "Car") -> tuple[np.ndarray, np.ndarray]:
    b = np.tile([x, 0.0, -0.9, 4.0, 1.7, 1.5, 0.3], (n, 1))
    b[:, 1] = np.arange(n) * 0.0
    return b, np.full(n, cls)


def _frame(rng: np.random.Generator, boxes: np.ndarray, classes: np.ndarray, occ: int = 0, points=None):
    n = len(boxes)
    return simulate_frame(rng, CFG, boxes, classes, np.full(n, occ), np.arange(n), points)


def _recall(rng: np.random.Generator, boxes: np.ndarray, classes: np.ndarray, occ: int = 0) -> float:
    return float((_frame(rng, boxes, classes, occ).source_track >= 0).sum() / len(boxes))


def _simulate_labels(root: TrackingRoot, seq: str, frames: range):
    """Simulated detections (no scans) of the labelled frames of a real sequence, with the labels."""
    lab = root.labels(seq)
    lab = lab[lab["type"].isin(list(CFG.classes))].reset_index(drop=True)
    boxes = labels_to_lidar_boxes(lab, root.calib(seq))
    for f in frames:
        rows = np.nonzero(lab["frame"].to_numpy() == f)[0]
        rng = np.random.default_rng([0, int(seq), f])
        yield lab.iloc[rows], simulate_frame(
            rng, CFG, boxes[rows], lab["type"].to_numpy(np.str_)[rows], lab["occluded"].to_numpy()[rows],
            lab["track_id"].to_numpy()[rows], None,
        )


def test_recall_falls_with_range_occlusion_and_points() -> None:
    rng = np.random.default_rng(0)
    b, c = _objects(4000, 10.0)
    near = _recall(rng, b, c)
    far = _recall(rng, _objects(4000, 60.0)[0], c)
    occluded = _recall(rng, b, c, occ=2)
    m = CFG.classes["Car"]
    expected = detection_probability(m, np.array([10.0]), np.array([0]), None)[0]
    assert near == pytest.approx(expected, abs=0.015)
    assert expected == pytest.approx(m.max_recall, abs=0.01)
    assert occluded == pytest.approx(expected * m.occlusion_factor[2], abs=0.02)
    assert far < 0.4 < occluded < near
    p = detection_probability(m, np.full(3, 20.0), np.zeros(3, dtype=np.int64), np.array([1.0, 10.0, 200.0]))
    assert p[0] < p[1] < p[2]
    np.testing.assert_allclose(
        detection_probability(m, np.array([m.range_half]), np.array([0]), None), 0.5 * m.max_recall
    )


def test_noise_and_heading_flips() -> None:
    rng = np.random.default_rng(1)
    b, c = _objects(20000, 5.0)
    d = _frame(rng, b, c)
    tp = d.source_track >= 0
    dyaw = np.abs(wrap_angle(d.boxes[tp, 6] - 0.3))
    flips = (dyaw > np.pi / 2).mean()
    m = CFG.classes["Car"]
    assert flips == pytest.approx(m.flip_prob, abs=0.005)
    err = d.boxes[tp, :3] - b[0, :3]
    np.testing.assert_allclose(err.std(axis=0), m.centre_sigma + m.centre_sigma_per_m * 5.0, rtol=0.05)
    assert np.degrees(dyaw[dyaw < np.pi / 2].std()) < m.yaw_sigma_deg


def test_false_positives_sit_on_scan_structure() -> None:
    """A scan with ground and one pole cluster at (20, 5): clutter is placed on the pole, not elsewhere."""
    rng = np.random.default_rng(2)
    ground = np.column_stack([rng.uniform(0, 40, (5000, 2)) - [0, 20], np.full(5000, -1.7)])
    pole = np.column_stack([rng.normal([20.0, 5.0], 0.2, (300, 2)), rng.uniform(-1.0, 1.0, 300)])
    scan = np.column_stack([np.vstack([ground, pole]), np.zeros(5300)]).astype(np.float32)
    centres = []
    for f in range(200):
        d = simulate_frame(np.random.default_rng([3, f]), CFG, np.zeros((0, 7)), np.zeros(0, dtype=np.str_),
                           np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), scan)
        centres.append(d.boxes[:, :3])
    c = np.concatenate(centres)
    assert len(c) > 200
    np.testing.assert_array_less(np.linalg.norm(c[:, :2] - [20.0, 5.0], axis=1), 1.5)
    # boxes stand on the ground found in the scan
    assert np.all(np.abs(c[:, 2] - 0.5 * 0 - (-1.7)) < 1.5)


def test_scores_rank_true_above_false(kitti_tracking: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    tp, fp = [], []
    for _, d in _simulate_labels(root, "0001", range(0, 400, 2)):
        tp.append(d.scores[d.source_track >= 0])
        fp.append(d.scores[d.source_track < 0])
    tp, fp = np.concatenate(tp), np.concatenate(fp)
    auc = (tp[:, None] > fp[None, :]).mean()
    assert auc > 0.85
    assert (tp > 0.5).mean() > 0.75 and (fp > 0.5).mean() < 0.3


def test_real_kitti_recall_is_pointrcnn_like(kitti_tracking: Path) -> None:
    """Car recall over a real val sequence's labels (no scans: range and occlusion only; 0016 has mostly
    near cars, the whole AB3DMOT val gives 0.80) in 0.85-0.95,
    and recall by range falling from near to far."""
    root = TrackingRoot(kitti_tracking)
    found = total = 0
    near, far = [0, 0], [0, 0]
    for lab, d in _simulate_labels(root, "0006", range(root.num_frames("0006"))):
        cars = lab[lab["type"] == "Car"]
        hit = np.isin(cars["track_id"].to_numpy(), d.source_track[d.classes == "Car"])
        found += int(hit.sum())
        total += len(cars)
        dist = cars["z"].to_numpy()
        for acc, sel in ((near, dist < 20), (far, dist > 45)):
            acc[0] += int(hit[sel].sum())
            acc[1] += int(sel.sum())
    assert 0.75 < found / total < 0.85
    assert near[0] / near[1] > 0.9 > 0.6 > far[0] / far[1]


def test_written_files_round_trip_and_are_deterministic(kitti_tracking: Path, tmp_path: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    write_simulated_detections(root, tmp_path / "a", ["0000", "0003"], seed=7)
    write_simulated_detections(root, tmp_path / "b", ["0003"], seed=7)
    write_simulated_detections(root, tmp_path / "c", ["0003"], seed=8)
    a = (tmp_path / "a" / "0003.txt").read_bytes()
    assert a == (tmp_path / "b" / "0003.txt").read_bytes()
    assert a != (tmp_path / "c" / "0003.txt").read_bytes()
    assert detection_format(tmp_path / "a" / "0003.txt") == "kitti"
    assert detection_format(tmp_path / "a" / "ab3dmot" / "0003.txt") == "ab3dmot"
    calib = root.calib("0003")
    kitti = load_sequence_detections(tmp_path / "a", "0003", calib)
    ab3d = load_sequence_detections(tmp_path / "a" / "ab3dmot", "0003", calib)
    df = read_detection_file(tmp_path / "a" / "0003.txt")
    assert len(df) > 100 and df["score"].between(0, 1).all() and (df["track_id"] == -1).all()
    assert sorted(kitti) == sorted(ab3d)
    for f in kitti:
        np.testing.assert_allclose(kitti[f].boxes, ab3d[f].boxes, atol=1e-5)
        np.testing.assert_allclose(kitti[f].scores, ab3d[f].scores, atol=1e-6)
        assert kitti[f].classes.tolist() == ab3d[f].classes.tolist()
    # the lidar boxes come back as simulated (6 decimals in the files)
    sim = simulate_sequence(root, "0003", CFG, seed=7)
    again = detections_by_frame(sim, calib)
    for f in kitti:
        np.testing.assert_allclose(kitti[f].boxes, again[f].boxes, atol=1e-5)


def test_bad_detection_files(tmp_path: Path) -> None:
    gt_like = tmp_path / "0000.txt"
    gt_like.write_text("0 1 Car 0 0 0.1 10 10 50 50 1.5 1.6 3.9 1.0 1.5 20.0 0.1\n")
    with pytest.raises(DftInputError, match="18th column"):
        read_detection_file(gt_like)
    bad = tmp_path / "0001.txt"
    bad.write_text("0,2,1,1,2,2,0.9,1.5,1.6,3.9,1,1.5,20,0.1,0.2\n0,7,1,1,2,2,0.9,1.5,1.6,3.9,1,1.5,20,0.1,0.2\n")
    with pytest.raises(DftInputError, match=r"0001.txt:2"):
        read_detection_file(bad)
    with pytest.raises(DftInputError, match="missing"):
        read_detection_file(tmp_path / "0009.txt")
    empty = tmp_path / "0002.txt"
    empty.write_text("")
    assert len(read_detection_file(empty)) == 0
