"""A conservative broad phase for points near boxes: a BEV occupancy grid of the boxes' bounding rectangles.

Moving a few objects touches a few percent of a scan; this finds that few percent in one pass over the
float32 scan (numba), so the exact test (:func:`dft_data.geometry.points_in_boxes`) runs on it alone.
Every point inside a box (in BEV) is flagged; points of cells the rectangles only graze are flagged too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import bev_corners
from dft_data.geometry.bev_grid import grid_indices, grid_lookup, rect_grid

DEFAULT_CELL = 0.5  # m


def occupancy(
    boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> tuple[NDArray[np.bool_], float, float]:
    """BEV grid (NX, NY) of cells touched by the boxes' (M, 7) axis-aligned bounding rectangles, padded by
    one cell on every side, with the lidar x, y of cell (0, 0)'s corner."""
    corners = bev_corners(boxes)  # (M, 4, 2)
    return rect_grid(corners.min(axis=1), corners.max(axis=1), cell, pad=1)


def near_boxes(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.bool_]:
    """(N,) True for the points (N, >=2, lidar frame) in a grid cell touched by a box (M, 7); a superset of
    the points inside the boxes."""
    pts = np.asarray(points)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    grid, x0, y0 = occupancy(boxes, cell)
    return grid_lookup(pts, grid, x0, y0, float(cell))


def near_indices(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.int64]:
    """Ascending indices of the points :func:`near_boxes` flags (``flatnonzero`` of it, in one pass)."""
    pts = np.asarray(points)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    grid, x0, y0 = occupancy(boxes, cell)
    return grid_indices(pts, grid, x0, y0, float(cell))


def near_boxes_reference(
    points: NDArray[np.floating], boxes: NDArray[np.floating], cell: float = DEFAULT_CELL
) -> NDArray[np.bool_]:
    """Numpy reference of :func:`near_boxes` (the same grid, looked up by broadcasting)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    grid, x0, y0 = occupancy(boxes, cell)
    u = (pts[:, 0] - x0) / cell
    v = (pts[:, 1] - y0) / cell
    inside = (u >= 0) & (v >= 0) & (u < grid.shape[0]) & (v < grid.shape[1])
    out = np.zeros(len(pts), dtype=bool)
    out[inside] = grid[u[inside].astype(np.int64), v[inside].astype(np.int64)]
    return out
