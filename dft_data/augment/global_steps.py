"""Global augmentation applied identically to both frames: flip along x, rotation about z, scaling.

Each is a pure function ``(pair, config, rng) -> pair``; each also draws its :class:`LinearMap` on its
own (``draw_*``), so the augmentor composes a run of global steps into one map applied once (the same
draws from the Generator in the same order). Points, boxes, flow and the ego motion go
through the same linear map ``A`` of the sensor frame (a flip, a rotation or a scaling), so for a point
``p`` of frame t-1, ``A (p + flow) = A p + A flow``: the flow maps by ``A`` too. Box yaws follow
(``-yaw`` under the flip, ``+angle`` under the rotation); sizes scale with the scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.augment.config import RandomFlip, RandomRotation, RandomScaling
from dft_data.flow.pairs import FramePair
from dft_data.geometry import SE3, rot_z, wrap_angle


@numba.njit(cache=True)
def _map_xyz(src: NDArray[np.float32], a: NDArray[np.float64]) -> NDArray[np.float32]:
    """Rows (N, C >= 3) with x y z replaced by ``a @ (x, y, z)`` (float64 arithmetic), other columns kept."""
    n, c = src.shape
    out = np.empty_like(src)
    a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    for i in range(n):
        x, y, z = np.float64(src[i, 0]), np.float64(src[i, 1]), np.float64(src[i, 2])
        out[i, 0] = a00 * x + a01 * y + a02 * z
        out[i, 1] = a10 * x + a11 * y + a12 * z
        out[i, 2] = a20 * x + a21 * y + a22 * z
        if c == 4:  # a scan's x y z intensity: no inner loop, so the compiler vectorises this case
            out[i, 3] = src[i, 3]
        else:
            for j in range(3, c):
                out[i, j] = src[i, j]
    return out


def _map_points(points: NDArray[np.float32], a: NDArray[np.float64]) -> NDArray[np.float32]:
    return _map_xyz(np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(a, dtype=np.float64))


def _map_boxes(
    boxes: NDArray[np.float64], a: NDArray[np.float64], yaw_sign: float, yaw_add: float, scale: float
) -> NDArray[np.float64]:
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ a.T
    out[:, 3:6] = boxes[:, 3:6] * scale
    out[:, 6] = wrap_angle(yaw_sign * boxes[:, 6] + yaw_add)
    return out


@dataclass(frozen=True)
class LinearMap:
    """A linear map of the sensor frame and what it does to box yaws and sizes: points map by ``a``
    (3, 3) = ``scale * Rz(yaw_add) @ diag(1, yaw_sign, 1)``, yaws to ``yaw_sign * yaw + yaw_add``,
    sizes by ``scale``."""

    a: NDArray[np.float64]
    yaw_sign: float = 1.0
    yaw_add: float = 0.0
    scale: float = 1.0

    @staticmethod
    def identity() -> LinearMap:
        return LinearMap(np.eye(3))

    def then(self, other: LinearMap) -> LinearMap:
        """This map followed by ``other``."""
        return LinearMap(
            other.a @ self.a,
            self.yaw_sign * other.yaw_sign,
            other.yaw_sign * self.yaw_add + other.yaw_add,
            self.scale * other.scale,
        )


def flip_map() -> LinearMap:
    """Mirror in the x-z plane: y -> -y, yaw -> -yaw."""
    return LinearMap(np.diag([1.0, -1.0, 1.0]), yaw_sign=-1.0)


def rotation_map(angle: float) -> LinearMap:
    """Rotation by ``angle`` (rad) about the sensor's z axis."""
    return LinearMap(rot_z(float(angle)), yaw_add=float(angle))


def scaling_map(factor: float) -> LinearMap:
    """Scaling by ``factor`` about the sensor."""
    return LinearMap(np.eye(3) * float(factor), scale=float(factor))


def apply_map(pair: FramePair, m: LinearMap) -> FramePair:
    """Both frames (points, boxes, flow, ego motion ``a E a^-1``) mapped by ``m``."""
    a = m.a
    ego = pair.lidar_t_SE3_lidar_tm1
    if ego is not None:
        ego = SE3(a @ ego.rotation @ np.linalg.inv(a), a @ ego.translation)
    return pair.with_(
        points1=_map_points(pair.points1, a),
        points2=_map_points(pair.points2, a),
        boxes1=_map_boxes(pair.boxes1, a, m.yaw_sign, m.yaw_add, m.scale),
        boxes2=_map_boxes(pair.boxes2, a, m.yaw_sign, m.yaw_add, m.scale),
        flow=_map_points(pair.flow, a),
        lidar_t_SE3_lidar_tm1=ego,
    )


def flip_x(pair: FramePair) -> FramePair:
    """Mirror both frames in the x-z plane: y -> -y, yaw -> -yaw, flow y -> -y."""
    return apply_map(pair, flip_map())


def rotate_z(pair: FramePair, angle: float) -> FramePair:
    """Rotate both frames by ``angle`` (rad) about the sensor's z axis."""
    return apply_map(pair, rotation_map(angle))


def scale(pair: FramePair, factor: float) -> FramePair:
    """Scale both frames (points, box centres and sizes, flow) by ``factor`` about the sensor."""
    return apply_map(pair, scaling_map(factor))


def draw_flip(config: RandomFlip, rng: np.random.Generator) -> LinearMap:
    """The flip with probability ``config.probability``, else the identity (one draw either way)."""
    return flip_map() if rng.random() < config.probability else LinearMap.identity()


def draw_rotation(config: RandomRotation, rng: np.random.Generator) -> LinearMap:
    """A rotation about z by an angle uniform in ``config.range_deg``."""
    lo, hi = np.deg2rad(config.range_deg)
    return rotation_map(rng.uniform(lo, hi))


def draw_scaling(config: RandomScaling, rng: np.random.Generator) -> LinearMap:
    """A scaling by a factor uniform in ``config.range``."""
    return scaling_map(rng.uniform(*config.range))


def random_flip(pair: FramePair, config: RandomFlip, rng: np.random.Generator) -> FramePair:
    """Flip along x with probability ``config.probability``."""
    return apply_map(pair, draw_flip(config, rng))


def random_rotation(pair: FramePair, config: RandomRotation, rng: np.random.Generator) -> FramePair:
    """Rotate about z by an angle uniform in ``config.range_deg``."""
    return apply_map(pair, draw_rotation(config, rng))


def random_scaling(pair: FramePair, config: RandomScaling, rng: np.random.Generator) -> FramePair:
    """Scale by a factor uniform in ``config.range``."""
    return apply_map(pair, draw_scaling(config, rng))
