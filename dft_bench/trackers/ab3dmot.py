"""AB3DMOT (Weng et al. 2020), written from the published description: a 3D Kalman filter with constant
velocity per track over ``(x, y, z, yaw, l, w, h, vx, vy, vz)``, the heading-flip correction, association
by 3D GIoU / IoU / centre distance with Hungarian or greedy matching, birth and death by min_hits and
max_age, one tracker per class with the published KITTI defaults.

Frame: tracks live in the current lidar frame; when the ego motion ``lidar_t_SE3_lidar_tm1`` is known the
filter states (position, velocity, heading and their covariances) are carried into the new frame before
the prediction, which is the same as filtering in a world frame, so a static car stays static while the
ego vehicle drives. Without ego motion the filter runs in the sensor frame, as AB3DMOT itself does.
All tracks of a class are filtered together as arrays (batched predict / update).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dft_bench.trackers.common import (
    Detections,
    FrameInput,
    IdCounter,
    TrackOutput,
    associate,
    concat_outputs,
)
from dft_data.geometry import SE3, giou_3d, iou_3d, wrap_angle

STATE_DIM = 10
MEAS_DIM = 7

# Constant velocity, one frame per step.
_F = np.eye(STATE_DIM)
_F[0, 7] = _F[1, 8] = _F[2, 9] = 1.0
# AB3DMOT's noise: P0 = 10 I with 1e4 on the unobserved velocities, Q = I with 0.01 on velocities, R = I.
_P0 = np.diag([10.0] * MEAS_DIM + [1e4] * 3)
_Q = np.diag([1.0] * MEAS_DIM + [0.01] * 3)
_R = np.eye(MEAS_DIM)
_STATE_ORDER = [0, 1, 2, 6, 3, 4, 5]  # box (x y z l w h yaw) -> measurement (x y z yaw l w h)
_BOX_ORDER = [0, 1, 2, 4, 5, 6, 3]  # measurement -> box


@dataclass(frozen=True)
class AB3DMOTClassConfig:
    """Association and life-cycle parameters of one class.

    metric: ``giou`` (3D GIoU), ``iou`` (3D IoU) or ``dist`` (3D centre distance, m); a pair is admissible
    when GIoU / IoU > threshold, or when distance < threshold. method: ``hungarian`` or ``greedy``.
    A track is reported once it has ``min_hits`` updates (or during the first ``min_hits`` frames) and
    was updated this frame; it is removed after ``max_age`` frames without update.
    """

    metric: str = "giou"
    threshold: float = -0.2
    method: str = "hungarian"
    min_hits: int = 3
    max_age: int = 2

    def __post_init__(self) -> None:
        if self.metric not in ("giou", "iou", "dist"):
            raise ValueError(f"unknown metric {self.metric!r} (giou, iou, dist)")
        if self.method not in ("hungarian", "greedy"):
            raise ValueError(f"unknown matching method {self.method!r} (hungarian, greedy)")


def _published_defaults() -> dict[str, AB3DMOTClassConfig]:
    return {
        "Car": AB3DMOTClassConfig("giou", -0.2, "hungarian", 3, 2),
        "Pedestrian": AB3DMOTClassConfig("giou", -0.4, "greedy", 1, 4),
        "Cyclist": AB3DMOTClassConfig("dist", 2.0, "hungarian", 3, 4),
    }


@dataclass(frozen=True)
class AB3DMOTConfig:
    """Per-class parameters (published KITTI defaults) and the detection score threshold."""

    classes: dict[str, AB3DMOTClassConfig] = field(default_factory=_published_defaults)
    min_score: float = 0.0


def boxes_to_measurements(boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Boxes (M, 7) ``x y z l w h yaw`` -> Kalman measurements (M, 7) ``x y z yaw l w h``."""
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 7)[:, _STATE_ORDER]


def states_to_boxes(states: NDArray[np.float64]) -> NDArray[np.float64]:
    """Kalman states (T, 10) -> boxes (T, 7)."""
    return states[:, :MEAS_DIM][:, _BOX_ORDER]


def orientation_correction(
    pred_yaw: NDArray[np.float64], det_yaw: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The predicted heading turned by pi where it differs from the detection's by more than 90 deg,
    so the update never spins a box around (detectors confuse front and back)."""
    d = wrap_angle(det_yaw - pred_yaw)
    return np.where(np.abs(d) > np.pi / 2, wrap_angle(pred_yaw + np.pi), pred_yaw)


def kalman_predict(x: NDArray[np.float64], p: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Constant-velocity prediction of states (T, 10) and covariances (T, 10, 10)."""
    x = x @ _F.T
    x[:, 3] = wrap_angle(x[:, 3])
    p = _F @ p @ _F.T + _Q
    return x, p


def kalman_update(
    x: NDArray[np.float64], p: NDArray[np.float64], z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Update of states (T, 10) / covariances (T, 10, 10) by measurements (T, 7) ``x y z yaw l w h``,
    after the heading-flip correction."""
    x = x.copy()
    x[:, 3] = orientation_correction(x[:, 3], z[:, 3])
    y = z - x[:, :MEAS_DIM]
    y[:, 3] = wrap_angle(y[:, 3])
    s = p[:, :MEAS_DIM, :MEAS_DIM] + _R
    kt = np.linalg.solve(s, p[:, :MEAS_DIM, :])  # (T, 7, 10) = K^T, S symmetric
    x = x + np.einsum("tij,ti->tj", kt, y)
    x[:, 3] = wrap_angle(x[:, 3])
    p = p - np.einsum("tji,tjk->tik", kt, p[:, :MEAS_DIM, :])
    return x, p


def ego_compensate(
    x: NDArray[np.float64], p: NDArray[np.float64], lidar_t_SE3_lidar_tm1: SE3
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """States (T, 10) and covariances of frame t-1 expressed in frame t."""
    r = lidar_t_SE3_lidar_tm1.rotation
    a = np.eye(STATE_DIM)
    a[0:3, 0:3] = r
    a[7:10, 7:10] = r
    x = x @ a.T
    x[:, 0:3] += lidar_t_SE3_lidar_tm1.translation
    x[:, 3] = wrap_angle(x[:, 3] + lidar_t_SE3_lidar_tm1.yaw)
    return x, a @ p @ a.T


def similarity(
    metric: str, boxes_a: NDArray[np.float64], boxes_b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Association similarity (T, D), higher is better; for ``dist`` it is minus the centre distance."""
    if metric == "giou":
        return giou_3d(boxes_a, boxes_b)
    if metric == "iou":
        return iou_3d(boxes_a, boxes_b)
    return -np.linalg.norm(boxes_a[:, None, :3] - boxes_b[None, :, :3], axis=-1)


@dataclass
class _ClassState:
    """The live tracks of one class: states (T, 10), covariances (T, 10, 10), ids, update counts,
    frames since the last update, and the score of the last matched detection."""

    x: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM)))
    p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM, STATE_DIM)))
    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    hits: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    since_update: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    scores: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    def keep(self, mask: NDArray[np.bool_]) -> None:
        self.x, self.p, self.ids = self.x[mask], self.p[mask], self.ids[mask]
        self.hits, self.since_update = self.hits[mask], self.since_update[mask]
        self.scores = self.scores[mask]


class AB3DMOT:
    """Online AB3DMOT: call :meth:`step` once per frame, in order."""

    name = "ab3dmot"

    def __init__(self, config: AB3DMOTConfig | None = None) -> None:
        self.config = config or AB3DMOTConfig()
        self._ids = IdCounter()
        self._state = {c: _ClassState() for c in self.config.classes}
        self._frames = 0

    def step(self, frame: FrameInput) -> TrackOutput:
        """Advance by one frame; returns the tracks reported at this frame."""
        self._frames += 1
        dets = frame.detections
        dets = dets.select(dets.scores >= self.config.min_score)
        outputs = []
        for cls, cfg in self.config.classes.items():
            st = self._state[cls]
            mine = dets.select(dets.classes == cls) if len(dets) else dets
            if len(st.ids) == 0 and len(mine) == 0:
                continue
            outputs.append(self._step_class(st, cfg, cls, mine, frame.lidar_t_SE3_lidar_tm1))
        return concat_outputs(outputs)

    def _step_class(
        self, st: _ClassState, cfg: AB3DMOTClassConfig, cls: str, dets: Detections, ego: SE3 | None
    ) -> TrackOutput:
        if len(st.ids):
            if ego is not None:
                st.x, st.p = ego_compensate(st.x, st.p, ego)
            st.x, st.p = kalman_predict(st.x, st.p)
            st.since_update += 1
        z = boxes_to_measurements(dets.boxes)
        if len(st.ids) and len(dets):
            sim = similarity(cfg.metric, states_to_boxes(st.x), dets.boxes)
            thr = -cfg.threshold if cfg.metric == "dist" else cfg.threshold
            m = associate(sim, thr, cfg.method)
            ti, di = m.matches[:, 0], m.matches[:, 1]
            if len(ti):
                st.x[ti], st.p[ti] = kalman_update(st.x[ti], st.p[ti], z[di])
                st.hits[ti] += 1
                st.since_update[ti] = 0
                st.scores[ti] = dets.scores[di]
            born = m.unmatched_detections
        else:
            born = np.arange(len(dets))
        if len(born):
            nx = np.zeros((len(born), STATE_DIM))
            nx[:, :MEAS_DIM] = z[born]
            st.x = np.concatenate([st.x, nx])
            st.p = np.concatenate([st.p, np.broadcast_to(_P0, (len(born), STATE_DIM, STATE_DIM))])
            st.ids = np.concatenate([st.ids, self._ids.take(len(born))])
            st.hits = np.concatenate([st.hits, np.ones(len(born), dtype=np.int64)])
            st.since_update = np.concatenate([st.since_update, np.zeros(len(born), dtype=np.int64)])
            st.scores = np.concatenate([st.scores, dets.scores[born]])
        report = (st.since_update == 0) & ((st.hits >= cfg.min_hits) | (self._frames <= cfg.min_hits))
        out = TrackOutput(
            states_to_boxes(st.x[report]),
            st.ids[report].copy(),
            np.full(int(report.sum()), cls, dtype=np.str_),
            st.scores[report].copy(),
        )
        st.keep(st.since_update < cfg.max_age)
        return out
