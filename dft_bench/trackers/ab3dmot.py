"""AB3DMOT (Weng et al. 2020) as its published KITTI code runs it (xinshuoweng/AB3DMOT at 61f3bd7,
``main.py --dataset KITTI --det_name pointrcnn``), rule for rule; docs/trackers.md lists the rules.

The filter runs in the rectified camera frame of KITTI, as AB3DMOT's does: measurements and states are
``(x, y, z, ry, l, w, h)`` with ``x y z`` the box's bottom centre (camera: x right, y down, z forward)
and ``ry`` about camera +y; states add the velocity ``(vx, vy, vz)`` of that point (camera frame, per
frame). Lidar boxes in, lidar boxes out: the tracker converts with the sequence's ``cam_from_lidar``
(``R_rect @ Tr_velo_to_cam``), exactly as the label reader / writer do, so a detection file read into lidar
boxes and tracked gives the numbers AB3DMOT computes on the file itself. All tracks are filtered together
as arrays (batched predict / update); association is per class, as AB3DMOT runs one tracker per class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.records import FrameInput, TrackOutput
from dft_bench.trackers.common import IdCounter
from dft_data.geometry import SE3, camera_to_lidar_boxes, giou_3d, iou_3d, lidar_to_camera_boxes

STATE_DIM = 10
MEAS_DIM = 7

# Constant velocity, one frame per step.
_F = np.eye(STATE_DIM)
_F[0, 7] = _F[1, 8] = _F[2, 9] = 1.0
# AB3DMOT's filterpy setup: P0 = 10 I with 1e4 on the unobserved velocities, Q = I with 0.01 on the
# velocities, R = I, H = [I_7 0].
_P0 = np.diag([10.0] * MEAS_DIM + [1e4] * 3)
_Q = np.diag([1.0] * MEAS_DIM + [0.01] * 3)
_EYE = np.eye(STATE_DIM)

#: The KITTI camera axes in lidar terms (cam x = -lidar y, cam y = -lidar z, cam z = lidar x): the frame
#: used when no calibration is given.
NOMINAL_CAM_FROM_LIDAR = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

#: Which tracks are reported: ``all`` live ones with ``time_since_update < max_age`` (AB3DMOT), or only
#: those ``updated`` this frame (the ``ab3dmot@updated`` variant).
REPORTS = ("all", "updated")
#: Ego motion, when known: ``position`` moves the predicted positions into the current frame (AB3DMOT's
#: ``ego_com``), ``state`` carries positions, velocities, headings and covariances over before the
#: prediction, ``off`` ignores it (AB3DMOT with ``ego_com: false``).
EGO_MODES = ("position", "state", "off")


@dataclass(frozen=True)
class AB3DMOTClassConfig:
    """Association and life-cycle parameters of one class.

    metric: ``giou`` (3D GIoU), ``iou`` (3D IoU) or ``dist`` (distance of the box centres, m); a matched
    pair is kept when GIoU / IoU >= threshold, or when distance <= threshold. method: ``hungarian`` or
    ``greedy``. A track is reported once it has ``min_hits`` updates (or during the first ``min_hits``
    frames) and is removed when ``max_age`` frames have passed without update.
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

    @property
    def min_affinity(self) -> float:
        """The least affinity a match keeps (affinity = similarity, or minus the distance)."""
        return -self.threshold if self.metric == "dist" else self.threshold


def _published_defaults() -> dict[str, AB3DMOTClassConfig]:
    """AB3DMOT's ``get_param`` for KITTI and PointRCNN."""
    return {
        "Car": AB3DMOTClassConfig("giou", -0.2, "hungarian", 3, 2),
        "Pedestrian": AB3DMOTClassConfig("giou", -0.4, "greedy", 1, 4),
        "Cyclist": AB3DMOTClassConfig("dist", 2.0, "hungarian", 3, 4),
    }


@dataclass(frozen=True)
class AB3DMOTConfig:
    """Per-class parameters (the published KITTI / PointRCNN ones), the detection score threshold (None:
    keep every detection, as AB3DMOT's ``score_threshold: -10000`` does), the report rule and the ego
    motion mode."""

    classes: dict[str, AB3DMOTClassConfig] = field(default_factory=_published_defaults)
    min_score: float | None = None
    report: str = "all"
    ego: str = "position"

    def __post_init__(self) -> None:
        if self.report not in REPORTS:
            raise ValueError(f"unknown report rule {self.report!r} ({', '.join(REPORTS)})")
        if self.ego not in EGO_MODES:
            raise ValueError(f"unknown ego motion mode {self.ego!r} ({', '.join(EGO_MODES)})")


def within_range(theta: NDArray[np.floating]) -> NDArray[np.float64]:
    """AB3DMOT's ``within_range``: one turn off when at or above pi, one turn on when below -pi."""
    t = np.asarray(theta, dtype=np.float64)
    t = np.where(t >= np.pi, t - 2 * np.pi, t)
    return np.where(t < -np.pi, t + 2 * np.pi, t)


def orientation_correction(
    theta_pre: NDArray[np.floating], theta_obs: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """AB3DMOT's ``orientation_correction`` of predicted and observed headings (T,): both brought into
    range; the prediction turned by pi when the two differ by more than 90 and less than 270 deg; then,
    where they still differ by 270 deg or more, the prediction moved a full turn towards the observation,
    so ``obs - pre`` is the acute difference (the prediction may leave [-pi, pi) for the update)."""
    pre, obs = within_range(theta_pre), within_range(theta_obs)
    d = np.abs(obs - pre)
    pre = np.where((d > np.pi / 2) & (d < 1.5 * np.pi), within_range(pre + np.pi), pre)
    d = np.abs(obs - pre)
    pre = np.where(d >= 1.5 * np.pi, np.where(obs > 0, pre + 2 * np.pi, pre - 2 * np.pi), pre)
    return pre, obs


def kalman_predict(x: NDArray[np.float64], p: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Constant-velocity prediction of states (T, 10) and covariances (T, 10, 10); heading in range."""
    x = x @ _F.T
    x[:, 3] = within_range(x[:, 3])
    return x, _F @ p @ _F.T + _Q


def kalman_update(
    x: NDArray[np.float64], p: NDArray[np.float64], z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Update of states (T, 10) / covariances (T, 10, 10) by measurements (T, 7) ``x y z ry l w h``:
    orientation correction, filterpy's update (Joseph form, R = I), heading back in range."""
    x = x.copy()
    z = np.asarray(z, dtype=np.float64).copy()
    x[:, 3], z[:, 3] = orientation_correction(x[:, 3], z[:, 3])
    y = z - x[:, :MEAS_DIM]
    s = p[:, :MEAS_DIM, :MEAS_DIM] + np.eye(MEAS_DIM)
    k = np.swapaxes(np.linalg.solve(s, p[:, :MEAS_DIM, :]), 1, 2)  # (T, 10, 7); S and P symmetric
    x = x + np.einsum("tij,tj->ti", k, y)
    x[:, 3] = within_range(x[:, 3])
    ikh = _EYE - np.concatenate([k, np.zeros((len(k), STATE_DIM, STATE_DIM - MEAS_DIM))], axis=2)
    p = ikh @ p @ np.swapaxes(ikh, 1, 2) + k @ np.swapaxes(k, 1, 2)
    return x, p


def camera_motion(cam_from_lidar: NDArray[np.float64], lidar_t_SE3_lidar_tm1: SE3) -> NDArray[np.float64]:
    """The ego motion as a camera-frame matrix (4, 4): ``cam_from_lidar @ lidar_t_SE3_lidar_tm1 @
    inv(cam_from_lidar)``."""
    c = np.asarray(cam_from_lidar, dtype=np.float64)
    return c @ lidar_t_SE3_lidar_tm1.as_matrix() @ np.linalg.inv(c)


def compensate_positions(x: NDArray[np.float64], motion: NDArray[np.float64]) -> NDArray[np.float64]:
    """AB3DMOT's ``ego_motion_compensation``: positions of states (T, 10) moved by the camera-frame motion
    (4, 4); velocities, headings and covariances stay as they are."""
    x = x.copy()
    x[:, 0:3] = x[:, 0:3] @ motion[:3, :3].T + motion[:3, 3]
    return x


def compensate_states(
    x: NDArray[np.float64], p: NDArray[np.float64], motion: NDArray[np.float64], yaw: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """States (T, 10) and covariances of frame t-1 expressed in frame t: positions and velocities moved by
    the camera-frame motion (4, 4), ``ry`` turned by minus the ego yaw (rad, about lidar +z)."""
    a = np.eye(STATE_DIM)
    a[0:3, 0:3] = motion[:3, :3]
    a[7:10, 7:10] = motion[:3, :3]
    x = x @ a.T
    x[:, 0:3] += motion[:3, 3]
    x[:, 3] = within_range(x[:, 3] - yaw)
    return x, a @ p @ a.T


def association_boxes(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Camera measurements (M, 7) ``x y z ry l w h`` (bottom centre) as ``(x, y, z, l, w, h, yaw)`` boxes
    (M, 7) in the axes (cam z, -cam x, -cam y): the footprint lies in the camera's x-z plane and the height
    runs along camera y, which is where AB3DMOT's IoU / GIoU measure them."""
    return np.column_stack(
        [z[:, 2], -z[:, 0], z[:, 6] * 0.5 - z[:, 1], z[:, 4], z[:, 5], z[:, 6], -(z[:, 3] + np.pi / 2)]
    )


def affinity(metric: str, det_z: NDArray[np.float64], trk_z: NDArray[np.float64]) -> NDArray[np.float32]:
    """AB3DMOT's affinity matrix (D, T), float32 as it stores it: 3D GIoU / IoU of the boxes, or minus the
    distance of their centres (the mean of the 8 corners, ``(x, y - h/2, z)``)."""
    if metric == "dist":
        cd = det_z[:, :3] - np.column_stack([np.zeros(len(det_z)), det_z[:, 6] * 0.5, np.zeros(len(det_z))])
        ct = trk_z[:, :3] - np.column_stack([np.zeros(len(trk_z)), trk_z[:, 6] * 0.5, np.zeros(len(trk_z))])
        return (-np.linalg.norm(cd[:, None, :] - ct[None, :, :], axis=-1)).astype(np.float32)
    sim = giou_3d if metric == "giou" else iou_3d
    return sim(association_boxes(det_z), association_boxes(trk_z)).astype(np.float32)


def ab3dmot_match(
    aff: NDArray[np.float32], min_affinity: float, method: str
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """AB3DMOT's ``data_association`` on an affinity matrix (D, T) (detections are rows).

    ``hungarian``: scipy's linear_sum_assignment maximising the total affinity over all pairs; ``greedy``:
    pairs in order of decreasing affinity (ties: lower detection, then lower track), each taken while both
    are free. Then matches with affinity below ``min_affinity`` are undone. Returns the kept matches (K, 2)
    as (detection, track) and the unmatched detections in AB3DMOT's order (those never assigned, ascending,
    then the undone ones in match order), which is the order new tracks are born in.
    """
    n_d, n_t = aff.shape
    if method == "hungarian":
        rows, cols = linear_sum_assignment(-aff)
        pairs = np.stack([rows, cols], axis=1).astype(np.intp)
    else:
        order = np.argsort(-aff.reshape(-1), kind="stable")
        used_d = np.zeros(n_d, dtype=bool)
        used_t = np.zeros(n_t, dtype=bool)
        chosen = []
        for k in order:
            d, t = divmod(int(k), n_t)
            if not used_d[d] and not used_t[t]:
                used_d[d] = used_t[t] = True
                chosen.append((d, t))
                if len(chosen) == min(n_d, n_t):
                    break
        pairs = np.array(chosen, dtype=np.intp).reshape(-1, 2)
    ok = aff[pairs[:, 0], pairs[:, 1]].astype(np.float64) >= min_affinity
    assigned = np.zeros(n_d, dtype=bool)
    assigned[pairs[:, 0]] = True
    unmatched = np.concatenate([np.nonzero(~assigned)[0], pairs[~ok, 0]]).astype(np.intp)
    return pairs[ok], unmatched


@dataclass
class _Tracks:
    """The live tracks, in AB3DMOT's list order per class: states (T, 10) and covariances (T, 10, 10)
    (camera frame), ids, class index into the config's classes, update counts, frames since the last
    update, and what AB3DMOT's ``info`` keeps of the last matched detection: score, image box (T, 4)
    (NaN when the detection had none) and alpha."""

    x: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM)))
    p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, STATE_DIM, STATE_DIM)))
    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    cls: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    hits: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    since_update: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    scores: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    boxes_2d: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4)))
    alpha: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    _FIELDS = ("x", "p", "ids", "cls", "hits", "since_update", "scores", "boxes_2d", "alpha")

    def keep(self, mask: NDArray[np.bool_]) -> None:
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[mask])

    def add(self, z: NDArray[np.float64], ids: NDArray[np.int64], cls: NDArray[np.int64], info: dict) -> None:
        """New tracks from measurements (B, 7), at rest, with the initial covariance; ``info`` holds the
        detections' ``scores``, ``boxes_2d`` and ``alpha``."""
        n = len(z)
        nx = np.zeros((n, STATE_DIM))
        nx[:, :MEAS_DIM] = z
        new = {
            "x": nx,
            "p": np.broadcast_to(_P0, (n, STATE_DIM, STATE_DIM)),
            "ids": ids,
            "cls": cls,
            "hits": np.ones(n, dtype=np.int64),
            "since_update": np.zeros(n, dtype=np.int64),
            **info,
        }
        for name in self._FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name), new[name]]))


class AB3DMOT:
    """Online AB3DMOT: call :meth:`step` once per frame, in order, from the sequence's first frame.

    ``cam_from_lidar`` (4, 4): the sequence's ``R_rect @ Tr_velo_to_cam`` (default: the nominal KITTI
    axes, :data:`NOMINAL_CAM_FROM_LIDAR`).
    """

    name = "ab3dmot"

    def __init__(
        self, config: AB3DMOTConfig | None = None, cam_from_lidar: NDArray[np.float64] | None = None
    ) -> None:
        self.config = config or AB3DMOTConfig()
        self.cam_from_lidar = np.asarray(
            NOMINAL_CAM_FROM_LIDAR if cam_from_lidar is None else cam_from_lidar, dtype=np.float64
        )
        self._names = np.array(list(self.config.classes), dtype=np.str_)
        self._cfgs = list(self.config.classes.values())
        self._min_hits = np.array([c.min_hits for c in self._cfgs], dtype=np.int64)
        self._max_age = np.array([c.max_age for c in self._cfgs], dtype=np.int64)
        self._ids = IdCounter(1)  # AB3DMOT's ids start at 1 (MOT benchmarks want positive ids)
        self.tracks = _Tracks()
        self._frames = 0

    def measurements(self, boxes: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lidar boxes (M, 7) -> camera measurements (M, 7) ``x y z ry l w h`` (bottom centre)."""
        loc, hwl, ry = lidar_to_camera_boxes(np.asarray(boxes, dtype=np.float64), self.cam_from_lidar)
        return np.column_stack([loc, ry, hwl[:, 2], hwl[:, 1], hwl[:, 0]])

    def lidar_boxes(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """States or measurements (T, >= 7) -> lidar boxes (T, 7)."""
        return camera_to_lidar_boxes(x[:, 0:3], x[:, [6, 5, 4]], x[:, 3], self.cam_from_lidar)

    def velocities(self) -> NDArray[np.float64]:
        """Velocities (T, 3) of the live tracks in the lidar frame (m per frame)."""
        return self.tracks.x[:, 7:10] @ np.linalg.inv(self.cam_from_lidar[:3, :3]).T

    def step(self, frame: FrameInput) -> TrackOutput:
        """Advance by one frame (AB3DMOT's ``track``); returns the tracks reported at this frame."""
        cfg = self.config
        self._frames += 1
        dets = frame.detections
        det_cls = _class_index(self._names, dets.classes)
        keep = det_cls >= 0
        if cfg.min_score is not None:
            keep &= dets.scores >= cfg.min_score
        dets, det_cls = dets.select(keep), det_cls[keep]
        z = self.measurements(dets.boxes)
        trk = self.tracks
        ego = frame.lidar_t_SE3_lidar_tm1 if cfg.ego != "off" else None
        motion = camera_motion(self.cam_from_lidar, ego) if ego is not None else None
        if len(trk.ids):
            if motion is not None and cfg.ego == "state":
                trk.x, trk.p = compensate_states(trk.x, trk.p, motion, ego.yaw)
            trk.x, trk.p = kalman_predict(trk.x, trk.p)
            trk.since_update += 1
            if motion is not None and cfg.ego == "position":
                trk.x = compensate_positions(trk.x, motion)
        ti, di, born = self._associate(z, det_cls)
        if len(ti):
            trk.x[ti], trk.p[ti] = kalman_update(trk.x[ti], trk.p[ti], z[di])
            trk.hits[ti] += 1
            trk.since_update[ti] = 0
        info = {
            "scores": dets.scores,
            "boxes_2d": np.full((len(dets), 4), np.nan) if dets.boxes_2d is None else dets.boxes_2d,
            "alpha": np.full(len(dets), np.nan) if dets.alpha is None else dets.alpha,
        }
        for name, values in info.items():
            getattr(trk, name)[ti] = values[di]
        if len(born):
            trk.add(z[born], self._ids.take(len(born)), det_cls[born], {k: v[born] for k, v in info.items()})
        alive = trk.since_update < self._max_age[trk.cls]
        report = alive & ((trk.hits >= self._min_hits[trk.cls]) | (self._frames <= self._min_hits[trk.cls]))
        if cfg.report == "updated":
            report &= trk.since_update == 0
        # AB3DMOT writes class by class, each tracker's list from the newest track to the oldest.
        order = np.concatenate(
            [np.nonzero(report & (trk.cls == k))[0][::-1] for k in range(len(self._cfgs))]
        ).astype(np.intp)
        out = TrackOutput(
            self.lidar_boxes(trk.x[order]),
            trk.ids[order],
            self._names[trk.cls[order]],
            trk.scores[order],
            trk.boxes_2d[order],
            trk.alpha[order],
        )
        trk.keep(alive)
        return out

    def _associate(
        self, z: NDArray[np.float64], det_cls: NDArray[np.int64]
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """Class by class: matched (track indices, detection indices) and the detections that start new
        tracks, in birth order."""
        trk = self.tracks
        tis, dis, born = [], [], []
        for k, cfg in enumerate(self._cfgs):
            rows = np.nonzero(trk.cls == k)[0]
            cols = np.nonzero(det_cls == k)[0]
            if len(rows) == 0 or len(cols) == 0:
                born.append(cols)
                continue
            pairs, unmatched = ab3dmot_match(
                affinity(cfg.metric, z[cols], trk.x[rows, :MEAS_DIM]), cfg.min_affinity, cfg.method
            )
            dis.append(cols[pairs[:, 0]])
            tis.append(rows[pairs[:, 1]])
            born.append(cols[unmatched])
        empty = np.zeros(0, dtype=np.intp)
        return (
            np.concatenate(tis) if tis else empty,
            np.concatenate(dis) if dis else empty,
            np.concatenate(born).astype(np.intp) if born else empty,
        )


def _class_index(names: NDArray[np.str_], classes: NDArray[np.str_]) -> NDArray[np.int64]:
    """Index (M,) of each class name in ``names``, -1 for classes not tracked."""
    out = np.full(len(classes), -1, dtype=np.int64)
    for k, name in enumerate(names):
        out[classes == name] = k
    return out
