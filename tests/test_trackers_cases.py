"""The bundled trackers on small hand-made scenes with pinned expectations."""

from __future__ import annotations

import numpy as np
import pytest

from dft_bench.trackers.ab3dmot import (
    AB3DMOT,
    ego_compensate,
    kalman_predict,
    kalman_update,
    orientation_correction,
)
from dft_bench.trackers.common import Detections, FrameInput, GroundTruth, TrackOutput, associate
from dft_bench.trackers.detflowtrack import DetFlowTrackTracker, kabsch_yaw, transform_boxes_by_flow
from dft_bench.trackers.flow_sources import IcpFlow, OracleFlow
from dft_bench.trackers.translation import TranslationTracker
from dft_data.geometry import SE3, box_motion, wrap_angle

CAR = (4.0, 1.8, 1.6)


def _box(x: float, y: float, yaw: float, dims: tuple[float, float, float] = CAR) -> np.ndarray:
    return np.array([x, y, -0.9, *dims, yaw])


def _local_points(n: int, dims: tuple[float, float, float], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) - 0.5) * np.array(dims) * 0.9


def _scene(
    trajectories: list[np.ndarray],
    dropped: set[tuple[int, int]] = frozenset(),
    flipped: set[tuple[int, int]] = frozenset(),
    classes: list[str] | None = None,
) -> list[FrameInput]:
    """Frames of rigid objects following boxes (F, 7) each; every object carries fixed in-box points,
    plus a flat ground. ``dropped`` / ``flipped``: (object, frame) detections removed / turned by pi."""
    n_frames = len(trajectories[0])
    classes = classes or ["Car"] * len(trajectories)
    ground = np.random.default_rng(99).random((400, 3)) * [60, 40, 0] + [-10, -20, -1.7]
    local = [_local_points(150, tuple(t[0, 3:6]), 10 + k) for k, t in enumerate(trajectories)]
    frames = []
    for f in range(n_frames):
        boxes = np.stack([t[f] for t in trajectories])
        pts = [ground]
        for k, b in enumerate(boxes):
            c, s = np.cos(b[6]), np.sin(b[6])
            r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            pts.append(local[k] @ r.T + b[:3])
        points = np.concatenate(pts)
        points = np.column_stack([points, np.zeros(len(points))]).astype(np.float32)
        keep = [k for k in range(len(boxes)) if (k, f) not in dropped]
        det_boxes = boxes[keep].copy()
        for j, k in enumerate(keep):
            if (k, f) in flipped:
                det_boxes[j, 6] = wrap_angle(det_boxes[j, 6] + np.pi)
        dets = Detections(det_boxes, np.full(len(keep), 0.9), np.array([classes[k] for k in keep]))
        gt = GroundTruth(boxes, np.arange(len(boxes), dtype=np.int64))
        frames.append(FrameInput(f, dets, points, SE3.identity(), gt))
    return frames


def _run(tracker, frames: list[FrameInput]) -> list[TrackOutput]:
    return [tracker.step(fr) for fr in frames]


def _ids_of_object(outputs: list[TrackOutput], trajectory: np.ndarray, tol: float = 1.5) -> list[int]:
    """Frame by frame, the id of the reported box nearest to the object's box (centres within ``tol`` m)."""
    ids = []
    for f, out in enumerate(outputs):
        if len(out):
            d = np.linalg.norm(out.boxes[:, :2] - trajectory[f, :2], axis=1)
            if d.min() < tol:
                ids.append(int(out.track_ids[np.argmin(d)]))
    return ids


def _straight(n: int, x0: float, y0: float, vx: float, vy: float) -> np.ndarray:
    yaw = np.arctan2(vy, vx)
    return np.stack([_box(x0 + vx * f, y0 + vy * f, yaw) for f in range(n)])


def _u_turn() -> np.ndarray:
    """8 frames along +x at 1 m/frame, a half circle of radius 6 m in 16 frames, 8 frames back along -x."""
    boxes = [_box(float(f), 0.0, 0.0) for f in range(8)]
    for k in range(1, 17):
        a = np.pi * k / 16
        boxes.append(_box(7 + 6 * np.sin(a), 6 - 6 * np.cos(a), a))
    boxes += [_box(7.0 - f, 12.0, np.pi) for f in range(1, 9)]
    return np.stack(boxes)


def _trackers() -> dict[str, object]:
    return {
        "ab3dmot": AB3DMOT(),
        "translation+oracle": TranslationTracker(OracleFlow()),
        "detflowtrack+oracle": DetFlowTrackTracker(OracleFlow()),
        "detflowtrack+icp": DetFlowTrackTracker(IcpFlow()),
    }


@pytest.mark.parametrize("name", list(_trackers()))
def test_constant_velocity_one_identity(name: str) -> None:
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    outs = _run(_trackers()[name], _scene([traj]))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 1
    # AB3DMOT reports from the first frame (frame_count <= min_hits); the flow trackers from the 3rd hit.
    assert len(ids) == (20 if name == "ab3dmot" else 18)


def test_ab3dmot_learns_the_velocity() -> None:
    traj = _straight(30, 0.0, 0.0, 1.2, -0.5)
    trk = AB3DMOT()
    _run(trk, _scene([traj]))
    np.testing.assert_allclose(trk.tracks.x[0, 7:9], [1.2, -0.5], atol=0.02)


@pytest.mark.parametrize("name", ["ab3dmot", "detflowtrack+oracle", "detflowtrack+icp"])
def test_u_turn_keeps_identity(name: str) -> None:
    traj = _u_turn()
    outs = _run(_trackers()[name], _scene([traj]))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 1
    assert len(ids) >= len(traj) - 2


def test_detflowtrack_oracle_predicts_the_u_turn_exactly() -> None:
    traj = _u_turn()
    frames = _scene([traj])
    trk = DetFlowTrackTracker(OracleFlow())
    for f in range(12):
        trk.step(frames[f])
    pred = trk.predict(frames[11], frames[12])
    np.testing.assert_allclose(pred[0], traj[12], atol=1e-6)


@pytest.mark.parametrize("name", list(_trackers()))
def test_two_cars_passing_keep_their_identities(name: str) -> None:
    a = _straight(24, 0.0, 1.2, 1.0, 0.0)
    b = _straight(24, 23.0, -1.2, -1.0, 0.0)
    outs = _run(_trackers()[name], _scene([a, b]))
    ia, ib = _ids_of_object(outs, a), _ids_of_object(outs, b)
    assert len(set(ia)) == 1 and len(set(ib)) == 1 and ia[0] != ib[0]


def test_two_pedestrians_crossing_x() -> None:
    """Two pedestrians crossing at right angles through the same point one frame apart."""
    ped = (0.8, 0.6, 1.7)
    a = np.stack([_box(-5 + 0.5 * f, 0.0, 0.0, ped) for f in range(21)])
    b = np.stack([_box(0.0, -5.5 + 0.5 * f, np.pi / 2, ped) for f in range(21)])
    for trk in (AB3DMOT(), DetFlowTrackTracker(OracleFlow())):
        outs = _run(trk, _scene([a, b], classes=["Pedestrian", "Pedestrian"]))
        ia, ib = _ids_of_object(outs, a), _ids_of_object(outs, b)
        assert len(set(ia)) == 1 and len(set(ib)) == 1 and ia[0] != ib[0]


@pytest.mark.parametrize("name", list(_trackers()))
def test_missed_detection_inside_max_age(name: str) -> None:
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    outs = _run(_trackers()[name], _scene([traj], dropped={(0, 10)}))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 1
    assert len(outs[10]) == 0  # nothing reported while unmatched


def test_ab3dmot_car_track_dies_after_max_age() -> None:
    """Car max_age 2: one missed frame is bridged, two end the track and a new id is born."""
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    outs = _run(AB3DMOT(), _scene([traj], dropped={(0, 10), (0, 11)}))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 2


def test_detflowtrack_bridges_two_misses_but_not_three() -> None:
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    two = _ids_of_object(
        _run(DetFlowTrackTracker(OracleFlow()), _scene([traj], dropped={(0, 8), (0, 9)})), traj
    )
    three = _ids_of_object(
        _run(DetFlowTrackTracker(OracleFlow()), _scene([traj], dropped={(0, 8), (0, 9), (0, 10)})), traj
    )
    assert len(set(two)) == 1 and len(set(three)) == 2


@pytest.mark.parametrize("name", list(_trackers()))
def test_heading_flip_keeps_identity(name: str) -> None:
    traj = _straight(20, 0.0, 0.0, 1.0, 0.3)
    outs = _run(_trackers()[name], _scene([traj], flipped={(0, 8), (0, 12)}))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 1 and len(ids) >= 18


def test_ab3dmot_heading_flip_does_not_spin_the_box() -> None:
    """Without the correction the update would average the two headings (a box turned ~90 deg)."""
    traj = _straight(20, 0.0, 0.0, 1.0, 0.3)
    outs = _run(AB3DMOT(), _scene([traj], flipped={(0, 8)}))
    for f in (8, 9, 12):
        d = abs(float(wrap_angle(outs[f].boxes[0, 6] - traj[f, 6])))
        assert min(d, np.pi - d) < 0.05
    trk = AB3DMOT()
    _run(trk, _scene([traj], flipped={(0, 8)}))
    np.testing.assert_allclose(trk.tracks.x[0, 7:9], [1.0, 0.3], atol=0.05)


def test_orientation_correction_hand_cases() -> None:
    pred = np.array([0.0, 0.0, 3.0, 1.0])
    det = np.array([3.1, 1.0, -3.0, -2.0])
    expected = [wrap_angle(np.pi), 0.0, 3.0, wrap_angle(1.0 + np.pi)]
    np.testing.assert_allclose(orientation_correction(pred, det), expected)


def test_kalman_step_hand_computed() -> None:
    """One predict + update of a single track against the scalar Kalman formulas on the x axis."""
    x = np.zeros((1, 10))
    x[0, 7] = 1.0
    p = np.diag([10.0] * 7 + [1e4] * 3)[None]
    xp, pp = kalman_predict(x, p)
    assert pp[0, 0, 0] == pytest.approx(10 + 1e4 + 1)  # P_xx + P_vv + Q_xx
    assert pp[0, 0, 7] == pytest.approx(1e4)
    z = np.array([[2.0, 0, 0, 0, 0, 0, 0]])
    xu, _ = kalman_update(xp, pp, z)
    k_x = pp[0, 0, 0] / (pp[0, 0, 0] + 1.0)
    k_v = pp[0, 7, 0] / (pp[0, 0, 0] + 1.0)
    assert xu[0, 0] == pytest.approx(1.0 + k_x * 1.0)
    assert xu[0, 7] == pytest.approx(1.0 + k_v * 1.0)


def test_ego_compensation_keeps_a_static_car_static() -> None:
    """The ego drives 1 m/frame forward past a parked car: with ego motion the filter sees it static."""
    trk = AB3DMOT()
    for f in range(10):
        ego = SE3.from_yaw(0.0, [-1.0, 0.0, 0.0])
        dets = Detections(_box(20.0 - f, 5.0, 0.3)[None], [0.9], ["Car"])
        trk.step(FrameInput(f, dets, None, ego if f else None))
    np.testing.assert_allclose(trk.tracks.x[0, 7:10], 0.0, atol=1e-9)
    x = np.zeros((1, 10))
    x[0, :4] = [1.0, 0.0, 0.0, 0.0]
    x[0, 7] = 1.0
    xe, pe = ego_compensate(x, np.eye(10)[None], SE3.from_yaw(np.pi / 2, [0.0, 0.0, 0.0]))
    np.testing.assert_allclose(xe[0, [0, 1, 3, 7, 8]], [0.0, 1.0, np.pi / 2, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(pe[0], np.eye(10), atol=1e-12)


def test_kabsch_recovers_a_rigid_yaw_motion() -> None:
    rng = np.random.default_rng(0)
    b0 = np.array([[3.0, 1.0, -0.5, 4.0, 2.0, 1.5, 0.4], [-6.0, 2.0, -0.5, 1.0, 1.0, 1.7, -2.0]])
    b1 = np.array([[4.0, 1.5, -0.4, 4.0, 2.0, 1.5, 0.7], [-6.3, 2.2, -0.5, 1.0, 1.0, 1.7, 2.9]])
    pts, moved, idx = [], [], []
    for k in range(2):
        p = b0[k, :3] + (rng.random((50, 3)) - 0.5)
        pts.append(p)
        moved.append(box_motion(b0[k], b1[k]).transform_from(p))
        idx.append(np.full(50, k))
    pts, moved, idx = np.concatenate(pts), np.concatenate(moved), np.concatenate(idx)
    theta, _, _, cnt = kabsch_yaw(idx, pts, moved, 2)
    np.testing.assert_allclose(theta, wrap_angle(b1[:, 6] - b0[:, 6]), atol=1e-12)
    out, ok = transform_boxes_by_flow(b0, idx, pts, moved)
    np.testing.assert_allclose(out, b1, atol=1e-9)
    assert ok.all() and (cnt == 50).all()


def test_associate_hungarian_and_greedy_differ_as_expected() -> None:
    sim = np.array([[0.9, 0.8], [0.85, 0.1]])
    h = associate(sim, 0.2, "hungarian")
    g = associate(sim, 0.2, "greedy")
    assert h.matches.tolist() == [[0, 1], [1, 0]]
    assert g.matches.tolist() == [[0, 0]] and g.unmatched_tracks.tolist() == [1]
    none = associate(np.full((2, 3), -1.0), 0.0)
    assert len(none.matches) == 0 and none.unmatched_detections.tolist() == [0, 1, 2]
    gated = associate(np.array([[-np.inf, 0.5]]), 0.2)
    assert gated.matches.tolist() == [[0, 1]]


def test_ab3dmot_cyclist_associates_by_centre_distance() -> None:
    """Cyclists match by centre distance < 2 m: after 6 still frames a 1.8 m jump keeps the id, 2.3 m does
    not (the boxes no longer overlap either way, so IoU-based association would lose both)."""
    cyc = (1.8, 0.6, 1.7)

    def ids_after_jump(jump: float) -> set[int]:
        trk = AB3DMOT()
        ids = set()
        for f in range(10):  # the new track of a lost cyclist is reported from its 3rd hit (frame 8)
            x = 10.0 + (jump if f >= 6 else 0.0)
            out = trk.step(FrameInput(f, Detections(_box(x, 0.0, np.pi / 2, cyc)[None], [0.9], ["Cyclist"])))
            ids.update(out.track_ids.tolist())
        return ids

    assert len(ids_after_jump(1.8)) == 1
    assert len(ids_after_jump(2.3)) == 2
