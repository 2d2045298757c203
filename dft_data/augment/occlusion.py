"""Occlusion-aware pasting through a spherical range image of the sensor.

Points fall into cells of ``az_deg`` (azimuth) x ``el_deg`` (elevation) seen from the sensor origin.
A pasted point is hidden when a scene point or a point of another pasted object in its cell is nearer
by more than ``tolerance``; a scene point is hidden when a visible pasted point in its cell is nearer by
more than ``tolerance``. Scene points never hide each other (the scan is already consistent).

Only the cells that hold a pasted point matter, so a scan's cells can be computed for the points in the
directions of the pasted points alone (:func:`near_cells`): a coarse table over cheap monotonic
stand-ins for azimuth (the "diamond angle", one division) and elevation (the slope z / rho) picks them
before the exact ``atan2`` cell of each, and the occlusion test then runs on those points only.
"""

from __future__ import annotations

import threading

import numba
import numpy as np
from numpy.typing import NDArray

# The sector table: _AZ_BINS bins of the diamond angle in [0, 4) by _EL_BINS bins of the elevation slope
# z / rho clipped to [-_SLOPE_MAX, _SLOPE_MAX].
_AZ_BINS = 1024
_EL_BINS = 128
_SLOPE_MAX = 1.0


@numba.njit(cache=True, inline="always")
def _diamond(x: float, y: float) -> float:
    """A pseudo-angle in [0, 4) increasing with the azimuth atan2(y, x) taken in [0, 2 pi)."""
    if y >= 0.0:
        if x >= 0.0:
            return y / (x + y) if x + y > 0.0 else 0.0
        return 1.0 - x / (y - x)
    if x < 0.0:
        return 2.0 - y / (-x - y)
    return 3.0 + x / (x - y)


@numba.njit(cache=True, inline="always")
def _az_bin(x: float, y: float) -> int:
    return min(int(_diamond(x, y) * (_AZ_BINS / 4.0)), _AZ_BINS - 1)


@numba.njit(cache=True, inline="always")
def _slope(z: float, rho: float) -> float:
    """z / rho, +-inf straight up / down, 0 at the origin."""
    if rho > 0.0:
        return z / rho
    return np.inf if z > 0.0 else (-np.inf if z < 0.0 else 0.0)


@numba.njit(cache=True, inline="always")
def _el_bin(slope: float) -> int:
    s = min(max(slope, -_SLOPE_MAX), _SLOPE_MAX)
    return min(int((s + _SLOPE_MAX) * (_EL_BINS / (2.0 * _SLOPE_MAX))), _EL_BINS - 1)


@numba.njit(cache=True)
def _sector_kernel(xyz: NDArray[np.floating], az_pad: int, el_pad: int) -> NDArray[np.bool_]:
    """The sector table (_AZ_BINS, _EL_BINS) of the bins within ``az_pad`` / ``el_pad`` bins of a bin
    holding a point of ``xyz`` (P, >=3); azimuth wraps, elevation does not. Each distinct seed bin stamps
    its rectangle once."""
    seeds = np.zeros((_AZ_BINS, _EL_BINS), dtype=np.bool_)
    table = np.zeros((_AZ_BINS, _EL_BINS), dtype=np.bool_)
    n_az = min(2 * az_pad + 1, _AZ_BINS)
    for i in range(xyz.shape[0]):
        x, y, z = float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2])
        a = _az_bin(x, y)
        e = _el_bin(_slope(z, np.sqrt(x * x + y * y)))
        if seeds[a, e]:
            continue
        seeds[a, e] = True
        lo, hi = max(e - el_pad, 0), min(e + el_pad, _EL_BINS - 1)
        for da in range(n_az):
            row = (a - az_pad + da) % _AZ_BINS
            for ee in range(lo, hi + 1):
                table[row, ee] = True
    return table


@numba.njit(cache=True, inline="always")
def _col(x: float, y: float, az_step: float) -> int:
    """Range-image column (azimuth cell) of the point (x, y, .)."""
    return int(np.floor((np.arctan2(y, x) + np.pi) / az_step))


@numba.njit(cache=True, inline="always")
def _row(z: float, rho: float, el_step: float) -> int:
    """Range-image row (elevation cell) of a point at height ``z`` and BEV distance ``rho``."""
    return int(np.floor((np.arctan2(z, rho) + np.pi / 2) / el_step))


@numba.njit(cache=True)
def _cells_kernel(
    xyz: NDArray[np.floating], az_step: float, el_step: float, n_el: int
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    n = xyz.shape[0]
    keys = np.empty(n, dtype=np.int64)
    rng = np.empty(n)
    for i in range(n):
        x, y, z = float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2])
        rho = np.sqrt(x * x + y * y)
        keys[i] = _col(x, y, az_step) * n_el + _row(z, rho, el_step)
        rng[i] = np.sqrt(rho * rho + z * z)
    return keys, rng


@numba.njit(cache=True)
def _column_slopes(
    keys: NDArray[np.int64], n_az: int, n_el: int, el_step: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per range-image column (n_az,), slopes z / rho bounding the rows of the cells ``keys`` in it with
    a row to spare either way (an empty interval, lo > hi, for columns without one)."""
    lo_row = np.full(n_az, n_el + 1, dtype=np.int64)
    hi_row = np.full(n_az, -2, dtype=np.int64)
    for k in keys:
        c, r = k // n_el, k % n_el
        lo_row[c] = min(lo_row[c], r)
        hi_row[c] = max(hi_row[c], r)
    lo = np.full(n_az, np.inf)
    hi = np.full(n_az, -np.inf)
    for c in range(n_az):
        if hi_row[c] < 0:
            continue
        a_lo = (lo_row[c] - 1) * el_step - np.pi / 2
        a_hi = (hi_row[c] + 2) * el_step - np.pi / 2
        lo[c] = np.tan(a_lo) if a_lo > -np.pi / 2 else -np.inf
        hi[c] = np.tan(a_hi) if a_hi < np.pi / 2 else np.inf
    return lo, hi


@numba.njit(cache=True)
def _near_cells_kernel(
    xyz: NDArray[np.floating],
    az_step: float,
    el_step: float,
    n_el: int,
    table: NDArray[np.bool_],
    slope_lo: NDArray[np.float64],
    slope_hi: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    n = xyz.shape[0]
    idx = np.empty(n, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    rng = np.empty(n)
    any_el = np.zeros(table.shape[0], dtype=np.bool_)  # azimuth bins with any marked elevation
    for a in range(table.shape[0]):
        for e in range(table.shape[1]):
            if table[a, e]:
                any_el[a] = True
                break
    m = 0
    for i in range(n):
        x, y, z = float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2])
        a = _az_bin(x, y)
        if not any_el[a]:
            continue
        rho = np.sqrt(x * x + y * y)
        s = _slope(z, rho)
        if not table[a, _el_bin(s)]:
            continue
        # The exact column, then the slope against the rows of that column's near cells.
        col = _col(x, y, az_step)
        if not slope_lo[col] <= s <= slope_hi[col]:
            continue
        idx[m] = i
        keys[m] = col * n_el + _row(z, rho, el_step)
        rng[m] = np.sqrt(rho * rho + z * z)
        m += 1
    return idx[:m], keys[:m], rng[:m]


def _n_el(el_deg: float) -> int:
    return int(np.ceil(180.0 / el_deg)) + 1


def _n_az(az_deg: float) -> int:
    return int(np.ceil(360.0 / az_deg)) + 1


def near_cells(
    xyz: NDArray[np.floating],
    az_deg: float,
    el_deg: float,
    near: NDArray[np.floating],
    near_keys: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The points of ``xyz`` (N, >=3) in a range-image column of a ``near`` point (P, >=3) and within
    about a row of that column's near cells (every point that shares a cell with one is among them), as
    ascending indices (M,) into ``xyz``, with their :func:`range_cells` keys (M,) and ranges (M,).
    ``near_keys`` (P,): the near points' :func:`range_cells` keys, when already known."""
    az, el = float(np.deg2rad(az_deg)), float(np.deg2rad(el_deg))
    near = np.asarray(near)
    if near_keys is None:
        near_keys = range_cells(near, az_deg, el_deg)[0]
    # The sector table skips most points before any atan2. Bins to cover 2 cells on either side: the
    # diamond angle grows at most 1 per radian, the slope at most 2 per radian where it is not clipped.
    az_pad = int(np.ceil(2.0 * az * _AZ_BINS / 4.0)) + 1
    el_pad = int(np.ceil(2.0 * el * 2.0 * _EL_BINS / (2.0 * _SLOPE_MAX))) + 1
    table = _sector_kernel(near, az_pad, el_pad)
    lo, hi = _column_slopes(np.asarray(near_keys, dtype=np.int64), _n_az(az_deg), _n_el(el_deg), el)
    return _near_cells_kernel(np.asarray(xyz), az, el, _n_el(el_deg), table, lo, hi)


def range_cells(
    xyz: NDArray[np.floating], az_deg: float, el_deg: float, near: NDArray[np.floating] | None = None
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Range-image cell keys (N,) and ranges (N,) of points (N, >=3) seen from the origin.

    With ``near`` (P, >=3): only the points :func:`near_cells` picks get theirs (among them every point
    that shares a cell with a ``near`` one); the others get key -1 and range inf.
    """
    pts = np.asarray(xyz)
    if near is None:
        return _cells_kernel(pts, float(np.deg2rad(az_deg)), float(np.deg2rad(el_deg)), _n_el(el_deg))
    idx, k, r = near_cells(pts, az_deg, el_deg, near)
    keys = np.full(len(pts), -1, dtype=np.int64)
    rng = np.full(len(pts), np.inf)
    keys[idx] = k
    rng[idx] = r
    return keys, rng


def _n_cells(az_deg: float, el_deg: float) -> int:
    return _n_az(az_deg) * _n_el(el_deg)


_SCRATCH = threading.local()


def _scratch_lut(n: int) -> NDArray[np.int32]:
    """A per-thread int32 buffer of at least ``n`` entries, kept between calls: a fresh one per call
    would fault in a page for every cell touched. Its contents are never relied on."""
    buf = getattr(_SCRATCH, "lut", None)
    if buf is None or len(buf) < n:
        buf = np.empty(n, dtype=np.int32)
        _SCRATCH.lut = buf
    return buf


@numba.njit(cache=True)
def _occlusion_kernel(
    ks: NDArray[np.int64],
    rs: NDArray[np.float64],
    active: NDArray[np.bool_],
    kp: NDArray[np.int64],
    rp: NDArray[np.float64],
    owner: NDArray[np.int64],
    pasted_active: NDArray[np.bool_],
    tolerance: float,
    lut: NDArray[np.int32],
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    p = kp.shape[0]
    n = ks.shape[0]
    # Compact ids of the pasted points' cells through a sparse set: lut[key] is valid only when it
    # points back at key, so ``lut`` (one entry a cell) may hold anything on entry.
    cells = np.empty(p, dtype=np.int64)
    cell_of = np.empty(p, dtype=np.int64)
    u = 0
    for i in range(p):
        k = kp[i]
        v = lut[k]
        if v < 0 or v >= u or cells[v] != k:
            lut[k] = u
            cells[u] = k
            v = u
            u += 1
        cell_of[i] = v
    scene_min = np.full(u, np.inf)
    for i in range(n):
        k = ks[i]
        if active[i] and k >= 0:
            v = lut[k]
            if 0 <= v < u and cells[v] == k and rs[i] < scene_min[v]:
                scene_min[v] = rs[i]
    # Per cell: the nearest pasted point, its owner, and the nearest point of any other owner.
    best = np.full(u, np.inf)
    second = np.full(u, np.inf)
    best_owner = np.full(u, -1, dtype=np.int64)
    for i in range(p):
        if not pasted_active[i]:
            continue
        v, o, r = cell_of[i], owner[i], rp[i]
        if o == best_owner[v]:
            best[v] = min(best[v], r)
        elif r < best[v]:
            second[v] = best[v]
            best[v] = r
            best_owner[v] = o
        elif r < second[v]:
            second[v] = r
    keep_p = np.zeros(p, dtype=np.bool_)
    visible_min = np.full(u, np.inf)
    for i in range(p):
        if not pasted_active[i]:
            continue
        v = cell_of[i]
        other = second[v] if owner[i] == best_owner[v] else best[v]
        keep = rp[i] <= min(scene_min[v], other) + tolerance
        keep_p[i] = keep
        if keep and rp[i] < visible_min[v]:
            visible_min[v] = rp[i]
    keep_s = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        if active[i]:
            k = ks[i]
            keep_s[i] = True
            if k >= 0:
                v = lut[k]
                if 0 <= v < u and cells[v] == k:
                    keep_s[i] = rs[i] <= visible_min[v] + tolerance
    return keep_s, keep_p


def occlusion_masks(
    scene_cells: tuple[NDArray[np.int64], NDArray[np.float64]],
    scene_active: NDArray[np.bool_],
    pasted_cells: tuple[NDArray[np.int64], NDArray[np.float64]],
    pasted_owner: NDArray[np.integer],
    pasted_active: NDArray[np.bool_] | None = None,
    az_deg: float = 0.2,
    el_deg: float = 0.45,
    tolerance: float = 0.2,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """:func:`occlusion_keep` from :func:`range_cells` (computed with these ``az_deg`` / ``el_deg``) of
    the scene (N,) (key -1: in no cell of a pasted point; or the keys and ranges of the scene points
    :func:`near_cells` picks, any subset that holds every scene point in a pasted point's cell) and of
    the pasted points (P,), for the scene
    points flagged ``scene_active`` (N,) and the pasted points flagged ``pasted_active`` (P,) (all when
    None); inactive points play no part and come back False."""
    ks, rs = scene_cells
    kp, rp = pasted_cells
    active = np.asarray(scene_active, dtype=bool)
    if len(kp) == 0:
        return active.copy(), np.ones(0, dtype=bool)
    p_active = np.ones(len(kp), dtype=bool) if pasted_active is None else np.asarray(pasted_active, bool)
    return _occlusion_kernel(
        np.ascontiguousarray(ks, dtype=np.int64),
        np.ascontiguousarray(rs, dtype=np.float64),
        active,
        np.ascontiguousarray(kp, dtype=np.int64),
        np.ascontiguousarray(rp, dtype=np.float64),
        np.ascontiguousarray(pasted_owner, dtype=np.int64),
        p_active,
        float(tolerance),
        _scratch_lut(_n_cells(az_deg, el_deg)),
    )


def occlusion_keep(
    scene_xyz: NDArray[np.floating],
    pasted_xyz: NDArray[np.floating],
    pasted_owner: NDArray[np.integer],
    az_deg: float = 0.2,
    el_deg: float = 0.45,
    tolerance: float = 0.2,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Visibility masks ``(keep_scene (N,), keep_pasted (P,))`` of scene points (N, >=3) and pasted
    points (P, >=3) owned by pasted objects ``pasted_owner`` (P,) (any distinct integers), sensor frame."""
    pasted = range_cells(pasted_xyz, az_deg, el_deg)
    idx, keys, ranges = near_cells(scene_xyz, az_deg, el_deg, pasted_xyz, pasted[0])
    keep_near, keep_p = occlusion_masks(
        (keys, ranges), np.ones(len(idx), dtype=bool), pasted, pasted_owner, None, az_deg, el_deg, tolerance
    )
    keep_s = np.ones(len(scene_xyz), dtype=bool)
    keep_s[idx] = keep_near
    return keep_s, keep_p
