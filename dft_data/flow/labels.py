"""Scene-flow labels of one frame pair from tracklets: pure functions on arrays.

For each point ``p`` of frame t-1 (lidar coordinates of t-1), ``p + flow`` is that surface point's
position at frame t in frame t's lidar coordinates (ego motion included):

- in the box of a track that has a box at t as well:
  ``transformation``: ``p~ = lidar_t_SE3_box_t @ inv(lidar_tm1_SE3_box_tm1) @ p`` (the paper's label);
  ``translation``: ``p~ = p + (c_t - c_tm1)`` (PointTrackNet's label); ``valid`` True;
- in the box of a track without a box at t: ``valid`` False (the object left or the track ended);
- in a box of an excluded class (``exclude_boxes_tm1``): ``valid`` False, ``track_id`` -1;
- with ``ground_clearance`` > 0, in the bottom slab of a box: ``valid`` False (mostly ground points);
- anywhere else (background): ``p~ = lidar_t_SE3_lidar_tm1 @ p``, ``valid`` True when the ego motion
  is known, else flow 0 and ``valid`` False.

Membership uses ``box_margin`` by the project's margin rule (:func:`dft_data.geometry.grow_boxes`: length
and width grow, the height does not). A point inside several boxes belongs to the box it is deepest in,
the rule of :func:`dft_data.geometry.points_in_boxes` (smallest ``max(|lx|/hl, |ly|/hw, |lz|/hh)`` with
the grown half extents, ties to the lower box index).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.flow.constants import DEFAULT_BOX_MARGIN, METHODS
from dft_data.geometry import SE3, as_boxes, box_motions, kernel_points, points_in_boxes

Method = Literal["transformation", "translation"]


@dataclass(frozen=True)
class FlowLabels:
    """Flow labels of the N points of frame t-1.

    flow: (N, 3) float32, frame t lidar coordinates minus frame t-1 lidar coordinates (m);
    valid: (N,) bool; track_id: (N,) int32, the track of the box holding the point, -1 background.
    """

    flow: NDArray[np.float32]
    valid: NDArray[np.bool_]
    track_id: NDArray[np.int32]

    def __post_init__(self) -> None:
        n = self.flow.shape[0]
        if self.flow.shape != (n, 3) or self.valid.shape != (n,) or self.track_id.shape != (n,):
            raise ValueError(
                f"FlowLabels shapes disagree: flow {self.flow.shape}, valid {self.valid.shape}, "
                f"track_id {self.track_id.shape}"
            )


def _as_ids(ids: NDArray[np.integer], n: int, what: str) -> NDArray[np.int64]:
    a = np.asarray(ids, dtype=np.int64).reshape(-1)
    if a.shape[0] != n:
        raise ValueError(f"{what}: {a.shape[0]} track ids for {n} boxes")
    if np.unique(a).shape[0] != n:
        raise ValueError(f"{what}: duplicate track ids {a.tolist()}")
    return a


def _motions(
    boxes_tm1: NDArray[np.float64], boxes_t: NDArray[np.float64], method: Method
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-box point motion ``p~ = R @ p + t`` (rotations (M, 3, 3), translations (M, 3)) between matched
    boxes (M, 7) at t-1 and t: :func:`dft_data.geometry.box_motions` for ``transformation``, the identity
    rotation with the centre shift ``c_t - c_tm1`` for ``translation``."""
    if method == "transformation":
        return box_motions(boxes_tm1, boxes_t)
    return np.tile(np.eye(3), (boxes_tm1.shape[0], 1, 1)), boxes_t[:, :3] - boxes_tm1[:, :3]


def compute_flow(
    points_tm1: NDArray[np.floating],
    boxes_tm1: NDArray[np.floating],
    track_ids_tm1: NDArray[np.integer],
    boxes_t: NDArray[np.floating],
    track_ids_t: NDArray[np.integer],
    lidar_t_SE3_lidar_tm1: SE3 | None,
    method: Method = "transformation",
    box_margin: float = DEFAULT_BOX_MARGIN,
    exclude_boxes_tm1: NDArray[np.floating] | None = None,
    ground_clearance: float = 0.0,
) -> FlowLabels:
    """Scene-flow labels of frame t-1's points (see the module docstring for the rules).

    points_tm1: (N, >=3) lidar t-1 (x, y, z read); boxes_tm1: (M, 7) lidar t-1 with track ids (M,);
    boxes_t: (K, 7) lidar t with track ids (K,); lidar_t_SE3_lidar_tm1: the ego motion or None when
    unknown; box_margin (m) grows every box's length and width on each side for the point membership;
    exclude_boxes_tm1: (L, 7) boxes of classes not labelled, their points get ``valid`` False;
    ground_clearance (m): points of a box lower than this above its bottom face get ``valid`` False (they
    are mostly ground: the bottom face lies on it); 0 keeps the paper's rule.
    """
    if method not in METHODS:
        raise ValueError(f"unknown flow method {method!r}; expected one of {METHODS}")
    p = kernel_points(points_tm1)
    n = p.shape[0]
    b0 = as_boxes(boxes_tm1) if len(boxes_tm1) else np.zeros((0, 7))
    b1 = as_boxes(boxes_t) if len(boxes_t) else np.zeros((0, 7))
    ids0 = _as_ids(track_ids_tm1, b0.shape[0], "boxes at t-1")
    ids1 = _as_ids(track_ids_t, b1.shape[0], "boxes at t")
    m = b0.shape[0]

    # Motion table: rows 0..M-1 the boxes of t-1, row M the background (ego motion or identity).
    rot = np.tile(np.eye(3), (m + 1, 1, 1))
    trans = np.zeros((m + 1, 3))
    box_valid = np.zeros(m + 1, dtype=bool)
    row_of_id = {int(k): j for j, k in enumerate(ids1)}
    matched = np.array([int(k) in row_of_id for k in ids0], dtype=bool)
    if matched.any():
        rows_t = np.array([row_of_id[int(k)] for k in ids0[matched]], dtype=np.int64)
        r, t = _motions(b0[matched], b1[rows_t], method)
        rot[:m][matched] = r
        trans[:m][matched] = t
        box_valid[:m] = matched
    if lidar_t_SE3_lidar_tm1 is not None:
        rot[m] = lidar_t_SE3_lidar_tm1.rotation
        trans[m] = lidar_t_SE3_lidar_tm1.translation
        box_valid[m] = True

    idx = points_in_boxes(p, b0, box_margin) if m else np.full(n, -1, dtype=np.int32)
    excluded = np.zeros(n, dtype=bool)
    if ground_clearance > 0.0 and m:
        j = np.maximum(idx, 0)
        excluded = (idx >= 0) & (p[:, 2] - (b0[j, 2] - b0[j, 5] / 2) < ground_clearance)
    if exclude_boxes_tm1 is not None and len(exclude_boxes_tm1):
        excluded |= (idx < 0) & (points_in_boxes(p, exclude_boxes_tm1, box_margin) >= 0)
    flow, valid, track_id = label_points(p, idx, rot, trans, box_valid, ids0, excluded)
    return FlowLabels(flow=flow, valid=valid, track_id=track_id)


@numba.njit(cache=True, nogil=True)
def _label_points_kernel(
    p: NDArray[np.floating], idx: NDArray[np.int32], rot: NDArray[np.float64], trans: NDArray[np.float64],
    row_valid: NDArray[np.bool_], ids: NDArray[np.int64], excluded: NDArray[np.bool_],
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int32]]:
    n = p.shape[0]
    background = rot.shape[0] - 1
    flow = np.zeros((n, 3), dtype=np.float32)
    valid = np.zeros(n, dtype=np.bool_)
    track = np.full(n, -1, dtype=np.int32)
    for i in range(n):
        r = idx[i] if idx[i] >= 0 else background
        if idx[i] >= 0:
            track[i] = ids[idx[i]]
        if not row_valid[r] or excluded[i]:
            continue
        valid[i] = True
        for a in range(3):
            v = rot[r, a, 0] * p[i, 0] + rot[r, a, 1] * p[i, 1] + rot[r, a, 2] * p[i, 2] + trans[r, a]
            flow[i, a] = v - p[i, a]
    return flow, valid, track


def label_points(
    points: NDArray[np.floating], idx: NDArray[np.integer], rot: NDArray[np.float64],
    trans: NDArray[np.float64], row_valid: NDArray[np.bool_], ids: NDArray[np.integer],
    excluded: NDArray[np.bool_],
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int32]]:
    """Flow (N, 3) float32, valid (N,) and track id (N,) int32 of points (N, >=3) from their box index.

    points: x y z read, as :func:`dft_data.geometry.kernel_points` gives them; idx: (N,) box of each point,
    -1 background; rot (M+1, 3, 3) / trans (M+1, 3): ``p~ = R p + t`` per box, the last row the
    background's; row_valid: (M+1,) whether that motion is known; ids: (M,) track ids; excluded: (N,)
    points forced invalid. Flow is ``p~ - p``, 0 where invalid. One numba pass (a BLAS (N, 3) x (3, 3)
    product is slow and threads badly);
    :func:`label_points_reference` is the numpy version.
    """
    return _label_points_kernel(
        kernel_points(points), np.ascontiguousarray(idx, dtype=np.int32),
        np.ascontiguousarray(rot, dtype=np.float64), np.ascontiguousarray(trans, dtype=np.float64),
        np.ascontiguousarray(row_valid, dtype=np.bool_), np.ascontiguousarray(ids, dtype=np.int64),
        np.ascontiguousarray(excluded, dtype=np.bool_),
    )


def label_points_reference(
    points: NDArray[np.floating], idx: NDArray[np.integer], rot: NDArray[np.float64],
    trans: NDArray[np.float64], row_valid: NDArray[np.bool_], ids: NDArray[np.integer],
    excluded: NDArray[np.bool_],
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int32]]:
    """Numpy reference of :func:`label_points`."""
    p = np.asarray(points, dtype=np.float64)
    row = np.where(idx >= 0, idx, len(rot) - 1)
    valid = row_valid[row] & ~excluded
    moved = np.einsum("nij,nj->ni", rot[row], p) + trans[row]
    flow = np.where(valid[:, None], moved - p, 0.0).astype(np.float32)
    ids = np.asarray(ids, dtype=np.int64)
    track = np.where(idx >= 0, ids[np.maximum(idx, 0)] if len(ids) else -1, -1).astype(np.int32)
    return flow, valid, track
