"""The Munkres (Hungarian) assignment exactly as the KITTI tracking devkit runs it (numba).

The KITTI devkit, and AB3DMOT's ``scripts/KITTI/evaluate.py`` with it, assigns ground truth to tracker boxes
with Brian Clapper's ``munkres`` module (v1.0.5.4) on a float cost matrix with 1e9 for pairs below the
overlap threshold. The optimum is not always unique (tied or 1e9-rounded costs), and which optimum comes
out depends on that implementation's steps and scan order. This is our own numba implementation of the
same algorithm with the same choices, so the same pairs come out bit for bit:

- the matrix is padded with zeros to n x n, n = max(rows, cols);
- step 1 subtracts each row's minimum; step 2 stars the first zero (row-major) in an unstarred row / column;
- the zero search of step 4 returns the *last* uncovered zero of the *first* row that has one;
- star / prime look-ups take the first match; step 6 adds the smallest uncovered value to covered rows,
  then subtracts it from uncovered columns (two float operations, in that order);
- the result is the starred cells inside the original rows and columns, row-major.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

_BIG = 9223372036854775807.0  # the module's sys.maxsize start value for the smallest-uncovered search


@numba.njit(cache=True)
def _find_a_zero(c: NDArray[np.float64], row_cov: NDArray[np.bool_], col_cov: NDArray[np.bool_]) -> tuple:
    n = c.shape[0]
    for i in range(n):
        found = -1
        if row_cov[i]:
            continue
        for j in range(n):
            if c[i, j] == 0.0 and not col_cov[j]:
                found = j
        if found >= 0:
            return i, found
    return -1, -1


@numba.njit(cache=True)
def munkres_into(cost: NDArray[np.float64], out_rows: NDArray[np.int64], out_cols: NDArray[np.int64]) -> int:
    """Assign the rows of ``cost`` (R, C) to its columns; writes the pairs (row-major) into ``out_rows`` /
    ``out_cols`` (each at least min(R, C) long) and returns their number (min(R, C); 0 if R or C is 0)."""
    r, k = cost.shape
    if r == 0 or k == 0:
        return 0
    n = max(r, k)
    c = np.zeros((n, n))
    c[:r, :k] = cost
    marked = np.zeros((n, n), dtype=np.int8)
    row_cov = np.zeros(n, dtype=np.bool_)
    col_cov = np.zeros(n, dtype=np.bool_)
    path = np.zeros((2 * n + 1, 2), dtype=np.int64)
    for i in range(n):  # step 1
        m = c[i, 0]
        for j in range(1, n):
            if c[i, j] < m:
                m = c[i, j]
        for j in range(n):
            c[i, j] -= m
    for i in range(n):  # step 2
        for j in range(n):
            if c[i, j] == 0.0 and not col_cov[j] and not row_cov[i]:
                marked[i, j] = 1
                col_cov[j] = True
                row_cov[i] = True
    row_cov[:] = False
    col_cov[:] = False
    step = 3
    z0_r, z0_c = 0, 0
    while True:
        if step == 3:
            count = 0
            for i in range(n):
                for j in range(n):
                    if marked[i, j] == 1:
                        col_cov[j] = True
                        count += 1
            if count >= n:
                break
            step = 4
        elif step == 4:
            while True:
                row, col = _find_a_zero(c, row_cov, col_cov)
                if row < 0:
                    step = 6
                    break
                marked[row, col] = 2
                star = -1
                for j in range(n):
                    if marked[row, j] == 1:
                        star = j
                        break
                if star >= 0:
                    row_cov[row] = True
                    col_cov[star] = False
                else:
                    z0_r, z0_c = row, col
                    step = 5
                    break
        elif step == 5:
            cnt = 0
            path[0, 0] = z0_r
            path[0, 1] = z0_c
            while True:
                srow = -1
                for i in range(n):
                    if marked[i, path[cnt, 1]] == 1:
                        srow = i
                        break
                if srow < 0:
                    break
                cnt += 1
                path[cnt, 0] = srow
                path[cnt, 1] = path[cnt - 1, 1]
                pcol = -1
                for j in range(n):
                    if marked[path[cnt, 0], j] == 2:
                        pcol = j
                        break
                cnt += 1
                path[cnt, 0] = path[cnt - 1, 0]
                path[cnt, 1] = pcol
            for i in range(cnt + 1):
                if marked[path[i, 0], path[i, 1]] == 1:
                    marked[path[i, 0], path[i, 1]] = 0
                else:
                    marked[path[i, 0], path[i, 1]] = 1
            row_cov[:] = False
            col_cov[:] = False
            for i in range(n):
                for j in range(n):
                    if marked[i, j] == 2:
                        marked[i, j] = 0
            step = 3
        else:  # step 6
            m = _BIG
            for i in range(n):
                for j in range(n):
                    if not row_cov[i] and not col_cov[j] and m > c[i, j]:
                        m = c[i, j]
            for i in range(n):
                for j in range(n):
                    if row_cov[i]:
                        c[i, j] += m
                    if not col_cov[j]:
                        c[i, j] -= m
            step = 4
    out = 0
    for i in range(r):
        for j in range(k):
            if marked[i, j] == 1:
                out_rows[out] = i
                out_cols[out] = j
                out += 1
    return out


def munkres(cost: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The devkit's assignment of a cost matrix (R, C) (2D): (rows, cols) of its pairs, row-major."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    m = min(cost.shape)
    rows, cols = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    n = munkres_into(cost, rows, cols)
    return rows[:n], cols[:n]
