"""Points binned per BEV rectangle: for each of M axis-aligned rectangles, the points of the grid cells it
touches (a superset of the points inside it), found in one numba pass over the scan.

Many small objects each meet a few percent of a scan; with these per-rectangle lists an exact per-object
test (:func:`points_in_boxes_binned`, a ground disk) reads its own candidates instead of every flagged
point against every object.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.geometry.boxes import _points_in_boxes_kernel, as_boxes


@numba.njit(cache=True)
def _rect_bins_kernel(
    pts: NDArray[np.floating],
    first: NDArray[np.int64],
    last: NDArray[np.int64],
    x0: float,
    y0: float,
    per_cell: float,
    nx: int,
    ny: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    grid = np.zeros((nx, ny), dtype=np.bool_)
    m = first.shape[0]
    for r in range(m):
        grid[first[r, 0] : last[r, 0] + 1, first[r, 1] : last[r, 1] + 1] = True
    n = pts.shape[0]
    flagged = np.empty(n, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    c = 0
    for i in range(n):
        u = (pts[i, 0] - x0) * per_cell
        v = (pts[i, 1] - y0) * per_cell
        if u >= 0.0 and v >= 0.0 and u < nx and v < ny and grid[int(u), int(v)]:
            flagged[c] = i
            cell_of[c] = int(u) * ny + int(v)
            c += 1
    # Counting sort of the flagged points by cell (stable: ascending index within a cell).
    cstart = np.zeros(nx * ny + 1, dtype=np.int64)
    for k in range(c):
        cstart[cell_of[k] + 1] += 1
    for q in range(nx * ny):
        cstart[q + 1] += cstart[q]
    pos = cstart[:-1].copy()
    by_cell = np.empty(c, dtype=np.int64)
    for k in range(c):
        by_cell[pos[cell_of[k]]] = flagged[k]
        pos[cell_of[k]] += 1
    # A rectangle's cells with one x index are consecutive in the cell order: one slice each.
    starts = np.zeros(m + 1, dtype=np.int64)
    for r in range(m):
        t = 0
        for a in range(first[r, 0], last[r, 0] + 1):
            t += cstart[a * ny + last[r, 1] + 1] - cstart[a * ny + first[r, 1]]
        starts[r + 1] = starts[r] + t
    members = np.empty(starts[m], dtype=np.int64)
    for r in range(m):
        k = starts[r]
        for a in range(first[r, 0], last[r, 0] + 1):
            lo, hi = cstart[a * ny + first[r, 1]], cstart[a * ny + last[r, 1] + 1]
            members[k : k + hi - lo] = by_cell[lo:hi]
            k += hi - lo
    return starts, members


def rect_bins(
    points: NDArray[np.floating], lo: NDArray[np.floating], hi: NDArray[np.floating], cell: float = 1.0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For M rectangles ``lo`` .. ``hi`` (M, 2, x y), the points (N, >=2) of the ``cell`` (m) grid cells
    each touches: rectangle r's are ``members[starts[r]:starts[r + 1]]`` (indices into ``points``, each
    at most once per rectangle, ascending within a cell), ``starts`` (M + 1,). Every point with
    ``lo <= p <= hi`` is among its rectangle's."""
    pts = np.asarray(points)
    lo = np.asarray(lo, dtype=np.float64).reshape(-1, 2)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1, 2)
    if len(lo) == 0 or len(pts) == 0:
        return np.zeros(len(lo) + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    origin = lo.min(axis=0)
    # Far-flung rectangles get coarser cells, so the grid stays small.
    cell = max(float(cell), float((hi.max(axis=0) - origin).max()) / 512.0)
    # The points' cells use the same monotonic map (a product, cheaper than a division), so a point
    # between lo and hi lands between their cells.
    per_cell = 1.0 / cell
    first = np.floor((lo - origin) * per_cell).astype(np.int64)
    last = np.floor((hi - origin) * per_cell).astype(np.int64)
    nx, ny = (int(s) for s in last.max(axis=0) + 1)
    return _rect_bins_kernel(pts, first, last, float(origin[0]), float(origin[1]), per_cell, nx, ny)


@numba.njit(cache=True)
def _binned_kernel(
    pts: NDArray[np.floating],
    boxes: NDArray[np.float64],
    starts: NDArray[np.int64],
    members: NDArray[np.int64],
) -> NDArray[np.int32]:
    n = pts.shape[0]
    out = np.full(n, -1, dtype=np.int32)
    clash = np.zeros(n, dtype=np.bool_)
    n_clash = 0
    for j in range(boxes.shape[0]):
        s, e = starts[j], starts[j + 1]
        cand = np.empty((e - s, 3))
        for k in range(e - s):
            i = members[s + k]
            cand[k, 0], cand[k, 1], cand[k, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
        inside = _points_in_boxes_kernel(cand, boxes[j : j + 1], 0.0)
        for k in range(e - s):
            if inside[k] == 0:
                i = members[s + k]
                if out[i] >= 0 and not clash[i]:
                    clash[i] = True
                    n_clash += 1
                out[i] = j
    if n_clash:
        # Points inside several boxes: the full rule (deepest box, ties to the lower index) on all boxes.
        which = np.flatnonzero(clash)
        cand = np.empty((n_clash, 3))
        for k in range(n_clash):
            i = which[k]
            cand[k, 0], cand[k, 1], cand[k, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
        best = _points_in_boxes_kernel(cand, boxes, 0.0)
        for k in range(n_clash):
            out[which[k]] = best[k]
    return out


def points_in_boxes_binned(
    points: NDArray[np.floating],
    boxes: NDArray[np.floating],
    starts: NDArray[np.int64],
    members: NDArray[np.int64],
) -> NDArray[np.int32]:
    """:func:`dft_data.geometry.points_in_boxes` (margin 0) of points (N, >=3) in boxes (M, 7), given
    for each box a superset of the points inside it (``members[starts[j]:starts[j + 1]]``, e.g. the
    :func:`rect_bins` of the boxes' BEV bounding squares, each point at most once per box): the same
    (N,) int32, bit for bit, as each point's answer depends on it and the boxes holding it alone."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got {pts.shape}")
    b = np.ascontiguousarray(as_boxes(boxes)) if len(boxes) else np.zeros((0, 7))
    if len(starts) != len(b) + 1:
        raise ValueError("starts must have one entry per box and one more")
    if pts.shape[0] == 0 or b.shape[0] == 0:
        return np.full(pts.shape[0], -1, dtype=np.int32)
    return _binned_kernel(pts, b, np.asarray(starts, dtype=np.int64), np.asarray(members, dtype=np.int64))
