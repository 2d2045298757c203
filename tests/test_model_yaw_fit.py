"""The car heading refit (dft_bench.model.yaw_fit): the closeness criterion against a loop over the
points, the heading of a seen rectangle recovered from a box turned off it (hypothesis), the rules for
few points and the ground, and the runner applying it to cars only."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

from dft_bench.model.yaw_fit import CLOSENESS_FLOOR_M, closeness, fit_yaws
from dft_data.geometry import wrap_angle


def _closeness_loop(xy: np.ndarray, yaw: float, d0: float) -> float:
    """The criterion written point by point, for one yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    a = [x * c + y * s for x, y in xy]
    b = [-x * s + y * c for x, y in xy]
    total = 0.0
    for ai, bi in zip(a, b, strict=True):
        d = min(max(a) - ai, ai - min(a), max(b) - bi, bi - min(b))
        total += 1.0 / max(d, d0)
    return total


def _seen_sides(rng: np.random.Generator, box: np.ndarray, n: int, noise: float) -> np.ndarray:
    """Points (n, 3) on the two sides of a box (7,) that face the lidar at the origin, with range noise."""
    x, y, z, length, width, height, yaw = box
    c, s = np.cos(yaw), np.sin(yaw)
    to_lidar = -np.array([x, y]) @ np.array([[c, -s], [s, c]])  # the lidar in the box's frame
    sx, sy = np.sign(to_lidar[0]) or 1.0, np.sign(to_lidar[1]) or 1.0
    half = n // 2
    u = np.r_[rng.uniform(-length / 2, length / 2, half), np.full(n - half, sx * length / 2)]
    v = np.r_[np.full(half, sy * width / 2), rng.uniform(-width / 2, width / 2, n - half)]
    u, v = u + rng.normal(0, noise, n), v + rng.normal(0, noise, n)
    zz = rng.uniform(z - height / 2 + 0.4, z + height / 2, n)
    return np.c_[x + c * u - s * v, y + s * u + c * v, zz]


def test_closeness_matches_a_loop_over_the_points() -> None:
    rng = np.random.default_rng(0)
    xy = rng.normal(0, 1.5, (40, 2))
    yaws = np.deg2rad(np.array([-30.0, 0.0, 12.5, 77.0]))
    got = closeness(xy, yaws, CLOSENESS_FLOOR_M)
    want = [_closeness_loop(xy, float(t), CLOSENESS_FLOOR_M) for t in yaws]
    np.testing.assert_allclose(got, want, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    off_deg=st.floats(-25.0, 25.0),
    dist=st.floats(8.0, 40.0),
    bearing=st.floats(-np.pi, np.pi),
    length=st.floats(3.6, 4.8),
    width=st.floats(1.5, 1.9),
    seed=st.integers(0, 2**16),
)
def test_the_seen_rectangle_gives_its_heading_back(
    yaw: float, off_deg: float, dist: float, bearing: float, length: float, width: float, seed: int
) -> None:
    """A box turned up to 25 deg off a car whose two facing sides were scanned is turned back to within
    2 deg of the car's heading; its centre and size stay."""
    rng = np.random.default_rng(seed)
    car = np.array([dist * np.cos(bearing), dist * np.sin(bearing), -0.9, length, width, 1.5, yaw])
    pts = _seen_sides(rng, car, 120, 0.02)
    detected = car.copy()
    detected[6] = wrap_angle(yaw + np.deg2rad(off_deg))
    got = fit_yaws(pts, detected[None], window_deg=30.0, min_points=10)
    assert abs(np.rad2deg(wrap_angle(got[0] - yaw))) <= 2.0


def test_few_points_ground_and_window_rules() -> None:
    rng = np.random.default_rng(1)
    car = np.array([15.0, 4.0, -0.9, 4.2, 1.7, 1.5, 0.3])
    turned = car.copy()
    turned[6] = 0.3 + np.deg2rad(15.0)
    pts = _seen_sides(rng, car, 80, 0.01)
    assert abs(fit_yaws(pts, turned[None], 30.0, 10)[0] - 0.3) < np.deg2rad(1.5)
    # window 0, or fewer points than asked for: the box's own yaw
    assert fit_yaws(pts, turned[None], 0.0, 10)[0] == turned[6]
    assert fit_yaws(pts[:9], turned[None], 30.0, 10)[0] == turned[6]
    # a flat patch of ground under the box (within 0.3 m of its bottom) changes nothing
    ground = np.c_[rng.uniform(12, 18, 400), rng.uniform(2, 6, 400), np.full(400, -1.6)]
    with_ground = fit_yaws(np.r_[pts, ground], turned[None], 30.0, 10)[0]
    assert with_ground == fit_yaws(pts, turned[None], 30.0, 10)[0]
    # no boxes, no points
    assert fit_yaws(pts, np.zeros((0, 7)), 30.0, 10).shape == (0,)
    assert fit_yaws(np.zeros((0, 3)), turned[None], 30.0, 10)[0] == turned[6]


def test_runner_refits_car_yaws_only() -> None:
    pytest.importorskip("torch")
    from dft_bench.model.api import ModelRunner, load_bundled_model

    plain = load_bundled_model()
    plain.cfg = dataclasses.replace(plain.cfg, yaw_fit_deg=0.0)
    fitted = ModelRunner(plain.model, run_config=plain.run_config)
    fitted.cfg = dataclasses.replace(plain.cfg, yaw_fit_deg=30.0)
    rng = np.random.default_rng(3)
    ground = np.c_[rng.uniform(2, 60, 30_000), rng.uniform(-30, 30, 30_000), rng.normal(-1.7, 0.03, 30_000)]
    cars = [np.array([12.0 + 9 * k, 6.0 * (k % 3 - 1), -0.95, 4.2, 1.7, 1.5, 0.35 * k]) for k in range(4)]
    body = np.concatenate([_seen_sides(rng, c, 400, 0.01) for c in cars])
    scan = np.c_[np.r_[ground, body], rng.uniform(0, 1, len(ground) + len(body))].astype(np.float32)
    b0, s0, c0 = plain.detect(scan)
    b1, s1, c1 = fitted.detect(scan)
    assert list(c0) == list(c1)
    np.testing.assert_array_equal(s0, s1)
    np.testing.assert_array_equal(b0[:, :6], b1[:, :6])
    car = np.array([k == "Car" for k in c0], dtype=bool)
    np.testing.assert_array_equal(b0[~car], b1[~car])
    assert np.all(np.abs(wrap_angle(b1[car, 6] - b0[car, 6])) <= np.deg2rad(30.0) + 1e-9)
    assert (b1[car, 6] != b0[car, 6]).any()


def test_config_bounds(tmp_path: Path) -> None:
    from dft_bench.model.config import config_from_dict
    from dft_data.errors import DftInputError

    path = tmp_path / "c.json"
    assert config_from_dict({"model": {"yaw_fit_deg": 30}}, path).model.yaw_fit_deg == 30.0
    assert config_from_dict({}, path).model.yaw_fit_deg == 0.0  # off unless a config asks for it
    for bad in ({"yaw_fit_deg": -1}, {"yaw_fit_deg": 91}, {"yaw_fit_min_points": 2}):
        with pytest.raises(DftInputError, match="yaw_fit"):
            config_from_dict({"model": bad}, path)
