"""`load_pair`: from a flow folder and on the fly give the same pair; the `FramePair` record checks itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import OBJECTS, build_world

from dft_data.errors import DftInputError
from dft_data.flow.pairs import FramePair, load_pair
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.geometry import SE3, points_in_boxes
from dft_data.kitti.root import TrackingRoot


def test_load_pair_from_folder_equals_on_the_fly(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=4)
    run_flow(TrackingRoot(root), tmp_path / "flow", FlowConfig(), sequences=["0000"])
    tr = TrackingRoot(root)
    stored = load_pair(tr, "0000", 1, flow_dir=tmp_path / "flow")
    fresh = load_pair(root, "0000", 1)
    for name in stored.__dataclass_fields__:
        a, b = getattr(stored, name), getattr(fresh, name)
        if isinstance(a, SE3) and isinstance(b, SE3):
            a, b = a.as_matrix(), b.as_matrix()
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(stored.points1, tr.read_scan("0000", 1))
    np.testing.assert_array_equal(stored.points2, tr.read_scan("0000", 2))
    assert stored.lidar_t_SE3_lidar_tm1 is not None and stored.flow.shape == (len(stored.points1), 3)
    assert sorted(stored.track_ids1.tolist()) == list(range(len(OBJECTS)))
    assert set(stored.classes1.tolist()) == {o[0] for o in OBJECTS}
    # p + flow of the points of a box at t-1 lands in the same track's box at t (1 cm label precision)
    moved = stored.points1[:, :3] + stored.flow
    assert stored.point_track_id is not None
    inbox = stored.point_track_id >= 0
    idx = points_in_boxes(moved[inbox], stored.boxes2, 0.03)
    np.testing.assert_array_equal(stored.track_ids2[idx], stored.point_track_id[inbox])


def test_load_pair_translation_stride_and_errors(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=4, oxts=False)
    pair = load_pair(root, "0000", 0, stride=2, method="translation")
    assert pair.point_track_id is not None
    assert pair.lidar_t_SE3_lidar_tm1 is None and not pair.valid[pair.point_track_id < 0].any()
    k = int(pair.track_ids1[0])
    j = int(np.flatnonzero(pair.track_ids2 == k)[0])
    shift = (pair.boxes2[j, :3] - pair.boxes1[0, :3]).astype(np.float32)
    mine = pair.flow[pair.point_track_id == k]
    assert len(mine) == 400
    np.testing.assert_allclose(mine, np.tile(shift, (len(mine), 1)), atol=1e-6)
    run_flow(TrackingRoot(root), tmp_path / "flow", FlowConfig(), sequences=["0000"])
    with pytest.raises(DftInputError, match="not 2"):
        load_pair(root, "0000", 0, flow_dir=tmp_path / "flow", stride=2)
    (tmp_path / "flow" / "0000" / "000000.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(DftInputError, match="not a readable flow npz"):
        load_pair(root, "0000", 0, flow_dir=tmp_path / "flow")
    (tmp_path / "flow" / "0000" / "000001.npz").unlink()
    with pytest.raises(DftInputError, match="no flow labels"):
        load_pair(root, "0000", 1, flow_dir=tmp_path / "flow")


def test_frame_pair_converts_and_checks_shapes() -> None:
    pts, boxes = np.zeros((5, 4)), np.zeros((2, 7))
    pair = FramePair(pts, pts[:3], boxes, boxes[:1], [1, 2], [1], ["Car", "Van"], ["Car"], np.zeros((5, 3)),
                     np.ones(5))
    assert pair.points1.dtype == np.float32 and pair.flow.dtype == np.float32 and pair.valid.dtype == bool
    assert pair.track_ids1.dtype == np.int64 and pair.classes2.tolist() == ["Car"]
    assert pair.lidar_t_SE3_lidar_tm1 is None and pair.point_track_id is None and pair.pasted1 is None
    ids = pair.with_(point_track_id=[1, 1, -1, 2, -1]).point_track_id
    assert ids is not None and ids.dtype == np.int32 and pair.point_track_id is None  # a copy, not in place
    with pytest.raises(ValueError, match="flow"):
        pair.with_(flow=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="frame 1: 2 boxes, 1 ids"):
        pair.with_(track_ids1=[1])
    with pytest.raises(ValueError, match="point_track_id has 4 entries for 5 points"):
        pair.with_(point_track_id=[1, 1, 1, 1])
    with pytest.raises(ValueError, match="pasted2 has 2 entries for 1 boxes"):
        pair.with_(pasted2=[True, False])
