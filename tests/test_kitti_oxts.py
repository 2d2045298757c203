"""oxts files, the devkit's Mercator poses, lidar poses and ego motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dft_data.errors import DftInputError
from dft_data.kitti.calib import read_calib
from dft_data.kitti.oxts import (
    EARTH_RADIUS,
    GRAVITY,
    OXTS_FIELDS,
    ego_motion,
    inverse_mercator,
    lidar_poses,
    mercator,
    oxts_to_world_from_imu,
    read_oxts,
    world_from_imu_to_oxts,
    write_oxts,
)

F = {name: i for i, name in enumerate(OXTS_FIELDS)}
ORIGIN = (49.011212804408, 8.4228850417969, 112.83492279053)  # the first fix of KITTI's drive 0005


def _pose_sequence(n: int, seed: int) -> np.ndarray:
    """A hand-built drive (n, 4, 4): smooth path with roll, pitch and yaw, starting away from the origin."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    poses = np.tile(np.eye(4), (n, 1, 1))
    euler = np.column_stack([0.4 * np.sin(t) + 2.0, 0.05 * np.cos(2 * t), 0.03 * np.sin(3 * t)])  # z y x
    poses[:, :3, :3] = Rotation.from_euler("ZYX", euler).as_matrix()
    poses[:, :3, 3] = np.column_stack([12.0 * t + 30.0, 3.0 * np.sin(t) - 50.0, 0.2 * t + 1.0])
    poses[:, :3, 3] += rng.normal(0.0, 0.01, (n, 3))
    return poses


def test_poses_oxts_poses_round_trip(tmp_path: Path) -> None:
    poses = _pose_sequence(80, 0)
    oxts = world_from_imu_to_oxts(poses, *ORIGIN)
    assert oxts.shape == (80, 30)
    write_oxts(tmp_path / "0003.txt", oxts)
    back_oxts = read_oxts(tmp_path / "0003.txt")
    np.testing.assert_array_equal(back_oxts, oxts)  # 17 significant digits: exact
    back = oxts_to_world_from_imu(back_oxts, origin=ORIGIN)
    assert np.abs(back[:, :3, 3] - poses[:, :3, 3]).max() < 1e-6
    assert np.abs(back[:, :3, :3] - poses[:, :3, :3]).max() < 1e-12
    # The default origin (the first frame, 58 m away) shifts the world frame and changes the Mercator
    # scale cos(lat0) by ~1e-5 relative, so relative motion agrees to ~1e-5 of the distance travelled.
    rel = oxts_to_world_from_imu(back_oxts)
    np.testing.assert_allclose(rel[0, :3, 3], 0.0, atol=1e-12)
    for a, b in ((0, 1), (10, 40), (79, 3)):
        np.testing.assert_allclose(ego_motion(rel, a, b).as_matrix(), ego_motion(poses, a, b).as_matrix(),
                                   atol=1e-3)


@settings(max_examples=30, deadline=None)
@given(
    lat0=st.floats(-70, 70), lon0=st.floats(-179, 179), alt0=st.floats(-100, 3000),
    xyz=st.tuples(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-100, 100)),
    ypr=st.tuples(st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5), st.floats(-np.pi, np.pi)),
)
def test_round_trip_property(lat0: float, lon0: float, alt0: float, xyz: tuple, ypr: tuple) -> None:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("ZYX", ypr).as_matrix()
    pose[:3, 3] = xyz
    poses = np.stack([np.eye(4), pose])
    back = oxts_to_world_from_imu(world_from_imu_to_oxts(poses, lat0, lon0, alt0), origin=(lat0, lon0, alt0))
    assert np.abs(back[:, :3, 3] - poses[:, :3, 3]).max() < 1e-6
    assert np.abs(back[:, :3, :3] - poses[:, :3, :3]).max() < 1e-9


def test_mercator_known_answers() -> None:
    # scale = cos(60 deg) = 0.5: one degree of longitude is 0.5 * r * pi / 180.
    np.testing.assert_allclose(mercator(np.array([60.0]), np.array([1.0]), 0.5)[0],
                               [55659.74539663679, 4199868.94490918], rtol=1e-12)
    assert 0.5 * EARTH_RADIUS * np.pi / 180 == pytest.approx(55659.745396637, rel=1e-12)
    # ln(tan(pi/4 + lat/2)) equals asinh(tan(lat)), an independent form of the same projection.
    lat = np.linspace(-80, 80, 33)
    lon = np.linspace(-170, 170, 33)
    ty = mercator(lat, lon, 0.7)[:, 1]
    independent = 0.7 * EARTH_RADIUS * np.arcsinh(np.tan(np.deg2rad(lat)))
    np.testing.assert_allclose(ty, independent, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(inverse_mercator(mercator(lat, lon, 0.7), 0.7), np.column_stack([lat, lon]),
                               atol=1e-11)
    np.testing.assert_allclose(mercator(np.array([0.0]), np.array([0.0]), 1.0), [[0.0, 0.0]], atol=1e-6)


def test_devkit_pose_known_answers() -> None:
    """10 m north, then 10 m east, on the devkit's scale; yaw pi/2 turns +x (forward) to +y (north)."""
    lat0, lon0, alt0 = ORIGIN
    rows = np.zeros((3, 30))
    rows[:, :3] = ORIGIN
    rows[1, 0] = lat0 + np.rad2deg(10.0 / EARTH_RADIUS)
    rows[2, 1] = lon0 + np.rad2deg(10.0 / (EARTH_RADIUS * np.cos(np.deg2rad(lat0))))
    rows[2, 2] = alt0 + 2.5
    rows[1, F["yaw"]] = np.pi / 2
    rows[2, F["roll"]], rows[2, F["pitch"]], rows[2, F["yaw"]] = 0.1, -0.2, 0.3
    poses = oxts_to_world_from_imu(rows)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(poses[1, :3, 3], [0.0, 10.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(poses[2, :3, 3], [10.0, 0.0, 2.5], atol=1e-9)
    np.testing.assert_allclose(poses[1, :3, :3] @ [1.0, 0, 0], [0.0, 1.0, 0.0], atol=1e-12)
    expected = Rotation.from_euler("ZYX", [0.3, -0.2, 0.1]).as_matrix()  # Rz(yaw) Ry(pitch) Rx(roll)
    np.testing.assert_allclose(poses[2, :3, :3], expected, atol=1e-12)


def test_kinematic_fields() -> None:
    """Constant 10 m/s forward at yaw 0.3 turning at 0.2 rad/s: velocities, gravity and yaw rate."""
    n, dt, speed, rate = 30, 0.1, 10.0, 0.2
    yaw = 0.3 + rate * dt * np.arange(n)
    pos = np.cumsum(np.column_stack([speed * dt * np.cos(yaw), speed * dt * np.sin(yaw), np.zeros(n)]), 0)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    poses[:, :3, 3] = pos
    ox = world_from_imu_to_oxts(poses, *ORIGIN, dt=dt)
    mid = slice(2, n - 2)
    np.testing.assert_allclose(ox[mid, F["vf"]], speed, rtol=0.01)
    np.testing.assert_allclose(ox[mid, F["vl"]], 0.0, atol=0.2)
    np.testing.assert_allclose(ox[mid, F["az"]], GRAVITY, atol=1e-9)
    np.testing.assert_allclose(ox[mid, F["al"]], speed * rate, rtol=0.02)  # centripetal acceleration
    np.testing.assert_allclose(ox[:, F["wz"]], rate, atol=1e-9)
    np.testing.assert_allclose(ox[:, F["wu"]], rate, atol=1e-9)
    np.testing.assert_allclose(np.hypot(ox[mid, F["ve"]], ox[mid, F["vn"]]), speed, rtol=0.01)
    assert ox[0, F["navstat"]] == 4 and ox[0, F["numsats"]] == 10


def test_lidar_poses_and_ego_motion(kitti_tracking: Path) -> None:
    calib = read_calib(kitti_tracking / "calib" / "0000.txt")
    imu = _pose_sequence(20, 1)
    oxts = world_from_imu_to_oxts(imu, *ORIGIN)
    world_from_lidar = lidar_poses(oxts, calib, origin=ORIGIN)
    lidar_from_imu = np.eye(4)
    lidar_from_imu[:3, :] = calib.Tr_imu_to_velo
    # A point in lidar coordinates of frame 5 lands at the world point the IMU pose says it should.
    p = np.array([12.0, -3.0, 0.5])
    expected = imu[5] @ np.linalg.inv(lidar_from_imu) @ np.append(p, 1.0)
    np.testing.assert_allclose(world_from_lidar[5] @ np.append(p, 1.0), expected, atol=1e-6)
    # A static world point seen at t-1 maps into frame t's lidar coordinates.
    world_point = np.array([40.0, -55.0, 1.0, 1.0])
    in_tm1 = np.linalg.solve(world_from_lidar[3], world_point)[:3]
    in_t = np.linalg.solve(world_from_lidar[4], world_point)[:3]
    motion = ego_motion(world_from_lidar, 3, 4)
    np.testing.assert_allclose(motion.transform_from(in_tm1), in_t, atol=1e-9)
    # The real Tr_imu_to_velo is orthonormal to ~1e-8 only; SE3 inverts rigidly (by the transpose).
    np.testing.assert_allclose(ego_motion(world_from_lidar, 7, 7).as_matrix(), np.eye(4), atol=1e-7)
    chained = ego_motion(world_from_lidar, 1, 2) @ ego_motion(world_from_lidar, 0, 1)
    np.testing.assert_allclose(chained.as_matrix(), ego_motion(world_from_lidar, 0, 2).as_matrix(), atol=1e-7)


def test_empty_and_single_frame(tmp_path: Path) -> None:
    (tmp_path / "e.txt").write_text("")
    assert read_oxts(tmp_path / "e.txt").shape == (0, 30)
    assert oxts_to_world_from_imu(np.zeros((0, 30))).shape == (0, 4, 4)
    one = world_from_imu_to_oxts(np.eye(4)[None], *ORIGIN)
    np.testing.assert_allclose(one[0, :3], ORIGIN, atol=1e-9)
    np.testing.assert_allclose(oxts_to_world_from_imu(one), np.eye(4)[None], atol=1e-9)


@pytest.mark.parametrize(
    ("bad", "words"),
    [(" ".join(["1"] * 29), "expected 30 oxts values, got 29"), (" ".join(["1"] * 29 + ["x"]), "non-numeric"),
     (" ".join(["1"] * 29 + ["nan"]), "non-finite")],
)
def test_bad_oxts(tmp_path: Path, bad: str, words: str) -> None:
    good = " ".join(["1"] * 30)
    p = tmp_path / "0001.txt"
    p.write_text(f"{good}\n{good}\n{bad}\n")
    with pytest.raises(DftInputError, match=words) as e:
        read_oxts(p)
    assert e.value.path == p and e.value.line == 3
