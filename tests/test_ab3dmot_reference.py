"""Our ``ab3dmot`` against AB3DMOT itself: its own output on the real PointRCNN detections of five KITTI val
sequences (../shared/data/ab3dmot_output, xinshuoweng/AB3DMOT at 61f3bd7, ego_com false); its association
metrics, re-implemented here from its ``dist_metrics.py``, and filterpy's Kalman formulas, one track at a
time, as independent second versions."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import ConvexHull, QhullError

from dft_bench.eval import evaluate
from dft_bench.trackers.ab3dmot import (
    affinity,
    kalman_predict,
    kalman_update,
    orientation_correction,
    within_range,
)
from dft_bench.trackers.runner import TrackerSpec, parse_tracker_key, run_tracker
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, read_tracking_labels

SEQS = ["0001", "0006", "0008", "0010", "0012"]
CLASSES = ("Car", "Pedestrian", "Cyclist")
VALUES = ["alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "score"]


@pytest.fixture(scope="module")
def runs(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ab3dmot`` and ``ab3dmot@updated`` on the PointRCNN detections, beside AB3DMOT's own output
    (copied into the temporary trackers folder as ``reference``)."""
    out = tmp_path_factory.mktemp("ab3dmot_ref")
    root = TrackingRoot(shared_data / "kitti_tracking")
    for key in ("ab3dmot", "ab3dmot@updated"):
        run_tracker(root, shared_data / "detections" / "pointrcnn", out, parse_tracker_key(key), SEQS)
    ref = out / "reference" / "data"
    ref.mkdir(parents=True)
    for s in SEQS:
        shutil.copy(shared_data / "ab3dmot_output" / "pointrcnn_val" / f"{s}.txt", ref / f"{s}.txt")
    return out


def _identical_rows(ours: pd.DataFrame, ref: pd.DataFrame) -> pd.Series:
    """Row by row (same file order): whether frame, type and every value agree to the 6 decimals both
    write (ry modulo a turn: pi and -pi are the same heading), for rows whose ids map one to one."""
    same = ours["frame"].to_numpy() == ref["frame"].to_numpy()
    same &= ours["type"].to_numpy() == ref["type"].to_numpy()
    same &= (np.abs(ours[VALUES].to_numpy() - ref[VALUES].to_numpy()) <= 1.5e-6).all(axis=1)
    dry = np.abs((ours["ry"].to_numpy() - ref["ry"].to_numpy() + np.pi) % (2 * np.pi) - np.pi)
    same &= dry <= 1.5e-6
    # ids up to renaming: the id correspondence of the rows must be one to one
    pairs = pd.DataFrame({"a": ours["track_id"].to_numpy(), "b": ref["track_id"].to_numpy()})
    majority = pairs[same].groupby("a")["b"].agg(lambda v: v.mode().iloc[0])
    same &= pairs["a"].map(majority).to_numpy() == pairs["b"].to_numpy()
    assert majority.is_unique
    return pd.Series(same, index=ref.index)


def test_rows_equal_ab3dmot_output(runs: Path) -> None:
    """Every output row of every frame equals AB3DMOT's, in its order (class by class, newest track first),
    ids up to renaming: 100 % of rows per class (car 6503, pedestrian 7679, cyclist 883)."""
    counts = {c: [0, 0] for c in CLASSES}
    for s in SEQS:
        ours = read_tracking_labels(runs / "ab3dmot" / "data" / f"{s}.txt")
        ref = read_tracking_labels(runs / "reference" / "data" / f"{s}.txt")
        assert len(ours) == len(ref), s
        same = _identical_rows(ours, ref)
        for c in CLASSES:
            rows = ref["type"] == c
            counts[c][0] += int(same[rows].sum())
            counts[c][1] += int(rows.sum())
    assert counts == {"Car": [6503, 6503], "Pedestrian": [7679, 7679], "Cyclist": [883, 883]}


def test_scores_equal_ab3dmot_and_the_updated_variant_scores_higher(runs: Path, shared_data: Path) -> None:
    """TrackEval 2D over the five sequences: ours = AB3DMOT's (car HOTA 70.10 per the data README);
    reporting only updated tracks scores higher on these detections (72.5 / 14.5, why the variant stays)."""
    res = evaluate(shared_data / "kitti_tracking", runs, SEQS).summary
    for cls in ("car", "pedestrian"):
        for field in ("HOTA", "DetA", "AssA", "MOTA", "IDSW"):
            assert res["ab3dmot"][cls][field] == pytest.approx(res["reference"][cls][field], abs=1e-9)
    assert res["reference"]["car"]["HOTA"] == pytest.approx(70.10, abs=0.02)
    assert res["ab3dmot@updated"]["car"]["HOTA"] > res["ab3dmot"]["car"]["HOTA"] + 1.0
    assert res["ab3dmot@updated"]["pedestrian"]["HOTA"] > res["ab3dmot"]["pedestrian"]["HOTA"] + 1.0


def test_frames_beyond_the_sequence_are_refused(shared_data: Path, tmp_path: Path) -> None:
    dets = tmp_path / "dets"
    dets.mkdir()
    src = shared_data / "detections" / "pointrcnn" / "pointrcnn_Car_val" / "0012.txt"
    lines = src.read_text().splitlines()
    bad = "78," + lines[5].split(",", 1)[1]
    (dets / "0012.txt").write_text("\n".join([*lines[:5], bad, *lines[5:]]) + "\n")
    root = TrackingRoot(shared_data / "kitti_tracking")  # 0012 has frames 0-77
    with pytest.raises(DftInputError, match="frame 78, but sequence 0012 has frames 0-77") as e:
        run_tracker(root, dets, tmp_path / "out", TrackerSpec("ab3dmot"), ["0012"])
    assert e.value.line == 6 and e.value.path == dets / "0012.txt"
    assert not (tmp_path / "out" / "ab3dmot" / "data" / "0012.txt").exists()


# AB3DMOT's association metrics, written again from its dist_metrics.py / box.py (camera frame boxes
# ``x y z ry l w h``, bottom centre): corners by roty, bottom face in the x-z plane, Sutherland-Hodgman
# clipping with its inside test, qhull areas, heights along camera y.


def _corners(b: np.ndarray) -> np.ndarray:
    x, y, z, ry, length, w, h = b
    c, s = np.cos(ry), np.sin(ry)
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    half = length / 2
    local = np.array(
        [[half, half, -half, -half, half, half, -half, -half], [0, 0, 0, 0, -h, -h, -h, -h],
         [w / 2, -w / 2, -w / 2, w / 2, w / 2, -w / 2, -w / 2, w / 2]]
    )
    return (r @ local).T + [x, y, z]


def _clip(subject: list, clip: list) -> list | None:
    def inside(p: np.ndarray) -> bool:
        return (cp2[0] - cp1[0]) * (p[1] - cp1[1]) > (cp2[1] - cp1[1]) * (p[0] - cp1[0])

    def cross_point() -> list:
        dc = [cp1[0] - cp2[0], cp1[1] - cp2[1]]
        dp = [s[0] - e[0], s[1] - e[1]]
        n1 = cp1[0] * cp2[1] - cp1[1] * cp2[0]
        n2 = s[0] * e[1] - s[1] * e[0]
        n3 = 1.0 / (dc[0] * dp[1] - dc[1] * dp[0])
        return [(n1 * dp[0] - n2 * dc[0]) * n3, (n1 * dp[1] - n2 * dc[1]) * n3]

    out = list(subject)
    cp1 = clip[-1]
    for cp2 in clip:
        inp, out = out, []
        if not inp:
            return None
        s = inp[-1]
        for e in inp:
            if inside(e):
                if not inside(s):
                    out.append(cross_point())
                out.append(e)
            elif inside(s):
                out.append(cross_point())
            s = e
        cp1 = cp2
    return out or None


def _reference_iou(a: np.ndarray, b: np.ndarray, giou: bool) -> float:
    ca, cb = _corners(a), _corners(b)
    bot_a, bot_b = ca[-5::-1, [0, 2]], cb[-5::-1, [0, 2]]
    inter = _clip(list(bot_a), list(bot_b))
    try:
        i2 = ConvexHull(np.array(inter)).volume if inter is not None else 0.0
    except QhullError:  # a degenerate (zero-area) intersection
        i2 = 0.0
    h_in = max(0.0, min(ca[0, 1], cb[0, 1]) - max(ca[4, 1], cb[4, 1]))
    i3 = i2 * h_in
    u3 = a[4] * a[5] * a[6] + b[4] * b[5] * b[6] - i3
    if not giou:
        return i3 / u3
    c2 = ConvexHull(np.vstack([bot_a, bot_b])).volume
    h_un = max(0.0, max(ca[0, 1], cb[0, 1]) - min(ca[4, 1], cb[4, 1]))
    c3 = c2 * h_un
    return i3 / u3 - (c3 - u3) / c3


def _random_camera_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    centre = rng.normal([0.0, 1.6, 20.0], [2.0, 0.3, 2.0], (n, 3))
    dims = rng.uniform([3.0, 1.4, 1.3], [5.0, 2.0, 1.9], (n, 3))  # l w h
    ry = rng.uniform(-np.pi, np.pi, (n, 1))
    return np.hstack([centre, ry, dims])


@pytest.mark.parametrize("metric", ["giou", "iou"])
def test_affinity_equals_ab3dmot_definitions(metric: str) -> None:
    rng = np.random.default_rng(5)
    a = _random_camera_boxes(rng, 25)
    b = _random_camera_boxes(rng, 24)
    got = affinity(metric, a, b)
    assert got.dtype == np.float32
    want = np.array([[_reference_iou(x, y, metric == "giou") for y in b] for x in a])
    np.testing.assert_allclose(got, want, atol=2e-6)
    assert (want > 0.1).sum() > 10
    if metric == "giou":
        assert (want < -0.3).sum() > 20
    # Identical boxes: ours gives 1; AB3DMOT's strict inside test meets the coincident edges there and its
    # clipping divides by zero, so that one case is not compared (it never occurred on the real data).
    assert affinity(metric, a[:1], a[:1])[0, 0] == pytest.approx(1.0, abs=1e-6)


def test_distance_affinity_is_the_corner_mean_distance() -> None:
    rng = np.random.default_rng(6)
    a, b = _random_camera_boxes(rng, 7), _random_camera_boxes(rng, 5)
    ca = np.array([_corners(x).mean(axis=0) for x in a])
    cb = np.array([_corners(y).mean(axis=0) for y in b])
    want = -np.linalg.norm(ca[:, None] - cb[None], axis=-1)
    np.testing.assert_allclose(affinity("dist", a, b), want, rtol=1e-6)


def test_batched_kalman_equals_the_per_track_textbook_filter() -> None:
    """Predict + update of a batch against one track at a time with filterpy's formulas (x = F x,
    P = F P F' + Q; S = H P H' + R, K = P H' S^-1, x += K (z - H x), P = (I - K H) P (I - K H)' + K R K'),
    after AB3DMOT's orientation correction, over 30 frames of noisy measurements."""
    rng = np.random.default_rng(7)
    n = 6
    f = np.eye(10)
    f[0, 7] = f[1, 8] = f[2, 9] = 1.0
    h = np.eye(7, 10)
    q = np.diag([1.0] * 7 + [0.01] * 3)
    x = np.zeros((n, 10))
    x[:, :7] = _random_camera_boxes(rng, n)
    p = np.broadcast_to(np.diag([10.0] * 7 + [1e4] * 3), (n, 10, 10)).copy()
    xr, pr = x.copy(), p.copy()
    for _ in range(30):
        x, p = kalman_predict(x, p)
        z = x[:, :7] + rng.normal(0, 0.3, (n, 7))
        z[:, 3] = within_range(z[:, 3] + np.where(rng.random(n) < 0.2, np.pi, 0.0))  # some flipped headings
        x, p = kalman_update(x, p, z)
        for t in range(n):
            xt = f @ xr[t]
            xt[3] = within_range(xt[3])
            pt = f @ pr[t] @ f.T + q
            zt = z[t].copy()
            pre, obs = orientation_correction(np.array([xt[3]]), np.array([zt[3]]))
            xt[3], zt[3] = pre[0], obs[0]
            s = h @ pt @ h.T + np.eye(7)
            k = pt @ h.T @ np.linalg.inv(s)
            xt = xt + k @ (zt - h @ xt)
            xt[3] = within_range(xt[3])
            ikh = np.eye(10) - k @ h
            xr[t], pr[t] = xt, ikh @ pt @ ikh.T + k @ k.T
        np.testing.assert_allclose(x, xr, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p, pr, rtol=1e-9, atol=1e-9)
