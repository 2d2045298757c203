"""Property tests of the trackers' building blocks against independent implementations."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_bench.records import Detections as Dets
from dft_bench.records import FrameInput
from dft_bench.trackers.common import associate
from dft_bench.trackers.detflowtrack import kabsch_yaw
from dft_bench.trackers.flow_sources import IcpFlow
from dft_bench.trackers.flow_tracker import in_box_points
from dft_data.geometry import SE3, box_motion, points_in_boxes, rot_z, wrap_angle


def _brute_force(sim: np.ndarray, thr: float) -> tuple[int, float]:
    """Most admissible matches, then the largest total similarity, over every assignment."""
    n_t, n_d = sim.shape
    best = (0, 0.0)
    small, large = (n_t, n_d) if n_t <= n_d else (n_d, n_t)
    s = sim if n_t <= n_d else sim.T
    for cols in itertools.permutations(range(large), small):
        vals = [s[r, c] for r, c in enumerate(cols) if s[r, c] > thr]
        cand = (len(vals), float(np.sum(vals)) if vals else 0.0)
        if cand[0] > best[0] or (cand[0] == best[0] and cand[1] > best[1] + 1e-12):
            best = cand
    return best


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4), st.integers(1, 4), st.integers(0, 10_000))
def test_hungarian_matches_brute_force(n_t: int, n_d: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    sim = np.round(rng.uniform(-1, 1, (n_t, n_d)), 2)
    m = associate(sim, 0.0, "hungarian")
    got = (len(m.matches), float(sim[m.matches[:, 0], m.matches[:, 1]].sum()) if len(m.matches) else 0.0)
    want = _brute_force(sim, 0.0)
    assert got[0] == want[0] and abs(got[1] - want[1]) < 1e-9
    assert all(sim[t, d] > 0 for t, d in m.matches)
    g = associate(sim, 0.0, "greedy")
    # greedy: each pair is the best remaining one among free rows / columns
    used_t, used_d = set(), set()
    order = sorted((-sim[t, d], t, d) for t in range(n_t) for d in range(n_d) if sim[t, d] > 0)
    expected = []
    for _, t, d in order:
        if t not in used_t and d not in used_d:
            used_t.add(t)
            used_d.add(d)
            expected.append((t, d))
    assert sorted(map(tuple, g.matches.tolist())) == sorted(expected)


@settings(max_examples=50, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-3, 3), st.floats(-3, 3), st.integers(3, 60), st.integers(0, 999))
def test_kabsch_recovers_any_yaw_motion(theta: float, tx: float, ty: float, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 1, (n, 3)) * [2, 1, 0.5] + rng.uniform(-20, 20, 3)
    if np.linalg.matrix_rank(p[:, :2] - p[:, :2].mean(0)) < 2:
        return
    q = p @ rot_z(theta).T + [tx, ty, 0.3]
    got, cp, cq, cnt = kabsch_yaw(np.zeros(n, dtype=np.intp), p, q, 1)
    assert abs(float(wrap_angle(got[0] - theta))) < 1e-6
    np.testing.assert_allclose(cq[0] - rot_z(got[0]) @ cp[0], [tx, ty, 0.3], atol=1e-6)
    assert cnt[0] == n


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 12))
def test_in_box_points_equals_points_in_boxes(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-50, 50, (3000, 2)), rng.uniform(-2, 1, 3000), np.zeros(3000)])
    centres = np.column_stack([rng.uniform(-40, 40, (m, 2)), rng.uniform(-1, 0, m)])
    boxes = np.column_stack([centres, rng.uniform(0.5, 8, (m, 3)), rng.uniform(-4, 4, m)])
    idx, box = in_box_points(pts.astype(np.float32), boxes)
    ref = points_in_boxes(pts.astype(np.float32), boxes)
    np.testing.assert_array_equal(idx, np.nonzero(ref >= 0)[0])
    np.testing.assert_array_equal(box, ref[ref >= 0])


def test_icp_flow_recovers_a_rigid_motion() -> None:
    """A car's surface points moved by 0.8 m and 5 deg (and the ego by 1 m): ICP flow within 3 cm."""
    rng = np.random.default_rng(0)
    box0 = np.array([15.0, 3.0, -0.8, 4.2, 1.8, 1.5, 0.2])
    box1 = np.array([15.6, 3.5, -0.8, 4.2, 1.8, 1.5, 0.2 + np.radians(5)])
    u = rng.uniform(-1, 1, (800, 3)) * [2.1, 0.9, 0.75]
    face = rng.integers(0, 3, 800)
    u[face == 0, 0] = np.sign(u[face == 0, 0]) * 2.09
    u[face == 1, 1] = np.sign(u[face == 1, 1]) * 0.89
    u[face == 2, 2] = 0.74
    ego = SE3.from_yaw(0.0, [-1.0, 0.0, 0.0])  # frame t = frame t-1 shifted 1 m forward
    p0 = u @ rot_z(box0[6]).T + box0[:3]
    p1_world = box_motion(box0, box1).transform_from(p0)
    p1 = ego.transform_from(p1_world)
    ground = np.column_stack([rng.uniform(0, 40, (3000, 2)) - [0, 20], np.full(3000, -1.6)])
    scan0 = np.column_stack([np.vstack([p0, ground]), np.zeros(3800)]).astype(np.float32)
    scan1 = np.column_stack([np.vstack([p1, ego.transform_from(ground)]), np.zeros(3800)]).astype(np.float32)
    prev = FrameInput(0, Dets.empty(), scan0, None)
    cur = FrameInput(1, Dets.empty(), scan1, ego)
    idx, box = in_box_points(scan0, box0[None])
    flow = IcpFlow().flow(prev, cur, idx, box, box0[None])
    assert set(idx.tolist()) == set(range(800))  # the car's points, no ground
    truth = p1[idx] - p0[idx]
    assert np.abs(flow - truth).max() < 0.03
