"""Farthest point sampling: the numba kernel of dft_bench.model.ops against its torch loop, bit for bit."""

from __future__ import annotations

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.extra.numpy import arrays

torch = pytest.importorskip("torch")

import dft_bench.model.ops as ops  # noqa: E402
from dft_bench.model.ops import farthest_point_sample  # noqa: E402

#: torch's addcmul_ is an FMA in its AVX2 / AVX512 kernels only; the default kernel rounds apart
fma_torch = pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() == "DEFAULT", reason="torch's default CPU kernels use no FMA"
)

E = 2.0**-12
#: A float32 whose square overflows, written as the float32 it is (3e38 itself is not one).
BIG = float(np.float32(3e38))
#: p1 and p2 are both 1 + 2^-11 + 2^-24 from p0 in exact arithmetic. float32 squared distances from p0:
#: p1: round((1+E)^2) = 1 + 2^-11 (a tie, to even), then + E^2 = 2^-24 is a tie again: 1 + 2^-11.
#: p2: d = E^2 = 2^-24, then fma(1+E, 1+E, d) = 1 + 2^-11 + 2^-23 exactly (one rounding, none needed);
#: rounded apart it would be 1 + 2^-11 as for p1.
FOUR = np.array([[0, 0, 0], [1 + E, E, 0], [E, 1 + E, 0], [0, 0, 0.5]], dtype=np.float32)


def test_fps_known_answer_needs_the_fma() -> None:
    # from p0: [0, 1+2^-11, 1+2^-11+2^-23, 0.25] -> p2. From p2, p1 is at (1, -1, 0): 2 > 1+2^-11 stays;
    # p3 at (-E, -1-E, 0.5): 1.25 + 2^-11 + 2^-23 > 0.25 stays -> p1. From p1, p3: 1.25 + 2^-11 -> p3.
    # (rounding apart: a tie of p1 and p2 from p0, p1 first: [0, 1, 2, 3])
    assert farthest_point_sample(torch.from_numpy(FOUR), 4).tolist() == [0, 2, 1, 3]


@fma_torch
def test_fps_torch_loop_gives_the_known_answer() -> None:
    assert ops._fps_torch(torch.from_numpy(FOUR), 4).tolist() == [0, 2, 1, 3]


def test_fps_ties_go_to_the_lowest_index() -> None:
    square = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]])
    # from 0: [0, 1, 1, 2, 1] -> 3; from 3: [0, 1, 1, 0, 1], a three-way tie -> 1; from 1: its duplicate 4
    # drops to 0, [0, 0, 1, 0, 0] -> 2; then all zero -> 0
    assert farthest_point_sample(square, 5).tolist() == [0, 3, 1, 2, 0]


def test_fps_cloud_smaller_than_m_repeats_cyclically() -> None:
    xyz = torch.tensor([[0.0, 0, 0], [3, 0, 0], [1, 0, 0]])
    assert farthest_point_sample(xyz, 8).tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert farthest_point_sample(xyz[:1], 3).tolist() == [0, 0, 0]
    assert farthest_point_sample(xyz, 0).tolist() == []


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fps_empty_cloud_raises(dtype: torch.dtype) -> None:
    with pytest.raises(ValueError, match="empty point set"):
        farthest_point_sample(torch.zeros((0, 3), dtype=dtype), 4)


def test_fps_float32_cpu_runs_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(xyz: torch.Tensor, m: int) -> torch.Tensor:
        raise AssertionError("the torch loop ran")

    monkeypatch.setattr(ops, "_fps_torch", refuse)
    assert ops.farthest_point_sample(torch.from_numpy(FOUR), 2).tolist() == [0, 2]
    with pytest.raises(AssertionError, match="torch loop"):
        ops.farthest_point_sample(torch.from_numpy(FOUR).double(), 2)


def test_fps_reads_a_strided_view() -> None:
    rng = np.random.default_rng(5)
    scan = torch.from_numpy(rng.normal(size=(300, 4)).astype(np.float32))
    want = farthest_point_sample(scan[:, :3].contiguous(), 40)
    assert torch.equal(farthest_point_sample(scan[:, :3], 40), want)
    assert torch.equal(farthest_point_sample(scan, 40), want)  # a 4th column is ignored, as by the loop


coordinate = st.one_of(
    st.floats(-100, 100, width=32),
    st.sampled_from([0.0, 1.0, -1.0, 0.5, 2.0, 1 + E, E]),  # duplicates and exact ties
)


@fma_torch
@settings(max_examples=300, deadline=None)
@given(
    pts=arrays(np.float32, st.tuples(st.integers(1, 40), st.just(3)), elements=coordinate),
    m=st.integers(1, 50),
)
def test_fps_kernel_equals_torch_loop(pts: np.ndarray, m: int) -> None:
    xyz = torch.from_numpy(pts)
    assert torch.equal(farthest_point_sample(xyz, m), ops._fps_torch(xyz, m))


@fma_torch
@settings(max_examples=100, deadline=None)
@given(
    pts=arrays(
        np.float32,
        st.tuples(st.integers(1, 30), st.just(3)),
        elements=st.one_of(st.floats(width=32), st.sampled_from([0.0, 1.0, BIG])),
    ),
    m=st.integers(1, 40),
)
def test_fps_kernel_equals_torch_loop_on_non_finite_clouds(pts: np.ndarray, m: int) -> None:
    """NaN, infinite and overflowing coordinates: torch.minimum keeps NaN, argmax takes the first NaN."""
    xyz = torch.from_numpy(pts)
    assert torch.equal(farthest_point_sample(xyz, m), ops._fps_torch(xyz, m))


@fma_torch
@pytest.mark.parametrize("grid", [0.0, 0.05])
def test_fps_kernel_equals_torch_loop_on_a_full_scan(grid: float) -> None:
    """16,384 lidar-like points (m = 1024), as read by the model; on a 5 cm grid many distances tie."""
    rng = np.random.default_rng(11)
    n = 16384
    r = rng.uniform(2, 70, n)
    a = rng.uniform(-np.pi / 4, np.pi / 4, n)
    pts = np.stack([r * np.cos(a), r * np.sin(a), rng.normal(-1.5, 0.4, n)], axis=1)
    pts[rng.integers(0, n, 500)] = pts[rng.integers(0, n, 500)]  # duplicated points
    if grid:
        pts = np.round(pts / grid) * grid
    xyz = torch.from_numpy(pts.astype(np.float32))
    got = farthest_point_sample(xyz, 1024)
    assert torch.equal(got, ops._fps_torch(xyz, 1024))
    assert len(set(got.tolist())) == 1024
