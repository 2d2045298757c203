"""3D boxes in the lidar frame: ``(x, y, z, l, w, h, yaw)``, gravity centre, length along the heading,
yaw about +z with yaw 0 = +x. Arrays of boxes are (M, 7) float64."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.geometry.se3 import SE3, rot_z, wrap_angle

BOX_DIM = 7

# Corner order: bottom face counter-clockwise seen from above starting at front-left, then the top face.
_CORNER_SIGNS = np.array(
    [
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, 1],
        [-1, 1, 1],
        [-1, -1, 1],
        [1, -1, 1],
    ],
    dtype=np.float64,
)


def as_boxes(boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """Validate and return boxes as a (M, 7) float64 array."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim == 1 and b.shape[0] == BOX_DIM:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != BOX_DIM:
        raise ValueError(f"boxes must be (M, 7), got {b.shape}")
    return b


def kernel_points(points: NDArray[np.floating]) -> NDArray[np.floating]:
    """Points (N, >=3) as the numba kernels read them (x, y, z only): a C-contiguous float32 or float64
    array as it is (a float32 scan is not copied; each value widens exactly to float64 in the kernels),
    anything else as a float64 copy of x, y, z. Other shapes raise ValueError."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got {p.shape}")
    if p.dtype not in (np.float32, np.float64) or not p.flags.c_contiguous:
        p = np.ascontiguousarray(p[:, :3], dtype=np.float64)
    return p


def grow_boxes(boxes: NDArray[np.floating], margin: float) -> NDArray[np.float64]:
    """Boxes (M, 7) with length and width grown by ``margin`` (m) on each side, height unchanged.

    This is the project's one box-margin rule: every ``margin`` of a box (``points_in_boxes(margin=)``, the
    flow labels' and hard sets' ``box_margin``) grows length and width only, never the height (the bottom
    face lies on the ground, so growing the height takes ground points). The label default is
    :data:`dft_data.flow.constants.DEFAULT_BOX_MARGIN`; geometry functions default to 0 (the exact box)."""
    b = as_boxes(boxes).copy() if len(boxes) else np.zeros((0, 7))
    b[:, 3:5] += 2.0 * margin
    return b


def box_corners(boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """Corners (M, 8, 3) of boxes (M, 7); the first four are the bottom face, counter-clockwise."""
    b = as_boxes(boxes)
    half = b[:, None, 3:6] * 0.5 * _CORNER_SIGNS[None]
    r = rot_z(b[:, 6])  # (M, 3, 3)
    return np.einsum("mij,mkj->mki", r, half) + b[:, None, :3]


def bev_corners(boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """BEV footprints (M, 4, 2), counter-clockwise."""
    return box_corners(boxes)[:, :4, :2]


def box_poses(boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """``lidar_from_box`` matrices (M, 4, 4) of boxes (M, 7)."""
    b = as_boxes(boxes)
    m = np.tile(np.eye(4), (b.shape[0], 1, 1))
    m[:, :3, :3] = rot_z(b[:, 6])
    m[:, :3, 3] = b[:, :3]
    return m


def box_pose(box: NDArray[np.floating]) -> SE3:
    """``lidar_from_box`` (4, 4) of one box (7,)."""
    b = as_boxes(box)[0]
    return SE3.from_yaw(b[6], b[:3])


def transform_boxes(dst_SE3_src: SE3, boxes: NDArray[np.floating]) -> NDArray[np.float64]:
    """Boxes (M, 7) of frame src expressed in frame dst; yaw takes the rotation's heading
    (exact when dst_SE3_src rotates about z only)."""
    b = as_boxes(boxes).copy()
    b[:, :3] = dst_SE3_src.transform_from(b[:, :3])
    b[:, 6] = wrap_angle(b[:, 6] + dst_SE3_src.yaw)
    return b


def box_motion(box_tm1: NDArray[np.floating], box_t: NDArray[np.floating]) -> SE3:
    """The rigid motion of a box between frames: ``lidar_t_SE3_box_t @ inv(lidar_tm1_SE3_box_tm1)``.

    Applied to a point of the box at t-1 (frame t-1 coordinates) it gives the point's position at t
    in frame t coordinates: ``Rz(yaw_t - yaw_tm1) (p - c_tm1) + c_t``.
    """
    return box_pose(box_t) @ box_pose(box_tm1).inverse()


def box_motions(
    boxes_tm1: NDArray[np.floating], boxes_t: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`box_motion` of M matched boxes (M, 7) at once, as rotations (M, 3, 3) and translations (M, 3):
    ``p~ = R @ p + t`` with ``[R | t] = lidar_t_SE3_box_t @ inv(lidar_tm1_SE3_box_tm1)``."""
    b0 = as_boxes(boxes_tm1) if len(boxes_tm1) else np.zeros((0, 7))
    b1 = as_boxes(boxes_t) if len(boxes_t) else np.zeros((0, 7))
    if b0.shape != b1.shape:
        raise ValueError(f"box_motions needs matched boxes, got {b0.shape} and {b1.shape}")
    pose0, pose1 = box_poses(b0), box_poses(b1)
    # inv(pose0) = [R0^T | -R0^T c0], so the motion is [R1 R0^T | c1 - R1 R0^T c0].
    rot = np.einsum("mij,mkj->mik", pose1[:, :3, :3], pose0[:, :3, :3])
    trans = pose1[:, :3, 3] - np.einsum("mij,mj->mi", rot, pose0[:, :3, 3])
    return rot, trans


def points_to_box_local(points: NDArray[np.floating], box: NDArray[np.floating]) -> NDArray[np.float64]:
    """Points (N, 3) of the lidar frame in the coordinates of one box (7,): ``box_SE3_lidar``."""
    return box_pose(box).inverse().transform_from(points)


@numba.njit(cache=True, nogil=True)
def _points_in_boxes_kernel(
    pts: NDArray[np.float64], boxes: NDArray[np.float64], margin: float
) -> NDArray[np.int32]:
    n = pts.shape[0]
    m = boxes.shape[0]
    # per box: centre, half extents, cos, sin, and the BEV bounding square's half side
    prm = np.empty((m, 9))
    for j in range(m):
        hl = boxes[j, 3] * 0.5 + margin
        hw = boxes[j, 4] * 0.5 + margin
        prm[j, 0] = boxes[j, 0]
        prm[j, 1] = boxes[j, 1]
        prm[j, 2] = boxes[j, 2]
        prm[j, 3] = hl
        prm[j, 4] = hw
        prm[j, 5] = boxes[j, 5] * 0.5
        prm[j, 6] = np.cos(boxes[j, 6])
        prm[j, 7] = np.sin(boxes[j, 6])
        prm[j, 8] = np.sqrt(hl * hl + hw * hw)
    out = np.full(n, -1, dtype=np.int32)
    for i in range(n):
        px, py, pz = pts[i, 0], pts[i, 1], pts[i, 2]
        best = np.inf
        for j in range(m):
            dx = px - prm[j, 0]
            r = prm[j, 8]
            if dx > r or dx < -r:
                continue
            dy = py - prm[j, 1]
            if dy > r or dy < -r:
                continue
            dz = pz - prm[j, 2]
            hh = prm[j, 5]
            if dz > hh or dz < -hh:
                continue
            hl = prm[j, 3]
            lx = dx * prm[j, 6] + dy * prm[j, 7]
            if lx > hl or lx < -hl:
                continue
            hw = prm[j, 4]
            ly = -dx * prm[j, 7] + dy * prm[j, 6]
            if ly > hw or ly < -hw:
                continue
            depth = max(abs(lx) / hl, abs(ly) / hw, abs(dz) / hh)
            if depth < best:
                best = depth
                out[i] = j
    return out


def points_in_boxes(
    points: NDArray[np.floating], boxes: NDArray[np.floating], margin: float = 0.0
) -> NDArray[np.int32]:
    """Index of the box holding each point: (N,) int32, -1 for none.

    points: (N, >=3) lidar frame (only x, y, z are read); boxes: (M, 7); ``margin`` (m) grows length and
    width on each side, not the height (the rule of :func:`grow_boxes`: the same answer as
    ``points_in_boxes(points, grow_boxes(boxes, margin))``, bit for bit). Boundary rule: a point on a face
    is inside (``|local| <= half extent``, the grown one). A point inside several boxes goes to the one
    it is deepest in: the smallest ``max(|lx|/hl, |ly|/hw, |lz|/hh)``, ties to the lower box index.
    """
    pts = kernel_points(points)
    b = np.ascontiguousarray(as_boxes(boxes)) if len(boxes) else np.zeros((0, 7))
    if pts.shape[0] == 0 or b.shape[0] == 0:
        return np.full(pts.shape[0], -1, dtype=np.int32)
    return _points_in_boxes_kernel(pts, b, float(margin))


def _half_extents(boxes: NDArray[np.float64], margin: float) -> NDArray[np.float64]:
    """Half extents (M, 3) of boxes (M, 7) with ``margin`` added to length and width (:func:`grow_boxes`)."""
    half = boxes[:, 3:6] * 0.5
    half[:, :2] += margin
    return half


def points_in_boxes_mask(
    points: NDArray[np.floating], boxes: NDArray[np.floating], margin: float = 0.0
) -> NDArray[np.bool_]:
    """Membership (N, M) bool of every point in every box, by plain numpy broadcasting.

    The reference implementation of :func:`points_in_boxes` (same margin and boundary rules).
    """
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    b = as_boxes(boxes) if len(boxes) else np.zeros((0, 7))
    d = pts[:, None, :] - b[None, :, :3]  # (N, M, 3)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    half = _half_extents(b, margin)
    return (np.abs(lx) <= half[:, 0]) & (np.abs(ly) <= half[:, 1]) & (np.abs(d[..., 2]) <= half[:, 2])


def points_in_boxes_reference(
    points: NDArray[np.floating], boxes: NDArray[np.floating], margin: float = 0.0
) -> NDArray[np.int32]:
    """Numpy reference of :func:`points_in_boxes` with the same deepest-box rule."""
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    b = as_boxes(boxes) if len(boxes) else np.zeros((0, 7))
    if len(b) == 0:
        return np.full(len(pts), -1, dtype=np.int32)
    inside = points_in_boxes_mask(pts, b, margin)
    d = pts[:, None, :] - b[None, :, :3]
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    half = _half_extents(b, margin)
    depth = np.maximum.reduce(
        [np.abs(lx) / half[:, 0], np.abs(ly) / half[:, 1], np.abs(d[..., 2]) / half[:, 2]]
    )
    depth = np.where(inside, depth, np.inf)
    idx = np.argmin(depth, axis=1).astype(np.int32)
    return np.where(inside.any(axis=1), idx, -1).astype(np.int32)
