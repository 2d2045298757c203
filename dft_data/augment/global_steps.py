"""Global augmentation applied identically to both frames: flip along x, rotation about z, scaling.

Each is a pure function ``(pair, config, rng) -> pair``. Points, boxes, flow and the ego motion go
through the same linear map ``A`` of the sensor frame (a flip, a rotation or a scaling), so for a point
``p`` of frame t-1, ``A (p + flow) = A p + A flow``: the flow maps by ``A`` too. Box yaws follow
(``-yaw`` under the flip, ``+angle`` under the rotation); sizes scale with the scene.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.augment.config import RandomFlip, RandomRotation, RandomScaling
from dft_data.augment.sample import AugmentedPair
from dft_data.geometry import SE3, rot_z, wrap_angle


@numba.njit(cache=True)
def _map_xyz(src: NDArray[np.float32], a: NDArray[np.float64], out: NDArray[np.float32]) -> None:
    """``out[:, :3] = a @ src[:, :3]`` per row, computed in float64 (no BLAS threads)."""
    for i in range(src.shape[0]):
        x, y, z = float(src[i, 0]), float(src[i, 1]), float(src[i, 2])
        for r in range(3):
            out[i, r] = a[r, 0] * x + a[r, 1] * y + a[r, 2] * z


def _map_points(points: NDArray[np.float32], a: NDArray[np.float64]) -> NDArray[np.float32]:
    out = points.copy()
    _map_xyz(np.ascontiguousarray(points), np.ascontiguousarray(a), out)
    return out


def _map_boxes(
    boxes: NDArray[np.float64], a: NDArray[np.float64], yaw_sign: float, yaw_add: float, scale: float
) -> NDArray[np.float64]:
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ a.T
    out[:, 3:6] = boxes[:, 3:6] * scale
    out[:, 6] = wrap_angle(yaw_sign * boxes[:, 6] + yaw_add)
    return out


def apply_linear(
    pair: AugmentedPair,
    a: NDArray[np.float64],
    yaw_sign: float = 1.0,
    yaw_add: float = 0.0,
    scale: float = 1.0,
) -> AugmentedPair:
    """Map both frames by the linear map ``a`` (3, 3) of the sensor frame: ``a = scale * Rz(yaw_add) @
    diag(1, yaw_sign, 1)``; box yaws become ``yaw_sign * yaw + yaw_add`` and sizes ``scale`` times."""
    ego = pair.lidar_t_SE3_lidar_tm1
    if ego is not None:
        a_inv = np.linalg.inv(a)
        ego = SE3(a @ ego.rotation @ a_inv, a @ ego.translation)
    return pair.with_(
        points1=_map_points(pair.points1, a),
        points2=_map_points(pair.points2, a),
        boxes1=_map_boxes(pair.boxes1, a, yaw_sign, yaw_add, scale),
        boxes2=_map_boxes(pair.boxes2, a, yaw_sign, yaw_add, scale),
        flow=_map_points(pair.flow, a),
        lidar_t_SE3_lidar_tm1=ego,
    )


def flip_x(pair: AugmentedPair) -> AugmentedPair:
    """Mirror both frames in the x-z plane: y -> -y, yaw -> -yaw, flow y -> -y."""
    return apply_linear(pair, np.diag([1.0, -1.0, 1.0]), yaw_sign=-1.0)


def rotate_z(pair: AugmentedPair, angle: float) -> AugmentedPair:
    """Rotate both frames by ``angle`` (rad) about the sensor's z axis."""
    return apply_linear(pair, rot_z(float(angle)), yaw_add=float(angle))


def scale(pair: AugmentedPair, factor: float) -> AugmentedPair:
    """Scale both frames (points, box centres and sizes, flow) by ``factor`` about the sensor."""
    return apply_linear(pair, np.eye(3) * float(factor), scale=float(factor))


def random_flip(pair: AugmentedPair, config: RandomFlip, rng: np.random.Generator) -> AugmentedPair:
    """Flip along x with probability ``config.probability`` (one draw from ``rng`` either way)."""
    return flip_x(pair) if rng.random() < config.probability else pair


def random_rotation(pair: AugmentedPair, config: RandomRotation, rng: np.random.Generator) -> AugmentedPair:
    """Rotate about z by an angle uniform in ``config.range_deg``."""
    lo, hi = np.deg2rad(config.range_deg)
    return rotate_z(pair, rng.uniform(lo, hi))


def random_scaling(pair: AugmentedPair, config: RandomScaling, rng: np.random.Generator) -> AugmentedPair:
    """Scale by a factor uniform in ``config.range``."""
    return scale(pair, rng.uniform(*config.range))
