"""A BEV occupancy grid of axis-aligned rectangles: a conservative broad phase for points near objects.

:func:`rect_grid` marks the cells the rectangles touch; :func:`grid_lookup` / :func:`grid_indices` flag
the points (N, >=2) in a marked cell, in one numba pass, so an exact test runs on those points alone.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


def rect_grid(
    lo: NDArray[np.floating], hi: NDArray[np.floating], cell: float, pad: int = 0
) -> tuple[NDArray[np.bool_], float, float]:
    """BEV grid (NX, NY) of the cells (``cell`` m) touched by the rectangles ``lo`` .. ``hi`` (M, 2, x y),
    each grown by ``pad`` cells on every side, with the x, y of cell (0, 0)'s corner; ``pad`` more empty
    cells border the grid. M >= 1."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    origin = lo.min(axis=0) - 2 * pad * cell
    first = np.floor((lo - origin) / cell).astype(np.int64) - pad
    last = np.floor((hi - origin) / cell).astype(np.int64) + pad
    shape = last.max(axis=0) + 1 + pad
    grid = np.zeros((int(shape[0]), int(shape[1])), dtype=bool)
    for (a, b), (c, d) in zip(first, last, strict=True):
        grid[a : c + 1, b : d + 1] = True
    return grid, float(origin[0]), float(origin[1])


@numba.njit(cache=True)
def grid_lookup(
    pts: NDArray[np.floating], grid: NDArray[np.bool_], x0: float, y0: float, cell: float
) -> NDArray[np.bool_]:
    """(N,) True for the points (N, >=2) in a marked cell of ``grid`` (corner ``x0``, ``y0``)."""
    n = pts.shape[0]
    nx, ny = grid.shape
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        u = (pts[i, 0] - x0) / cell
        v = (pts[i, 1] - y0) / cell
        if u >= 0.0 and v >= 0.0 and u < nx and v < ny:
            out[i] = grid[int(u), int(v)]
    return out


@numba.njit(cache=True)
def grid_indices(
    pts: NDArray[np.floating], grid: NDArray[np.bool_], x0: float, y0: float, cell: float
) -> NDArray[np.int64]:
    """Ascending indices of the points :func:`grid_lookup` flags (its ``flatnonzero``, in one pass)."""
    n = pts.shape[0]
    nx, ny = grid.shape
    out = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        u = (pts[i, 0] - x0) / cell
        v = (pts[i, 1] - y0) / cell
        if u >= 0.0 and v >= 0.0 and u < nx and v < ny and grid[int(u), int(v)]:
            out[k] = i
            k += 1
    return out[:k]
