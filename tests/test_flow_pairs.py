"""`load_pair`: from a flow folder and on the fly give the same pair."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_flow_world import OBJECTS, build_world

from dft_data.errors import DftInputError
from dft_data.flow.pairs import load_pair
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.geometry import points_in_boxes
from dft_data.kitti.root import TrackingRoot


def test_load_pair_from_folder_equals_on_the_fly(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=4)
    run_flow(root, tmp_path / "flow", ["0000"], FlowConfig(), progress=False)
    tr = TrackingRoot(root)
    stored = load_pair(tr, "0000", 1, flow_dir=tmp_path / "flow")
    fresh = load_pair(root, "0000", 1)
    for name in stored.__dataclass_fields__:
        a, b = getattr(stored, name), getattr(fresh, name)
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(stored.points1, tr.read_scan("0000", 1))
    np.testing.assert_array_equal(stored.points2, tr.read_scan("0000", 2))
    assert stored.ego_known and stored.flow.shape == (len(stored.points1), 3)
    assert sorted(stored.track_ids1.tolist()) == list(range(len(OBJECTS)))
    assert set(stored.classes1.tolist()) == {o[0] for o in OBJECTS}
    # p + flow of the points of a box at t-1 lands in the same track's box at t (1 cm label precision)
    moved = stored.points1[:, :3] + stored.flow
    inbox = stored.point_track_id >= 0
    idx = points_in_boxes(moved[inbox], stored.boxes2, 0.03)
    np.testing.assert_array_equal(stored.track_ids2[idx], stored.point_track_id[inbox])


def test_load_pair_translation_stride_and_errors(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=4, oxts=False)
    pair = load_pair(root, "0000", 0, stride=2, method="translation")
    assert not pair.ego_known and not pair.valid[pair.point_track_id < 0].any()
    np.testing.assert_array_equal(pair.lidar_t_SE3_lidar_tm1, np.eye(4))
    k = int(pair.track_ids1[0])
    j = int(np.flatnonzero(pair.track_ids2 == k)[0])
    shift = (pair.boxes2[j, :3] - pair.boxes1[0, :3]).astype(np.float32)
    mine = pair.flow[pair.point_track_id == k]
    assert len(mine) == 400
    np.testing.assert_allclose(mine, np.tile(shift, (len(mine), 1)), atol=1e-6)
    run_flow(root, tmp_path / "flow", ["0000"], FlowConfig(), progress=False)
    with pytest.raises(DftInputError, match="not 2"):
        load_pair(root, "0000", 0, flow_dir=tmp_path / "flow", stride=2)
    (tmp_path / "flow" / "0000" / "000000.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(DftInputError, match="not a readable flow npz"):
        load_pair(root, "0000", 0, flow_dir=tmp_path / "flow")
    (tmp_path / "flow" / "0000" / "000001.npz").unlink()
    with pytest.raises(DftInputError, match="no flow labels"):
        load_pair(root, "0000", 1, flow_dir=tmp_path / "flow")
