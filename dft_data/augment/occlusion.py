"""Occlusion-aware pasting through a spherical range image of the sensor.

Points fall into cells of ``az_deg`` (azimuth) x ``el_deg`` (elevation) seen from the sensor origin.
A pasted point is hidden when a scene point or a point of another pasted object in its cell is nearer
by more than ``tolerance``; a scene point is hidden when a visible pasted point in its cell is nearer by
more than ``tolerance``. Scene points never hide each other (the scan is already consistent).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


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
        col = int(np.floor((np.arctan2(y, x) + np.pi) / az_step))
        row = int(np.floor((np.arctan2(z, rho) + np.pi / 2) / el_step))
        keys[i] = col * n_el + row
        rng[i] = np.sqrt(rho * rho + z * z)
    return keys, rng


def range_cells(
    xyz: NDArray[np.floating], az_deg: float, el_deg: float
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Range-image cell keys (N,) and ranges (N,) of points (N, >=3) seen from the origin."""
    n_el = int(np.ceil(180.0 / el_deg)) + 1
    return _cells_kernel(np.asarray(xyz), float(np.deg2rad(az_deg)), float(np.deg2rad(el_deg)), n_el)


def _n_cells(az_deg: float, el_deg: float) -> int:
    return (int(np.ceil(360.0 / az_deg)) + 1) * (int(np.ceil(180.0 / el_deg)) + 1)


@numba.njit(cache=True)
def _scene_min_kernel(
    keys: NDArray[np.int64],
    ranges: NDArray[np.float64],
    active: NDArray[np.bool_],
    lut: NDArray[np.int32],
    out: NDArray[np.float64],
) -> None:
    for i in range(keys.shape[0]):
        if active[i]:
            u = lut[keys[i]]
            if u >= 0 and ranges[i] < out[u]:
                out[u] = ranges[i]


@numba.njit(cache=True)
def _scene_keep_kernel(
    keys: NDArray[np.int64],
    ranges: NDArray[np.float64],
    active: NDArray[np.bool_],
    lut: NDArray[np.int32],
    visible_min: NDArray[np.float64],
    tolerance: float,
) -> NDArray[np.bool_]:
    keep = np.zeros(keys.shape[0], dtype=np.bool_)
    for i in range(keys.shape[0]):
        if active[i]:
            u = lut[keys[i]]
            keep[i] = u < 0 or ranges[i] <= visible_min[u] + tolerance
    return keep


def occlusion_masks(
    scene_cells: tuple[NDArray[np.int64], NDArray[np.float64]],
    scene_active: NDArray[np.bool_],
    pasted_xyz: NDArray[np.floating],
    pasted_owner: NDArray[np.integer],
    az_deg: float = 0.2,
    el_deg: float = 0.45,
    tolerance: float = 0.2,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """:func:`occlusion_keep` for the scene points flagged ``scene_active`` (N,) among points whose
    :func:`range_cells` are ``scene_cells``; inactive points play no part and come back False."""
    ks, rs = scene_cells
    active = np.asarray(scene_active, dtype=bool)
    if len(pasted_xyz) == 0:
        return active.copy(), np.ones(0, dtype=bool)
    owner = np.asarray(pasted_owner, dtype=np.int64)
    kp, rp = range_cells(pasted_xyz, az_deg, el_deg)
    cells, cell_of_p = np.unique(kp, return_inverse=True)
    u = len(cells)
    lut = np.full(_n_cells(az_deg, el_deg), -1, dtype=np.int32)
    lut[cells] = np.arange(u, dtype=np.int32)
    scene_min = np.full(u, np.inf)
    _scene_min_kernel(ks, rs, active, lut, scene_min)

    # Nearest point per (cell, owner), then per cell the best and second-best owner.
    owners, owner_idx = np.unique(owner, return_inverse=True)
    comb = cell_of_p * len(owners) + owner_idx
    ucomb, comb_of_p = np.unique(comb, return_inverse=True)
    comb_min = np.full(len(ucomb), np.inf)
    np.minimum.at(comb_min, comb_of_p, rp)
    comb_cell = ucomb // len(owners)
    order = np.lexsort((comb_min, comb_cell))
    first = np.ones(len(order), dtype=bool)
    first[1:] = comb_cell[order][1:] != comb_cell[order][:-1]
    best = np.full(u, np.inf)
    best_comb = np.full(u, -1, dtype=np.int64)
    best[comb_cell[order][first]] = comb_min[order][first]
    best_comb[comb_cell[order][first]] = order[first]
    second = np.full(u, np.inf)
    is_second = np.zeros(len(order), dtype=bool)
    is_second[1:] = first[:-1] & ~first[1:]
    second[comb_cell[order][is_second]] = comb_min[order][is_second]

    own_best = best_comb[cell_of_p] == comb_of_p
    other = np.where(own_best, second[cell_of_p], best[cell_of_p])
    keep_pasted = rp <= np.minimum(scene_min[cell_of_p], other) + tolerance
    # Only visible pasted points hide the scene.
    visible_min = np.full(u, np.inf)
    np.minimum.at(visible_min, cell_of_p[keep_pasted], rp[keep_pasted])
    return _scene_keep_kernel(ks, rs, active, lut, visible_min, float(tolerance)), keep_pasted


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
    cells = range_cells(scene_xyz, az_deg, el_deg)
    return occlusion_masks(
        cells, np.ones(len(scene_xyz), dtype=bool), pasted_xyz, pasted_owner, az_deg, el_deg, tolerance
    )
