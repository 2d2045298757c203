"""Replay of real KITTI label_02 tracklets (`dft synth --from-labels`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dft_data.errors import DftInputError
from dft_data.geometry import box_motion, points_to_box_local
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, read_tracking_labels
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.validate import validate_tracking_root
from dft_data.synth import SynthConfig, synthesize
from dft_data.synth.replay import replay_sources
from dft_data.synth.writer import replay_labels

CONFIG = SynthConfig(azimuth_step_deg=0.8)
FRAMES = 4


@pytest.fixture(scope="module")
def replayed(kitti_tracking: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return replay_labels(
        tmp_path_factory.mktemp("replay") / "root",
        kitti_tracking / "label_02",
        CONFIG,
        3,
        max_seqs=2,
        max_frames=FRAMES,
    )


def _sim(root: Path, seq: str, t: int) -> dict[str, np.ndarray]:
    with np.load(root / "training" / "sim_flow" / seq / f"{t:06d}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_replay_writes_the_real_labels_and_calibs(replayed: Path, kitti_tracking: Path) -> None:
    tr = TrackingRoot(replayed)
    assert tr.sequences() == ["0000", "0001"]
    assert validate_tracking_root(tr).exit_code == 0
    for seq in tr.sequences():
        real = read_tracking_labels(kitti_tracking / "label_02" / f"{seq}.txt")
        real = real[real["frame"] < FRAMES].reset_index(drop=True)
        pd.testing.assert_frame_equal(tr.labels(seq), real, atol=1e-6)
        a, b = tr.calib(seq), read_calib(kitti_tracking / "calib" / f"{seq}.txt")
        np.testing.assert_array_equal(a.cam_from_lidar, b.cam_from_lidar)
        assert "Tr_velo_cam " in tr.calib_path(seq).read_text()
        assert tr.scan_frames(seq) == list(range(FRAMES))


def test_replayed_object_points_lie_in_the_real_boxes_and_move_with_them(replayed: Path) -> None:
    tr = TrackingRoot(replayed)
    seq = "0000"
    labels, calib = tr.labels(seq), tr.calib(seq)
    objects = labels[labels["track_id"] >= 0]
    seen = 0
    for t in range(FRAMES - 1):
        sim = _sim(replayed, seq, t)
        pts = tr.read_scan(seq, t)[:, :3].astype(np.float64)
        now, nxt = objects[objects["frame"] == t], objects[objects["frame"] == t + 1]
        boxes_now = labels_to_lidar_boxes(now, calib)
        for tid, box in zip(now["track_id"], boxes_now, strict=True):
            sel = sim["track_id"] == tid
            local = points_to_box_local(pts[sel], box)
            assert np.all(np.abs(local) <= box[3:6] / 2 + 1e-4)
            if sel.any() and tid in set(nxt["track_id"]):
                box_next = labels_to_lidar_boxes(nxt[nxt["track_id"] == tid], calib)[0]
                expected = box_motion(box, box_next).transform_from(pts[sel]) - pts[sel]
                np.testing.assert_allclose(sim["flow"][sel], expected, atol=1e-4)
                assert sim["valid"][sel].all()
                seen += 1
        # no oxts beside the real labels: the ego stands still
        np.testing.assert_allclose(sim["lidar_t_SE3_lidar_tm1"], np.eye(4), atol=1e-12)
        static = sim["track_id"] < 0
        np.testing.assert_allclose(sim["flow"][static], 0.0, atol=1e-6)
    assert seen >= 5


def test_replay_follows_oxts_when_given(tmp_path: Path) -> None:
    config = SynthConfig(n_seqs=1, n_frames=4, azimuth_step_deg=1.0)
    source = synthesize(tmp_path / "source", config, 2)
    again = replay_labels(tmp_path / "again", source / "training" / "label_02", config, 2)
    for t in range(3):
        np.testing.assert_allclose(
            _sim(again, "0000", t)["lidar_t_SE3_lidar_tm1"],
            _sim(source, "0000", t)["lidar_t_SE3_lidar_tm1"],
            atol=1e-5,
        )
    pd.testing.assert_frame_equal(TrackingRoot(again).labels("0000"), TrackingRoot(source).labels("0000"))


def test_replay_sources_name_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="not a label_02 folder"):
        replay_sources(tmp_path / "none")
    (tmp_path / "label_02").mkdir()
    with pytest.raises(DftInputError, match="no label files"):
        replay_sources(tmp_path / "label_02")
    (tmp_path / "label_02" / "0003.txt").write_text("")
    with pytest.raises(DftInputError, match="calib"):
        replay_sources(tmp_path / "label_02")


def test_replay_reports_malformed_inputs_with_file_and_line(tmp_path: Path, kitti_tracking: Path) -> None:
    labels = tmp_path / "label_02"
    labels.mkdir()
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "0000.txt").write_text((kitti_tracking / "calib" / "0000.txt").read_text())
    good = (kitti_tracking / "label_02" / "0000.txt").read_text().splitlines()[:3]
    (labels / "0000.txt").write_text("\n".join([*good, "0 7 Car 0 0 oops"]) + "\n")
    with pytest.raises(DftInputError, match=r"0000.txt:4"):
        replay_labels(tmp_path / "out", labels, CONFIG, 0)
    (labels / "0000.txt").write_text("\n".join(good) + "\n")
    (tmp_path / "oxts").mkdir()
    (tmp_path / "oxts" / "0000.txt").write_text("")
    with pytest.raises(DftInputError, match="fewer oxts rows"):
        replay_labels(tmp_path / "out", labels, CONFIG, 0)
    assert not (tmp_path / "out" / "training" / "label_02").exists()
