"""Per-rectangle point bins and the binned points-in-boxes: against brute force and points_in_boxes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.geometry import bev_corners, points_in_boxes
from dft_data.geometry.rect_bins import points_in_boxes_binned, rect_bins


def _bins_list(starts: np.ndarray, members: np.ndarray) -> list[np.ndarray]:
    return [members[starts[r] : starts[r + 1]] for r in range(len(starts) - 1)]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 9), st.sampled_from([0.3, 1.0, 2.5]), st.booleans())
def test_rect_bins_hold_every_point_inside(seed: int, m: int, cell: float, far: bool) -> None:
    rng = np.random.default_rng(seed)
    spread = 5000.0 if far else 20.0  # far: the cells coarsen so the grid stays small
    lo = rng.uniform(-spread, spread, (m, 2))
    hi = lo + rng.uniform(0.0, 6.0, (m, 2)) * (rng.random((m, 1)) > 0.2)  # some rectangles are points
    pts = rng.uniform(-spread - 5, spread + 5, (2000, 3)).astype(np.float32)
    # Points on the corners and edges of every rectangle, and inside each.
    edge = np.concatenate([lo, hi, np.column_stack([lo[:, 0], hi[:, 1]]), (lo + hi) / 2])
    pts = np.vstack([pts, np.column_stack([edge, np.zeros(len(edge))]).astype(np.float32)])
    starts, members = rect_bins(pts, lo, hi, cell)
    assert starts.shape == (m + 1,) and starts[0] == 0 and starts[-1] == len(members)
    p = pts[:, :2].astype(np.float64)
    for r, got in enumerate(_bins_list(starts, members)):
        assert len(np.unique(got)) == len(got)
        inside = np.flatnonzero(((p >= lo[r]) & (p <= hi[r])).all(axis=1))
        assert np.isin(inside, got).all()


def test_rect_bins_empty_and_hand_case() -> None:
    starts, members = rect_bins(np.zeros((0, 3)), np.zeros((2, 2)), np.ones((2, 2)))
    assert starts.tolist() == [0, 0, 0] and len(members) == 0
    starts, members = rect_bins(np.zeros((4, 3)), np.zeros((0, 2)), np.zeros((0, 2)))
    assert starts.tolist() == [0] and len(members) == 0
    pts = np.array([[0.5, 0.5, 0], [3.5, 0.5, 0], [9.0, 9.0, 0]])
    starts, members = rect_bins(pts, np.array([[0.0, 0.0], [3.0, 0.0]]), np.array([[0.9, 0.9], [3.9, 0.9]]))
    assert [sorted(b.tolist()) for b in _bins_list(starts, members)] == [[0], [1]]


def _box_squares(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])[:, None] + 1e-6
    return boxes[:, :2] - r, boxes[:, :2] + r


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 12), st.booleans())
def test_binned_equals_points_in_boxes(seed: int, m: int, float32: bool) -> None:
    """Crowded, overlapping boxes (so points fall in several and the deepest-box rule decides), points
    on their corners and faces too."""
    rng = np.random.default_rng(seed)
    centres, sizes = rng.uniform(-4, 4, (m, 2)), rng.uniform(0.3, 5, (m, 3))
    boxes = np.column_stack([centres, rng.uniform(-1, 1, m), sizes, rng.uniform(-3, 3, m)])
    pts = rng.uniform(-8, 8, (3000, 3))
    corners = bev_corners(boxes).reshape(-1, 2)
    pts = np.vstack([pts, np.column_stack([corners, np.repeat(boxes[:, 2], 4)]), boxes[:, :3]])
    pts = pts.astype(np.float32) if float32 else pts
    got = points_in_boxes_binned(pts, boxes, *rect_bins(pts, *_box_squares(boxes)))
    want = points_in_boxes(pts, boxes)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)
    assert (want >= 0).sum() > 0


def test_binned_on_a_superset_and_bad_bins() -> None:
    rng = np.random.default_rng(3)
    boxes = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.3], [1.0, 0.5, 0.0, 2.0, 2.0, 2.0, 1.0]])
    pts = rng.uniform(-3, 3, (500, 3))
    everyone = np.arange(len(pts))
    starts = np.array([0, len(pts), 2 * len(pts)])
    got = points_in_boxes_binned(pts, boxes, starts, np.concatenate([everyone, everyone]))
    np.testing.assert_array_equal(got, points_in_boxes(pts, boxes))
    assert (points_in_boxes_binned(pts, np.zeros((0, 7)), np.array([0]), everyone[:0]) == -1).all()
    with pytest.raises(ValueError, match="starts"):
        points_in_boxes_binned(pts, boxes, np.array([0, 3]), everyone[:3])
