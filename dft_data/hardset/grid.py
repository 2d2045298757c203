"""A conservative broad phase for points near boxes: a BEV occupancy grid of the boxes' bounding rectangles.

Moving a few objects touches a few percent of a scan; this finds that few percent in one pass over the
float32 scan (numba), so the exact test (:func:`dft_data.geometry.points_in_boxes`) runs on it alone.
Every point inside a box (in BEV) is flagged; points of cells the rectangles only graze are flagged too.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import bev_corners

DEFAULT_CELL = 0.5  # m


def occupancy(
    boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> tuple[NDArray[np.bool_], float, float]:
    """BEV grid (NX, NY) of cells touched by the boxes' (M, 7) axis-aligned bounding rectangles, padded by
    one cell on every side, with the lidar x, y of cell (0, 0)'s corner."""
    corners = bev_corners(boxes)  # (M, 4, 2)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    x0, y0 = lo[:, 0].min() - 2 * cell, lo[:, 1].min() - 2 * cell
    i0 = np.floor((lo - [x0, y0]) / cell).astype(np.int64) - 1
    i1 = np.floor((hi - [x0, y0]) / cell).astype(np.int64) + 1
    grid = np.zeros((int(i1[:, 0].max()) + 2, int(i1[:, 1].max()) + 2), dtype=bool)
    for (a, b), (c, d) in zip(i0, i1, strict=True):
        grid[a : c + 1, b : d + 1] = True
    return grid, float(x0), float(y0)


@numba.njit(cache=True)
def _near_kernel(
    pts: NDArray[np.float32], grid: NDArray[np.bool_], x0: float, y0: float, inv_cell: float
) -> NDArray[np.bool_]:
    n = pts.shape[0]
    nx, ny = grid.shape
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        u = (pts[i, 0] - x0) * inv_cell
        v = (pts[i, 1] - y0) * inv_cell
        if u >= 0.0 and v >= 0.0 and u < nx and v < ny:
            out[i] = grid[int(u), int(v)]
    return out


def near_boxes(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.bool_]:
    """(N,) True for the points (N, >=2, lidar frame) in a grid cell touched by a box (M, 7); a superset of
    the points inside the boxes."""
    pts = np.asarray(points)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    grid, x0, y0 = occupancy(boxes, cell)
    return _near_kernel(pts, grid, x0, y0, 1.0 / cell)


@numba.njit(cache=True)
def _near_index_kernel(
    pts: NDArray[np.float32], grid: NDArray[np.bool_], x0: float, y0: float, inv_cell: float
) -> NDArray[np.int64]:
    n = pts.shape[0]
    nx, ny = grid.shape
    out = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        u = (pts[i, 0] - x0) * inv_cell
        v = (pts[i, 1] - y0) * inv_cell
        if u >= 0.0 and v >= 0.0 and u < nx and v < ny and grid[int(u), int(v)]:
            out[k] = i
            k += 1
    return out[:k]


def near_indices(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.int64]:
    """Ascending indices of the points :func:`near_boxes` flags (``flatnonzero`` of it, in one pass)."""
    pts = np.asarray(points)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    grid, x0, y0 = occupancy(boxes, cell)
    return _near_index_kernel(pts, grid, x0, y0, 1.0 / cell)


def near_boxes_reference(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.bool_]:
    """Numpy reference of :func:`near_boxes` (the same grid, looked up by broadcasting)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    grid, x0, y0 = occupancy(boxes, cell)
    u = (pts[:, 0] - x0) * (1.0 / cell)
    v = (pts[:, 1] - y0) * (1.0 / cell)
    inside = (u >= 0) & (v >= 0) & (u < grid.shape[0]) & (v < grid.shape[1])
    out = np.zeros(len(pts), dtype=bool)
    out[inside] = grid[u[inside].astype(np.int64), v[inside].astype(np.int64)]
    return out
