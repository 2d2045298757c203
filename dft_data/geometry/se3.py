"""Rigid transforms named ``dst_SE3_src``: ``lidar_t_SE3_lidar_tm1.transform_from(p)`` maps points of
frame t-1 into frame t's lidar coordinates.

A ``*_SE3_*`` name always holds an :class:`SE3` (None where the transform is unknown); (4, 4) matrices
appear only at file boundaries (``SE3.from_matrix`` / ``as_matrix``), and a matrix kept as an array (a
general, non-rigid one, or a stack of poses (F, 4, 4)) is named ``dst_from_src`` (``Calib.cam_from_lidar``,
``world_from_lidar``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def rot_z(yaw: float | NDArray[np.floating]) -> FloatArray:
    """Rotation about +z. A scalar gives (3, 3); an array of shape (N,) gives (N, 3, 3)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.zeros((*yaw.shape, 3, 3))
    m[..., 0, 0] = c
    m[..., 0, 1] = -s
    m[..., 1, 0] = s
    m[..., 1, 1] = c
    m[..., 2, 2] = 1.0
    return m


def wrap_angle(a: NDArray[np.floating] | float) -> NDArray[np.float64]:
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=np.float64)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


@dataclass(frozen=True)
class SE3:
    """A rigid transform dst <- src: ``x_dst = rotation @ x_src + translation``.

    rotation: (3, 3) float64, translation: (3,) float64.
    """

    rotation: FloatArray
    translation: FloatArray

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64).reshape(-1)
        if r.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"SE3 needs rotation (3,3) and translation (3,), got {r.shape} and {t.shape}")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @staticmethod
    def identity() -> SE3:
        return SE3(np.eye(3), np.zeros(3))

    @staticmethod
    def from_matrix(m: NDArray[np.floating]) -> SE3:
        """From a (4, 4) or (3, 4) homogeneous matrix."""
        m = np.asarray(m, dtype=np.float64)
        if m.shape not in ((4, 4), (3, 4)):
            raise ValueError(f"expected a (4,4) or (3,4) matrix, got {m.shape}")
        return SE3(m[:3, :3], m[:3, 3])

    @staticmethod
    def from_yaw(yaw: float, translation: NDArray[np.floating]) -> SE3:
        return SE3(rot_z(float(yaw)), np.asarray(translation, dtype=np.float64))

    def as_matrix(self) -> FloatArray:
        """(4, 4) homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def transform_from(self, points: NDArray[np.floating]) -> FloatArray:
        """Map points (N, 3) (or (3,)) from src into dst coordinates."""
        return self.rotate(points) + self.translation

    def rotate(self, vectors: NDArray[np.floating]) -> FloatArray:
        """Rotate direction vectors (N, 3) without translating them."""
        v = np.asarray(vectors, dtype=np.float64)
        r = self.rotation
        # Column-wise products instead of a BLAS matmul: a (N, 3) x (3, 3) product is memory-bound and
        # multi-threaded BLAS only adds contention (and is not bit-stable across thread counts).
        return v[..., 0:1] * r[:, 0] + v[..., 1:2] * r[:, 1] + v[..., 2:3] * r[:, 2]

    def inverse(self) -> SE3:
        """src_SE3_dst."""
        rt = self.rotation.T
        return SE3(rt, -rt @ self.translation)

    def compose(self, right: SE3) -> SE3:
        """``self @ right``: with self = a_SE3_b and right = b_SE3_c, returns a_SE3_c."""
        return SE3(self.rotation @ right.rotation, self.rotation @ right.translation + self.translation)

    def __matmul__(self, right: SE3) -> SE3:
        return self.compose(right)

    @property
    def yaw(self) -> float:
        """Heading of the rotation about +z (exact for yaw-only rotations)."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))
