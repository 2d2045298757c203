"""Flow labels on real KITTI tracklets (../shared/data sequence 0001, whose scans 177-180 are missing in
KITTI): scans are synthetic points sampled inside the real boxes, so every expected label is known."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from dft_data.flow.pipeline import FlowConfig, read_flow_npz, run_flow
from dft_data.geometry import box_motions
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import write_velodyne

FRAMES = [f for f in range(170, 187) if not 177 <= f <= 180]


@pytest.fixture(scope="module")
def real_root(tmp_path_factory: pytest.TempPathFactory, kitti_tracking: Path) -> Path:
    root = tmp_path_factory.mktemp("real") / "root"
    for part in ("label_02", "calib"):
        (root / "training" / part).mkdir(parents=True)
        shutil.copy(kitti_tracking / part / "0001.txt", root / "training" / part / "0001.txt")
    tr = TrackingRoot(root)
    df = tr.labels("0001")
    rng = np.random.default_rng([0, 1])
    for f in FRAMES:
        rows = df[(df["frame"] == f) & (df["type"] != "DontCare")]
        boxes = labels_to_lidar_boxes(rows, tr.calib("0001"))
        local = rng.uniform(-0.45, 0.45, (len(boxes), 50, 3)) * boxes[:, None, 3:6]
        c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
        x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1] + boxes[:, None, 0]
        y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1] + boxes[:, None, 1]
        z = local[..., 2] + boxes[:, None, 2]
        pts = np.column_stack([x.ravel(), y.ravel(), z.ravel(), np.zeros(x.size)])
        write_velodyne(root / "training" / "velodyne" / "0001" / f"{f:06d}.bin", pts)
    return root


def test_real_tracklets_gap_and_labels(real_root: Path) -> None:
    man = run_flow(TrackingRoot(real_root), real_root.parent / "flow", FlowConfig(), sequences=["0001"])
    skipped = {(p["frame"], p["frame_to"]): p["reason"] for p in man["skipped_pairs"]}
    for tm1 in range(176, 181):
        assert (tm1, tm1 + 1) in skipped
    assert skipped[(176, 177)] == "missing scan 000177" and skipped[(180, 181)] == "missing scan 000180"
    assert man["ego_known"] == {"0001": False}
    done = sorted(int(p.stem) for p in (real_root.parent / "flow" / "0001").glob("*.npz"))
    assert done == [f for f in FRAMES if f + 1 in FRAMES]
    tr = TrackingRoot(real_root)
    df, calib = tr.labels("0001"), tr.calib("0001")
    for tm1 in done:
        d = read_flow_npz(real_root.parent / "flow" / "0001" / f"{tm1:06d}.npz")
        r0 = df[(df["frame"] == tm1) & (df["type"] != "DontCare")]
        r1 = df[(df["frame"] == tm1 + 1) & (df["type"] != "DontCare")]
        b0, b1 = labels_to_lidar_boxes(r0, calib), labels_to_lidar_boxes(r1, calib)
        ids0, ids1 = r0["track_id"].to_numpy(), r1["track_id"].to_numpy()
        owner = np.repeat(ids0, 50)  # the points were written box by box, 50 each
        np.testing.assert_array_equal(d["track_id"], owner)
        for j, k in enumerate(ids0):
            mine = owner == k
            hit = np.flatnonzero(ids1 == k)
            if len(hit) == 0:
                assert not d["valid"][mine].any()
                continue
            assert d["valid"][mine].all()
            r, t = box_motions(b0[j], b1[hit[0]])
            p = tr.read_scan("0001", tm1)[mine, :3].astype(np.float64)
            np.testing.assert_allclose(d["flow"][mine], p @ r[0].T + t[0] - p, atol=1e-4)
