"""The bundled trackers on small hand-made scenes with pinned expectations."""

from __future__ import annotations

import numpy as np
import pytest

from dft_bench.records import Detections, FrameInput, GroundTruth, TrackOutput
from dft_bench.trackers.ab3dmot import (
    AB3DMOT,
    NOMINAL_CAM_FROM_LIDAR,
    AB3DMOTConfig,
    ab3dmot_match,
    camera_motion,
    compensate_positions,
    compensate_states,
    kalman_predict,
    kalman_update,
    orientation_correction,
    within_range,
)
from dft_bench.trackers.common import associate
from dft_bench.trackers.detflowtrack import DetFlowTrackTracker, kabsch_yaw, transform_boxes_by_flow
from dft_bench.trackers.flow_sources import IcpFlow, OracleFlow
from dft_bench.trackers.flow_tracker import FlowTrackerConfig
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
    # every tracker reports from the first frame: AB3DMOT while frame_count <= min_hits, the flow trackers
    # in the first min_hits + 2 frames (the released code's frame_id <= MIN_APPEAR_LIFE)
    assert len(ids) == 20


def test_ab3dmot_learns_the_velocity() -> None:
    traj = _straight(30, 0.0, 0.0, 1.2, -0.5)
    trk = AB3DMOT()
    _run(trk, _scene([traj]))
    np.testing.assert_allclose(trk.velocities()[0, :2], [1.2, -0.5], atol=0.02)
    # the filter runs in the camera frame: velocity (1.2, -0.5, 0) lidar is (0.5, 0, 1.2) camera
    np.testing.assert_allclose(trk.tracks.x[0, 7:10], [0.5, 0.0, 1.2], atol=0.02)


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
    if name == "ab3dmot":
        # AB3DMOT reports the coasting track (time_since_update < max_age) with its predicted box
        assert len(outs[10]) == 1 and outs[10].track_ids[0] == ids[0]
        np.testing.assert_allclose(outs[10].boxes[0], traj[10], atol=0.05)
    else:
        # nothing while unmatched, and the run of matches starts again: reported from its 3rd match on
        assert [len(outs[f]) for f in range(9, 15)] == [1, 0, 0, 0, 1, 1]


@pytest.mark.parametrize("name", ["translation+oracle", "detflowtrack+oracle"])
def test_flow_trackers_report_every_track_in_the_first_frames(name: str) -> None:
    """Frames 0-4 (min_hits + 2) report every live track, the coasting one with its moved box; from frame
    5 on only tracks with 3 consecutive matches: the car missed at frame 3 is matched at 4 and 5 and shows
    again at 6, a car first seen at frame 6 shows from frame 8."""
    a = _straight(12, 0.0, 0.0, 1.0, 0.0)
    b = _straight(12, 0.0, 8.0, 1.0, 0.0)
    dropped = {(0, 3)} | {(1, f) for f in range(6)}
    outs = _run(_trackers()[name], _scene([a, b], dropped=dropped))
    assert [len(o) for o in outs] == [1, 1, 1, 1, 1, 0, 1, 1, 2, 2, 2, 2]
    np.testing.assert_allclose(outs[3].boxes[0], a[3], atol=1e-6)
    assert len(set(_ids_of_object(outs, a))) == 1


def test_flow_trackers_without_the_first_frames_rule() -> None:
    traj = _straight(10, 0.0, 0.0, 1.0, 0.0)
    trk = DetFlowTrackTracker(OracleFlow(), FlowTrackerConfig(report_first_frames=False))
    assert [len(o) for o in _run(trk, _scene([traj]))] == [0, 0] + [1] * 8


def test_flow_tracker_config_is_checked() -> None:
    with pytest.raises(ValueError, match="min_hits"):
        FlowTrackerConfig(min_hits=0)


def test_ab3dmot_updated_variant_reports_only_updated_tracks() -> None:
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    frames = _scene([traj], dropped={(0, 10)})
    full = _run(AB3DMOT(), frames)
    updated = _run(AB3DMOT(AB3DMOTConfig(report="updated")), frames)
    assert len(updated[10]) == 0
    for f in set(range(20)) - {10}:
        np.testing.assert_array_equal(updated[f].boxes, full[f].boxes)
        np.testing.assert_array_equal(updated[f].track_ids, full[f].track_ids)


def test_ab3dmot_car_track_dies_after_max_age() -> None:
    """Car max_age 2: one missed frame is bridged, two end the track and a new id is born."""
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)
    outs = _run(AB3DMOT(), _scene([traj], dropped={(0, 10), (0, 11)}))
    ids = _ids_of_object(outs, traj)
    assert len(set(ids)) == 2
    # reported while coasting at frame 10 (time_since_update 1), gone at 11; the new track (min_hits 3)
    # is reported from its third hit, frame 14
    assert [len(outs[f]) for f in range(9, 16)] == [1, 1, 0, 0, 0, 1, 1]


def test_detflowtrack_bridges_three_misses_but_not_four() -> None:
    """The released MAX_MISS_TIME 3: a track survives three missed frames and is deleted at the fourth."""
    traj = _straight(20, 0.0, 0.0, 1.0, 0.0)

    def ids(dropped: set[tuple[int, int]]) -> list[int]:
        return _ids_of_object(_run(DetFlowTrackTracker(OracleFlow()), _scene([traj], dropped=dropped)), traj)

    assert len(set(ids({(0, 8), (0, 9), (0, 10)}))) == 1
    assert len(set(ids({(0, 8), (0, 9), (0, 10), (0, 11)}))) == 2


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
    np.testing.assert_allclose(trk.velocities()[0, :2], [1.0, 0.3], atol=0.05)


def test_orientation_correction_hand_cases() -> None:
    """AB3DMOT's rule, case by case: (0, 3.1) flips to -pi and then moves a turn up to pi (|3.1 + pi| >=
    270 deg); (0, 1) stays; (3, -3) differ by 6 rad >= 270 deg, so the prediction moves a turn down;
    (1, -2) flips to 1 + pi, brought into range."""
    pred = np.array([0.0, 0.0, 3.0, 1.0])
    det = np.array([3.1, 1.0, -3.0, -2.0])
    pre, obs = orientation_correction(pred, det)
    np.testing.assert_allclose(pre, [np.pi, 0.0, 3.0 - 2 * np.pi, 1.0 + np.pi - 2 * np.pi])
    np.testing.assert_array_equal(obs, det)
    assert (np.abs(obs - pre) <= np.pi / 2 + 1e-12).all()
    np.testing.assert_allclose(
        within_range(np.array([np.pi, -np.pi, 3.5, -4.0, 7.0])),
        [-np.pi, -np.pi, 3.5 - 2 * np.pi, -4.0 + 2 * np.pi, 7.0 - 2 * np.pi],
    )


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


@pytest.mark.parametrize("ego", ["position", "state", "off"])
def test_ego_compensation_keeps_a_static_car_static(ego: str) -> None:
    """The ego drives 1 m/frame forward past a parked car: with ego motion (either mode) the filter sees
    it static; without, it learns the apparent -1 m/frame."""
    trk = AB3DMOT(AB3DMOTConfig(ego=ego))
    for f in range(10):
        motion = SE3.from_yaw(0.0, [-1.0, 0.0, 0.0])
        dets = Detections(_box(20.0 - f, 5.0, 0.3)[None], [0.9], ["Car"])
        trk.step(FrameInput(f, dets, None, motion if f else None))
    expected = [-1.0, 0.0, 0.0] if ego == "off" else [0.0, 0.0, 0.0]
    np.testing.assert_allclose(trk.velocities()[0], expected, atol=0.05 if ego == "off" else 1e-9)


def test_ego_compensation_hand_computed() -> None:
    """A quarter turn of the ego about lidar +z, in the nominal camera frame: a state at camera (0, 0, 1)
    (lidar (1, 0, 0)) heading +x lidar (ry = -pi/2) moving 1 m/frame forward ends at camera (-1, 0, 0)
    with ry = -pi, moving along camera -x; position-only compensation moves the position alone."""
    motion = camera_motion(NOMINAL_CAM_FROM_LIDAR, SE3.from_yaw(np.pi / 2, [0.0, 0.0, 0.0]))
    x = np.zeros((1, 10))
    x[0, :7] = [0.0, 0.0, 1.0, -np.pi / 2, 4.0, 1.8, 1.6]
    x[0, 7:10] = [0.0, 0.0, 1.0]
    xs, ps = compensate_states(x, np.eye(10)[None], motion, np.pi / 2)
    np.testing.assert_allclose(xs[0, :4], [-1.0, 0.0, 0.0, -np.pi], atol=1e-12)
    np.testing.assert_allclose(xs[0, 7:10], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ps[0], np.eye(10), atol=1e-12)
    xp = compensate_positions(x, motion)
    np.testing.assert_allclose(xp[0, :3], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(xp[0, 3:], x[0, 3:])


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


def test_ab3dmot_match_is_hungarian_over_all_pairs_then_thresholded() -> None:
    """AB3DMOT maximises the total affinity over every pair, then undoes matches below the threshold:
    here (0, 0) + (1, 1) (total 0.4) beats (0, 1) + (1, 0) (total 0.0, both admissible), and (1, 1) at
    -0.5 < -0.2 is undone, so detection 1 starts a track although it could have matched track 0."""
    aff = np.array([[0.9, 0.0], [0.0, -0.5]], dtype=np.float32)
    pairs, unmatched = ab3dmot_match(aff, -0.2, "hungarian")
    assert pairs.tolist() == [[0, 0]] and unmatched.tolist() == [1]
    h = associate(aff.T.astype(np.float64), -0.2, "hungarian")  # the count-first rule keeps both
    assert len(h.matches) == 2
    # birth order: detections never assigned first (ascending), then the undone ones in match order
    pairs, unmatched = ab3dmot_match(np.array([[-0.5], [-0.9]], dtype=np.float32), -0.2, "hungarian")
    assert len(pairs) == 0 and unmatched.tolist() == [1, 0]
    # the kept affinity is non-strict (>=): a distance of exactly the threshold matches
    pairs, _ = ab3dmot_match(np.array([[-2.0]], dtype=np.float32), -2.0, "hungarian")
    assert pairs.tolist() == [[0, 0]]


def test_ab3dmot_match_greedy_order_and_ties() -> None:
    """Greedy: decreasing affinity, ties by lower detection then lower track (det-major order)."""
    aff = np.array([[0.9, 0.8], [0.85, 0.1]], dtype=np.float32)
    pairs, unmatched = ab3dmot_match(aff, 0.2, "greedy")
    assert pairs.tolist() == [[0, 0]] and unmatched.tolist() == [1]
    pairs, unmatched = ab3dmot_match(np.full((2, 2), 0.5, dtype=np.float32), -0.4, "greedy")
    assert pairs.tolist() == [[0, 0], [1, 1]] and len(unmatched) == 0
    # undone greedy matches join the births after the never-assigned detections
    aff = np.array([[-0.6], [-0.5], [-0.9]], dtype=np.float32)
    pairs, unmatched = ab3dmot_match(aff, -0.4, "greedy")
    assert len(pairs) == 0 and unmatched.tolist() == [0, 2, 1]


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


def test_ab3dmot_keeps_negative_scores_unless_told() -> None:
    """AB3DMOT filters no detection (PointRCNN's scores are logits, often < 0); min_score is opt-in."""
    frames = [FrameInput(f, Detections(_box(float(f), 0.0, 0.0)[None], [-0.7], ["Car"])) for f in range(5)]
    assert all(len(o) == 1 and o.scores[0] == -0.7 for o in _run(AB3DMOT(), frames))
    assert all(len(o) == 0 for o in _run(AB3DMOT(AB3DMOTConfig(min_score=0.0)), frames))


def test_ab3dmot_writes_the_detection_image_box_and_alpha_and_reports_newest_first() -> None:
    """AB3DMOT's ``info``: the image box, alpha and score written are the last matched detection's, also
    while the track coasts; within a class the newest track comes first."""
    def dets(f: int) -> Detections:
        boxes = np.stack([_box(float(f), 0.0, 0.0), _box(float(f), 8.0, 0.0)])
        return Detections(boxes, [0.9, 0.8], ["Car", "Car"], [[f, 1, 2, 3], [f, 5, 6, 7]], [0.1 * f, -0.2])

    frames = [FrameInput(f, dets(f)) for f in range(4)]
    frames.append(FrameInput(4, dets(4).select(np.array([False, True]))))
    outs = _run(AB3DMOT(), frames)
    assert outs[0].track_ids.tolist() == [2, 1]  # ids from 1, newest first
    np.testing.assert_array_equal(outs[3].boxes_2d, [[3, 5, 6, 7], [3, 1, 2, 3]])
    # frame 4: track 1 coasts and keeps frame 3's image box, alpha and score
    assert outs[4].track_ids.tolist() == [2, 1]
    np.testing.assert_array_equal(outs[4].boxes_2d, [[4, 5, 6, 7], [3, 1, 2, 3]])
    np.testing.assert_allclose(outs[4].alpha, [-0.2, 0.3])
    np.testing.assert_allclose(outs[4].scores, [0.8, 0.9])
