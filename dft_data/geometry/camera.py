"""Camera <-> lidar boxes, alpha, and the projection of 3D boxes to clipped 2D image boxes.

KITTI camera labels give ``h w l``, the bottom centre ``x y z`` in the rectified camera frame and ``ry``
about camera +y. Per the SPEC: ``centre = inv(cam_from_lidar) @ (x, y - h/2, z)`` and
``yaw = -(ry + pi/2)``; the inverse is exact, so labels round-trip.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_data.geometry.boxes import as_boxes, box_corners
from dft_data.geometry.se3 import wrap_angle

KITTI_IMAGE_SIZE = (1242, 375)  # width, height in pixels


def _apply(m: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p @ m[:3, :3].T + m[:3, 3]


def camera_to_lidar_boxes(
    location: NDArray[np.floating],
    dimensions_hwl: NDArray[np.floating],
    ry: NDArray[np.floating],
    cam_from_lidar: NDArray[np.floating],
) -> NDArray[np.float64]:
    """Lidar boxes (N, 7) from camera labels: location (N, 3) bottom centre, dimensions (N, 3) as h w l,
    ry (N,); ``cam_from_lidar`` (4, 4) is ``R_rect @ Tr_velo_to_cam``."""
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    hwl = np.asarray(dimensions_hwl, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(ry, dtype=np.float64).reshape(-1)
    centre_cam = loc.copy()
    centre_cam[:, 1] -= hwl[:, 0] * 0.5
    lidar_from_cam = np.linalg.inv(np.asarray(cam_from_lidar, dtype=np.float64))
    centre = _apply(lidar_from_cam, centre_cam)
    yaw = wrap_angle(-(ry + np.pi / 2))
    return np.column_stack([centre, hwl[:, 2], hwl[:, 1], hwl[:, 0], yaw])


def lidar_to_camera_boxes(
    boxes: NDArray[np.floating], cam_from_lidar: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Inverse of :func:`camera_to_lidar_boxes`: (location (N, 3), dimensions h w l (N, 3), ry (N,))."""
    b = as_boxes(boxes) if len(boxes) else np.zeros((0, 7))
    centre_cam = _apply(np.asarray(cam_from_lidar, dtype=np.float64), b[:, :3])
    loc = centre_cam.copy()
    loc[:, 1] += b[:, 5] * 0.5
    hwl = b[:, [5, 4, 3]]
    ry = wrap_angle(-b[:, 6] - np.pi / 2)
    return loc, hwl, ry


def alpha_from_ry(ry: NDArray[np.floating], location: NDArray[np.floating]) -> NDArray[np.float64]:
    """Observation angle ``alpha = ry - atan2(x, z)`` of camera-frame locations (N, 3), in (-pi, pi]."""
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    return wrap_angle(np.asarray(ry, dtype=np.float64) - np.arctan2(loc[:, 0], loc[:, 2]))


# The 12 edges of a box as corner index pairs (corner order of box_corners).
_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)


def project_boxes(
    boxes: NDArray[np.floating],
    cam_from_lidar: NDArray[np.floating],
    P2: NDArray[np.floating],
    image_size: tuple[int, int] = KITTI_IMAGE_SIZE,
    near: float = 0.1,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """2D image boxes of lidar boxes (N, 7).

    Each box's 8 corners go to the camera frame; edges crossing the near plane ``z = near`` are cut
    there, so a box partly behind the camera projects only its visible part. Returns
    ``(xyxy (N, 4) clipped to the image, truncation (N,) = 1 - clipped area / unclipped area,
    visible (N,) bool)``; an invisible box (behind the camera or off the image) has xyxy zeros and
    truncation 1.
    """
    b = as_boxes(boxes) if len(boxes) else np.zeros((0, 7))
    n = len(b)
    w, h = image_size
    P2 = np.asarray(P2, dtype=np.float64)
    cam = _apply(np.asarray(cam_from_lidar, dtype=np.float64), box_corners(b).reshape(-1, 3)).reshape(n, 8, 3)
    a = cam[:, _EDGES[:, 0]]  # (N, 12, 3)
    c = cam[:, _EDGES[:, 1]]
    za, zc = a[..., 2], c[..., 2]
    crosses = (za - near) * (zc - near) < 0
    t = np.where(crosses, (near - za) / np.where(crosses, zc - za, 1.0), 0.0)
    cut = a + t[..., None] * (c - a)
    pts = np.concatenate([cam, cut], axis=1)  # (N, 20, 3)
    ok = np.concatenate([cam[..., 2] >= near, crosses], axis=1)
    uvw = pts @ P2[:, :3].T + P2[:, 3]
    z = np.where(ok, uvw[..., 2], 1.0)
    u = np.where(ok, uvw[..., 0] / z, np.nan)
    v = np.where(ok, uvw[..., 1] / z, np.nan)
    any_ok = ok.any(axis=1)
    with np.errstate(invalid="ignore"):
        raw = np.column_stack(
            [np.nanmin(u, 1, initial=np.inf), np.nanmin(v, 1, initial=np.inf),
             np.nanmax(u, 1, initial=-np.inf), np.nanmax(v, 1, initial=-np.inf)]
        ) if n else np.zeros((0, 4))
    clipped = raw.copy()
    clipped[:, [0, 2]] = np.clip(raw[:, [0, 2]], 0.0, w - 1.0)
    clipped[:, [1, 3]] = np.clip(raw[:, [1, 3]], 0.0, h - 1.0)
    raw_area = np.maximum(raw[:, 2] - raw[:, 0], 0) * np.maximum(raw[:, 3] - raw[:, 1], 0)
    clip_area = np.maximum(clipped[:, 2] - clipped[:, 0], 0) * np.maximum(clipped[:, 3] - clipped[:, 1], 0)
    visible = any_ok & (clip_area > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        trunc = np.where(visible & (raw_area > 0), 1.0 - clip_area / raw_area, 1.0)
    clipped[~visible] = 0.0
    return clipped, np.clip(trunc, 0.0, 1.0), visible
