"""Detection sources: file readers (round trips, bad input) and the simulator with the bundled model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_bench.detections import (
    bundled_model,
    detection_format,
    detections_by_frame,
    load_sequence_detections,
    match_sequence,
    read_detection_file,
    simulate_sequence,
    write_simulated_detections,
)
from dft_bench.detections.model import QUANTILE_LEVELS
from dft_bench.detections.simulator import free_anchor, structure_points
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot

MODEL = bundled_model()


def test_bundled_model_on_real_labels_is_pointrcnn_like(kitti_tracking: Path, tmp_path: Path) -> None:
    """Sequence 0006 is not among the five the bundled model was fitted on: car recall in 0.85-0.97 and
    lower beyond 50 m than at 10-30 m, scores on PointRCNN's own scale (unbounded logits, true above
    false)."""
    root = TrackingRoot(kitti_tracking)
    write_simulated_detections(root, tmp_path, ["0006"], MODEL, seed=0, ab3dmot=False)
    m = match_sequence(root, tmp_path, "0006").classes["Car"]
    hit = m.gt_det >= 0
    r = np.hypot(m.boxes[:, 0], m.boxes[:, 1])
    assert 0.85 < hit.mean() < 0.97
    assert hit[(r > 10) & (r < 30)].mean() > hit[r > 50].mean()
    scores = m.dets["score"].to_numpy()
    tp, fp = scores[m.status == 1], scores[m.status == 0]
    assert len(fp) > 50 and np.median(tp) > 3.0 > np.median(fp)
    assert scores.min() < 0.0 and scores.max() > 8.0
    assert (tp[:, None] > fp[None, :]).mean() > 0.85


def test_false_positives_sit_on_scan_structure() -> None:
    """A scan with ground and one pole cluster at (20, 5): free false positives go on the pole, standing on
    the ground found in the scan; without a scan, at the fitted range / azimuth."""
    rng = np.random.default_rng(2)
    ground = np.column_stack([rng.uniform(0, 40, (5000, 2)) - [0, 20], np.full(5000, -1.7)])
    pole = np.column_stack([rng.normal([20.0, 5.0], 0.2, (300, 2)), rng.uniform(-1.0, 1.0, 300)])
    scan = np.column_stack([np.vstack([ground, pole]), np.zeros(5300)]).astype(np.float32)
    structure = structure_points(scan, np.zeros((0, 7)))
    fp = MODEL.classes["Car"].fp
    for _ in range(50):
        a = free_anchor(structure, rng.random(6), (5.0, 60.0), fp.free_azimuth)
        assert np.hypot(a[0] - 20.0, a[1] - 5.0) < 1.0 and a[2] == pytest.approx(-1.7, abs=0.01)
    a = free_anchor(None, np.full(6, 0.5), fp.free_range, fp.free_azimuth)
    assert np.hypot(a[0], a[1]) == pytest.approx(np.interp(0.5, QUANTILE_LEVELS, fp.free_range))
    assert np.arctan2(a[1], a[0]) == pytest.approx(np.interp(0.5, QUANTILE_LEVELS, fp.free_azimuth))
    assert a[2] == pytest.approx(-1.73)


def test_roots_with_scans_are_simulated_deterministically(tmp_path: Path) -> None:
    from helpers import build_world

    root = TrackingRoot(build_world(tmp_path / "w", seqs=2, frames=8))
    assert root.has_scans("0000")
    a = simulate_sequence(root, "0001", MODEL, seed=4)
    write_simulated_detections(root, tmp_path / "d", ["0001", "0000"], MODEL, seed=4)
    b = read_detection_file(tmp_path / "d" / "0001.txt")
    assert len(a) == len(b) > 0
    np.testing.assert_allclose(a["z"], b["z"], atol=1e-5)
    assert (tmp_path / "d" / "0000.txt").read_bytes() != (tmp_path / "d" / "0001.txt").read_bytes()


def test_written_files_round_trip_and_are_deterministic(kitti_tracking: Path, tmp_path: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    write_simulated_detections(root, tmp_path / "a", ["0000", "0003"], seed=7)
    write_simulated_detections(root, tmp_path / "b", ["0003"], MODEL, seed=7)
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
    assert len(df) > 100 and (df["track_id"] == -1).all()
    assert sorted(kitti) == sorted(ab3d)
    for f in kitti:
        np.testing.assert_allclose(kitti[f].boxes, ab3d[f].boxes, atol=1e-5)
        np.testing.assert_allclose(kitti[f].scores, ab3d[f].scores, atol=1e-6)
        assert kitti[f].classes.tolist() == ab3d[f].classes.tolist()
    # the lidar boxes come back as simulated (6 decimals in the files)
    sim = simulate_sequence(root, "0003", MODEL, seed=7)
    again = detections_by_frame(sim, calib)
    for f in kitti:
        np.testing.assert_allclose(kitti[f].boxes, again[f].boxes, atol=1e-5)


def test_bad_detection_files(tmp_path: Path) -> None:
    gt_like = tmp_path / "0000.txt"
    gt_like.write_text("0 1 Car 0 0 0.1 10 10 50 50 1.5 1.6 3.9 1.0 1.5 20.0 0.1\n")
    with pytest.raises(DftInputError, match="18th column"):
        read_detection_file(gt_like)
    bad = tmp_path / "0001.txt"
    bad.write_text(
        "0,2,1,1,2,2,0.9,1.5,1.6,3.9,1,1.5,20,0.1,0.2\n0,7,1,1,2,2,0.9,1.5,1.6,3.9,1,1.5,20,0.1,0.2\n"
    )
    with pytest.raises(DftInputError, match=r"0001.txt:2"):
        read_detection_file(bad)
    with pytest.raises(DftInputError, match="missing"):
        read_detection_file(tmp_path / "0009.txt")
    empty = tmp_path / "0002.txt"
    empty.write_text("")
    assert len(read_detection_file(empty)) == 0
