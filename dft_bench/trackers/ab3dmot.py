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
    FrameInput,
    IdCounter,
    TrackOutput,
    associate,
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
class _Tracks:
    """The live tracks: states (T, 10), covariances (T, 10, 10), ids, class index into the config's
    classes, update counts, frames since the last update, and the score of the last matched detection."""

    x: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM)))
    p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM, STATE_DIM)))
    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    cls: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    hits: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    since_update: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    scores: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    def keep(self, mask: NDArray[np.bool_]) -> None:
        self.x, self.p, self.ids, self.cls = self.x[mask], self.p[mask], self.ids[mask], self.cls[mask]
        self.hits, self.since_update = self.hits[mask], self.since_update[mask]
        self.scores = self.scores[mask]

    def add(
        self, z: NDArray[np.float64], ids: NDArray[np.int64], cls: NDArray[np.int64], scores: NDArray
    ) -> None:
        """New tracks from measurements (B, 7), at rest, with the initial covariance."""
        n = len(z)
        nx = np.zeros((n, STATE_DIM))
        nx[:, :MEAS_DIM] = z
        self.x = np.concatenate([self.x, nx])
        self.p = np.concatenate([self.p, np.broadcast_to(_P0, (n, STATE_DIM, STATE_DIM))])
        self.ids = np.concatenate([self.ids, ids])
        self.cls = np.concatenate([self.cls, cls])
        self.hits = np.concatenate([self.hits, np.ones(n, dtype=np.int64)])
        self.since_update = np.concatenate([self.since_update, np.zeros(n, dtype=np.int64)])
        self.scores = np.concatenate([self.scores, scores])


class AB3DMOT:
    """Online AB3DMOT: call :meth:`step` once per frame, in order.

    The Kalman filter runs on all tracks at once; association is per class (its metric, threshold and
    matching method) on blocks of one similarity matrix per metric.
    """

    name = "ab3dmot"

    def __init__(self, config: AB3DMOTConfig | None = None) -> None:
        self.config = config or AB3DMOTConfig()
        self._names = np.array(list(self.config.classes), dtype=np.str_)
        cfgs = list(self.config.classes.values())
        self._cfgs = cfgs
        self._min_hits = np.array([c.min_hits for c in cfgs], dtype=np.int64)
        self._max_age = np.array([c.max_age for c in cfgs], dtype=np.int64)
        self._ids = IdCounter()
        self.tracks = _Tracks()
        self._frames = 0

    def step(self, frame: FrameInput) -> TrackOutput:
        """Advance by one frame; returns the tracks reported at this frame."""
        self._frames += 1
        dets = frame.detections
        det_cls = _class_index(self._names, dets.classes)
        keep = (det_cls >= 0) & (dets.scores >= self.config.min_score)
        dets, det_cls = dets.select(keep), det_cls[keep]
        trk = self.tracks
        if len(trk.ids):
            if frame.lidar_t_SE3_lidar_tm1 is not None:
                trk.x, trk.p = ego_compensate(trk.x, trk.p, frame.lidar_t_SE3_lidar_tm1)
            trk.x, trk.p = kalman_predict(trk.x, trk.p)
            trk.since_update += 1
        z = boxes_to_measurements(dets.boxes)
        born = np.arange(len(dets))
        if len(trk.ids) and len(dets):
            ti, di = self._associate(states_to_boxes(trk.x), trk.cls, dets.boxes, det_cls)
            if len(ti):
                trk.x[ti], trk.p[ti] = kalman_update(trk.x[ti], trk.p[ti], z[di])
                trk.hits[ti] += 1
                trk.since_update[ti] = 0
                trk.scores[ti] = dets.scores[di]
                born = np.setdiff1d(born, di)
        if len(born):
            trk.add(z[born], self._ids.take(len(born)), det_cls[born], dets.scores[born])
        report = (trk.since_update == 0) & (
            (trk.hits >= self._min_hits[trk.cls]) | (self._frames <= self._min_hits[trk.cls])
        )
        out = TrackOutput(
            states_to_boxes(trk.x[report]), trk.ids[report], self._names[trk.cls[report]], trk.scores[report]
        )
        trk.keep(trk.since_update < self._max_age[trk.cls])
        return out

    def _associate(
        self,
        track_boxes: NDArray[np.float64],
        track_cls: NDArray[np.int64],
        det_boxes: NDArray[np.float64],
        det_cls: NDArray[np.int64],
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Matched (track indices, detection indices), class by class."""
        sims: dict[str, NDArray[np.float64]] = {}
        tis, dis = [], []
        for k, cfg in enumerate(self._cfgs):
            rows = np.nonzero(track_cls == k)[0]
            cols = np.nonzero(det_cls == k)[0]
            if len(rows) == 0 or len(cols) == 0:
                continue
            if cfg.metric not in sims:
                sims[cfg.metric] = similarity(cfg.metric, track_boxes, det_boxes)
            thr = -cfg.threshold if cfg.metric == "dist" else cfg.threshold
            m = associate(sims[cfg.metric][np.ix_(rows, cols)], thr, cfg.method)
            tis.append(rows[m.matches[:, 0]])
            dis.append(cols[m.matches[:, 1]])
        if not tis:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        return np.concatenate(tis), np.concatenate(dis)


def _class_index(names: NDArray[np.str_], classes: NDArray[np.str_]) -> NDArray[np.int64]:
    """Index (M,) of each class name in ``names``, -1 for classes not tracked."""
    out = np.full(len(classes), -1, dtype=np.int64)
    for k, name in enumerate(names):
        out[classes == name] = k
    return out
