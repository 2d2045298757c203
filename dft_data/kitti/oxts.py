"""KITTI oxts (GPS/IMU) files, one line a frame with 30 values, and the poses they give.

Poses follow the KITTI devkit (``convertOxtsToPose.m``): a Mercator projection with
``scale = cos(lat0)``, earth radius 6378137 m, ``tx = scale * lon * pi * r / 180``,
``ty = scale * r * log(tan((90 + lat) * pi / 360))``, ``tz = alt`` and rotation
``Rz(yaw) @ Ry(pitch) @ Rx(roll)``. The world frame here is that Mercator frame (x east, y north, z up)
shifted so that the origin ``(lat0, lon0, alt0)`` (by default the first frame's) is at zero; it differs
from the devkit's frame by a constant transform only, so ego motion is the same.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.geometry import SE3
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import float_block, read_rows

OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az", "af", "al",
    "au", "wx", "wy", "wz", "wf", "wl", "wu", "posacc", "velacc", "navstat", "numsats", "posmode", "velmode",
    "orimode",
)
EARTH_RADIUS = 6378137.0
GRAVITY = 9.80665
_F = {name: i for i, name in enumerate(OXTS_FIELDS)}


def read_oxts(path: str | Path) -> NDArray[np.float64]:
    """An oxts file as (F, 30) float64 in :data:`OXTS_FIELDS` order (angles in rad, lat/lon in deg)."""
    path = Path(path)
    rows, linenos = read_rows(path)
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != len(OXTS_FIELDS):
            raise DftInputError(path, f"expected {len(OXTS_FIELDS)} oxts values, got {len(row)}", lineno)
    if not rows:
        return np.zeros((0, len(OXTS_FIELDS)))
    return float_block(path, rows, linenos, "oxts")


def write_oxts(path: str | Path, oxts: NDArray[np.floating]) -> None:
    """Write (F, 30) oxts values atomically with 17 significant digits (exact float64 round trip)."""
    a = np.asarray(oxts, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != len(OXTS_FIELDS):
        raise ValueError(f"oxts must be (F, {len(OXTS_FIELDS)}), got {a.shape}")
    write_text(path, "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in a))


def _rotations(roll: NDArray[np.float64], pitch: NDArray[np.float64], yaw: NDArray[np.float64]) -> NDArray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` as (F, 3, 3)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((len(roll), 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def mercator(lat: NDArray[np.floating], lon: NDArray[np.floating], scale: float) -> NDArray[np.float64]:
    """Devkit Mercator (N, 2) metres ``(tx, ty)`` of latitudes / longitudes (N,) in degrees."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    return np.stack([tx, ty], axis=-1)


def inverse_mercator(txy: NDArray[np.floating], scale: float) -> NDArray[np.float64]:
    """Latitudes / longitudes (N, 2) in degrees of devkit Mercator metres (N, 2)."""
    t = np.asarray(txy, dtype=np.float64)
    lon = t[..., 0] * 180.0 / (np.pi * EARTH_RADIUS * scale)
    lat = 360.0 / np.pi * np.arctan(np.exp(t[..., 1] / (scale * EARTH_RADIUS))) - 90.0
    return np.stack([lat, lon], axis=-1)


def oxts_to_world_from_imu(
    oxts: NDArray[np.floating], origin: tuple[float, float, float] | None = None
) -> NDArray[np.float64]:
    """``world_from_imu`` (F, 4, 4) of oxts rows (F, 30); ``origin`` = (lat0, lon0, alt0), default the first
    row's. The Mercator scale is ``cos(lat0)``."""
    a = np.asarray(oxts, dtype=np.float64).reshape(-1, len(OXTS_FIELDS))
    if len(a) == 0:
        return np.zeros((0, 4, 4))
    lat0, lon0, alt0 = (a[0, 0], a[0, 1], a[0, 2]) if origin is None else origin
    scale = float(np.cos(np.deg2rad(lat0)))
    txy = mercator(a[:, 0], a[:, 1], scale) - mercator(np.array([lat0]), np.array([lon0]), scale)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = _rotations(a[:, _F["roll"]], a[:, _F["pitch"]], a[:, _F["yaw"]])
    poses[:, :2, 3] = txy
    poses[:, 2, 3] = a[:, 2] - alt0
    return poses


def _rates(world_from_imu: NDArray[np.float64], dt: float) -> dict[str, NDArray[np.float64]]:
    """Velocities, specific forces and angular rates by finite differences (the oxts kinematic fields)."""
    f = len(world_from_imu)
    rot = world_from_imu[:, :3, :3]
    pos = world_from_imu[:, :3, 3]
    if f < 2:
        zero = np.zeros((f, 3))
        return {"v": zero, "a": zero + [0.0, 0.0, GRAVITY], "w": zero}
    v = np.gradient(pos, dt, axis=0)
    acc = np.gradient(v, dt, axis=0) + np.array([0.0, 0.0, GRAVITY])  # specific force, world frame
    rel = np.einsum("fji,fjk->fik", rot[:-1], rot[1:])  # imu_i_from_imu_{i+1} rotations
    w = Rotation.from_matrix(rel).as_rotvec() / dt  # body rates between frames
    w = np.vstack([w, w[-1:]])
    return {"v": v, "a": acc, "w": w}


def _to_frame(world_R_frame: NDArray[np.float64], vec: NDArray[np.float64]) -> NDArray[np.float64]:
    """World vectors (F, 3) expressed in the frames whose world rotations are (F, 3, 3)."""
    return np.einsum("fji,fj->fi", world_R_frame, vec)


def world_from_imu_to_oxts(
    world_from_imu: NDArray[np.floating],
    lat0: float,
    lon0: float,
    alt0: float,
    dt: float = 0.1,
) -> NDArray[np.float64]:
    """Oxts rows (F, 30) whose :func:`oxts_to_world_from_imu` with ``origin=(lat0, lon0, alt0)`` gives back
    the poses (F, 4, 4) exactly (to float rounding).

    Pitch must lie in (-pi/2, pi/2). The kinematic fields are finite differences over ``dt`` seconds:
    velocities (vn, ve world; vf, vl, vu body), specific force including gravity (ax, ay, az body; af, al,
    au in the heading-aligned tangent frame) and angular rates (wx, wy, wz body; wf, wl, wu tangent frame).
    The status fields are those of a good RTK fix: posacc 0.02, velacc 0.02, navstat 4, numsats 10,
    posmode velmode 5, orimode 6.
    """
    p = np.asarray(world_from_imu, dtype=np.float64).reshape(-1, 4, 4)
    rot = p[:, :3, :3]
    scale = float(np.cos(np.deg2rad(lat0)))
    txy = p[:, :2, 3] + mercator(np.array([lat0]), np.array([lon0]), scale)
    latlon = inverse_mercator(txy, scale)
    roll = np.arctan2(rot[:, 2, 1], rot[:, 2, 2])
    pitch = np.arctan2(-rot[:, 2, 0], np.hypot(rot[:, 2, 1], rot[:, 2, 2]))
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    k = _rates(p, dt)
    heading = _rotations(np.zeros_like(yaw), np.zeros_like(yaw), yaw)  # world_R_tangent (F, 3, 3)
    w_world = np.einsum("fij,fj->fi", rot, k["w"])
    out = np.zeros((len(p), len(OXTS_FIELDS)))
    out[:, 0:2] = latlon
    out[:, 2] = p[:, 2, 3] + alt0
    out[:, 3], out[:, 4], out[:, 5] = roll, pitch, yaw
    out[:, _F["vn"]] = k["v"][:, 1]
    out[:, _F["ve"]] = k["v"][:, 0]
    out[:, _F["vf"]:_F["vu"] + 1] = _to_frame(rot, k["v"])
    out[:, _F["ax"]:_F["az"] + 1] = _to_frame(rot, k["a"])
    out[:, _F["af"]:_F["au"] + 1] = _to_frame(heading, k["a"])
    out[:, _F["wx"]:_F["wz"] + 1] = k["w"]
    out[:, _F["wf"]:_F["wu"] + 1] = _to_frame(heading, w_world)
    out[:, _F["posacc"]:] = [0.02, 0.02, 4, 10, 5, 5, 6]
    return out


def lidar_poses(
    oxts: NDArray[np.floating], calib: Calib, origin: tuple[float, float, float] | None = None
) -> NDArray[np.float64]:
    """``world_from_lidar`` (F, 4, 4) = ``world_from_imu @ inv(Tr_imu_to_velo)`` (Tr_imu_to_velo is
    ``lidar_from_imu``)."""
    lidar_from_imu = np.eye(4)
    lidar_from_imu[:3, :] = calib.Tr_imu_to_velo
    return oxts_to_world_from_imu(oxts, origin) @ np.linalg.inv(lidar_from_imu)


def ego_motion(world_from_lidar: NDArray[np.floating], tm1: int, t: int) -> SE3:
    """``lidar_t_SE3_lidar_tm1`` = ``inv(world_from_lidar[t]) @ world_from_lidar[tm1]`` for any two frames."""
    poses = np.asarray(world_from_lidar, dtype=np.float64)
    return SE3.from_matrix(poses[t]).inverse() @ SE3.from_matrix(poses[tm1])
