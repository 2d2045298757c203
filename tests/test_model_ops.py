"""FPS, kNN and interpolation of dft_bench.model.ops against numpy references and hand cases."""

from __future__ import annotations

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.extra.numpy import arrays

torch = pytest.importorskip("torch")

from dft_bench.model.ops import above_ground, farthest_point_sample, interpolate, knn  # noqa: E402


def fps_reference(p: np.ndarray, m: int) -> np.ndarray:
    """Plain numpy FPS: start at 0, take the point of largest distance to the chosen set."""
    chosen = [0]
    d = np.full(p.shape[0], np.inf)
    for _ in range(1, m):
        d = np.minimum(d, ((p - p[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(d)))
    return np.array(chosen)


def test_fps_hand_case_on_a_line() -> None:
    xyz = torch.tensor([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [10, 0, 0], [5, 0, 0]])
    # 0, then 10 (idx 3), then 5 (idx 4, 5 m from both), then 2 (idx 2: 2 m from 0, 3 m from 5)
    assert farthest_point_sample(xyz, 4).tolist() == [0, 3, 4, 2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fps_matches_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(500, 3)) * [20, 20, 1]
    got = farthest_point_sample(torch.from_numpy(p), 64).numpy()
    np.testing.assert_array_equal(got, fps_reference(p, 64))
    assert len(set(got.tolist())) == 64


def test_fps_fewer_points_than_asked_repeats_cyclically() -> None:
    xyz = torch.tensor([[0.0, 0, 0], [3, 0, 0], [1, 0, 0]])
    assert farthest_point_sample(xyz, 7).tolist() == [0, 1, 2, 0, 1, 2, 0]


@pytest.mark.parametrize("seed", [0, 1])
def test_knn_matches_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ref = rng.uniform(-10, 10, size=(300, 3))
    q = rng.uniform(-10, 10, size=(77, 3))
    dist, idx = knn(torch.from_numpy(q), torch.from_numpy(ref), 8)
    d = np.linalg.norm(q[:, None] - ref[None], axis=-1)
    want = np.argsort(d, axis=1, kind="stable")[:, :8]
    np.testing.assert_array_equal(idx.numpy(), want)
    np.testing.assert_allclose(dist.numpy(), np.take_along_axis(d, want, 1), rtol=1e-9, atol=1e-9)


def test_knn_chunks_agree_with_one_block(monkeypatch: pytest.MonkeyPatch) -> None:
    import dft_bench.model.ops as ops

    rng = np.random.default_rng(3)
    ref, q = torch.from_numpy(rng.normal(size=(200, 3))), torch.from_numpy(rng.normal(size=(90, 3)))
    _, whole = knn(q, ref, 5)
    monkeypatch.setattr(ops, "_KNN_CHUNK_ELEMENTS", 1000)  # 5 query rows a chunk
    _, chunked = ops.knn(q, ref, 5)
    assert torch.equal(whole, chunked)


def test_knn_needs_k_points() -> None:
    with pytest.raises(ValueError, match="at least k"):
        knn(torch.zeros(2, 3), torch.zeros(2, 3), 3)


def test_interpolate_hand_case() -> None:
    ref = torch.tensor([[0.0, 0, 0], [2, 0, 0], [0, 4, 0]], dtype=torch.float64)
    vals = torch.tensor([[1.0, 0, 0], [3, 0, 0], [0, 0, 9]], dtype=torch.float64)
    q = torch.tensor([[1.0, 0, 0]], dtype=torch.float64)
    # distances 1, 1, sqrt(17): weights 1, 1, 1/sqrt(17), normalised
    w = np.array([1.0, 1.0, 1 / np.sqrt(17)])
    w /= w.sum()
    want = w @ vals.numpy()
    np.testing.assert_allclose(interpolate(q, ref, vals, 3).numpy()[0], want, rtol=1e-6)
    # a query on a reference point takes (almost exactly) its value
    np.testing.assert_allclose(interpolate(ref[:1], ref, vals, 3).numpy()[0], [1, 0, 0], atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(pts=arrays(np.float64, st.tuples(st.integers(5, 60), st.just(3)), elements=st.floats(-50, 50)))
def test_fps_selection_distances_never_grow(pts: np.ndarray) -> None:
    """Each next FPS point is at least as far from the chosen set as any later one (the covering radius
    only shrinks), and distinct points are never chosen twice."""
    m = min(10, pts.shape[0])
    idx = farthest_point_sample(torch.from_numpy(pts), m).numpy()
    d = [np.min(np.linalg.norm(pts[idx[:k]] - pts[idx[k]], axis=1)) for k in range(1, m)]
    assert all(d[k] >= d[k + 1] - 1e-9 for k in range(len(d) - 1))
    unique = np.unique(pts, axis=0).shape[0]
    assert len(np.unique(pts[idx], axis=0)) == min(m, unique) or d[-1] == 0.0


@pytest.mark.parametrize("k", [1, 3])
def test_knn_tree_path_agrees_with_brute_force(k: int, monkeypatch: pytest.MonkeyPatch) -> None:
    import dft_bench.model.ops as ops

    rng = np.random.default_rng(11)
    ref = torch.from_numpy(rng.uniform(-30, 30, size=(500, 3)).astype(np.float32))
    q = torch.from_numpy(rng.uniform(-30, 30, size=(4000, 3)).astype(np.float32))
    d_brute, i_brute = knn(q, ref, k)
    monkeypatch.setattr(ops, "_KD_TREE_MIN_PAIRS", 1)
    d_tree, i_tree = ops.knn(q, ref, k)
    assert torch.equal(i_tree, i_brute)
    assert torch.equal(d_tree, d_brute)


def test_above_ground_per_cell_hand_case() -> None:
    """Two 2 m cells: ground at z -1.7 in the first and -1.2 in the second (a slope); a point 0.1 m above
    its cell's lowest point is ground at height 0.25, one 0.3 m above is not."""
    xyz = torch.tensor([
        [0.5, 0.5, -1.7], [1.5, 0.2, -1.6], [1.0, 1.0, -1.4],   # cell (0, 0)
        [2.5, 0.5, -1.2], [3.9, 1.9, -1.1], [3.0, 1.0, -0.5],   # cell (1, 0)
    ])
    assert above_ground(xyz, 2.0, 0.25).tolist() == [False, False, True, False, False, True]


def test_keypoints_above_ground_skip_the_ground() -> None:
    from dft_bench.model.config import ModelConfig
    from dft_bench.model.network import build_network

    rng = np.random.default_rng(5)
    ground = np.c_[rng.uniform(0, 40, (3000, 2)), rng.normal(-1.7, 0.01, 3000)]
    car = np.c_[rng.uniform(10, 14, (200, 1)), rng.uniform(-1, 1, (200, 1)),
                rng.uniform(-1.4, -0.2, (200, 1))]
    xyz = torch.from_numpy(np.r_[ground, car].astype(np.float32))
    off = build_network(ModelConfig(num_keypoints=64, input_points=64))
    on = build_network(ModelConfig(num_keypoints=64, input_points=64, keypoint_ground_height=0.25))
    assert (off.keypoint_index(xyz) < 3000).sum() > 32  # FPS over everything: mostly ground
    idx = on.keypoint_index(xyz)
    assert (idx >= 3000).all() and len(set(idx.tolist())) == 64
