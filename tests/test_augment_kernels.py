"""The augmentation's numba kernels against plain numpy: compaction, the global map, the sector table,
the scene points near pasted ones in the range image, and per-object bins."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.augment.global_steps import _map_xyz
from dft_data.augment.gt_sampling import _keep_append, disk_bins, ground_heights, take_bins
from dft_data.augment.occlusion import (
    _AZ_BINS,
    _EL_BINS,
    _az_bin,
    _el_bin,
    _sector_kernel,
    _slope,
    near_cells,
    occlusion_masks,
    range_cells,
)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(), (1,), (3,), (4,), (5,)]), st.sampled_from("?ifd"))
def test_keep_append_is_concatenate(seed: int, tail: tuple[int, ...], code: str) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 300)) if seed % 4 else 0
    base = (rng.normal(size=(n, *tail)) * 100).astype(code)
    new = (rng.normal(size=(int(rng.integers(0, 20)), *tail)) * 100).astype(code)
    keep = rng.random(n) < rng.random()
    got = _keep_append(base, keep, new)
    want = np.concatenate([base[keep], new])
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([3, 4, 5]))
def test_map_xyz_is_the_float64_product(seed: int, c: int) -> None:
    """Bit for bit the float64 sums ``a_r0 x + a_r1 y + a_r2 z`` rounded to float32, other columns kept."""
    rng = np.random.default_rng(seed)
    src = (rng.normal(size=(int(rng.integers(0, 500)), c)) * 50).astype(np.float32)
    a = rng.normal(size=(3, 3))
    x, y, z = (src[:, j].astype(np.float64) for j in range(3))
    want = src.copy()
    for r in range(3):
        want[:, r] = (a[r, 0] * x + a[r, 1] * y + a[r, 2] * z).astype(np.float32)
    assert _map_xyz(src, a).tobytes() == want.tobytes()


def _sector_reference(xyz: np.ndarray, az_pad: int, el_pad: int) -> np.ndarray:
    """The bins of the points dilated by az_pad (cyclically) and el_pad (clipped), with numpy."""
    seeds = np.zeros((_AZ_BINS, _EL_BINS), dtype=bool)
    for x, y, z in np.asarray(xyz, dtype=np.float64)[:, :3]:
        seeds[_az_bin(x, y), _el_bin(_slope(z, np.hypot(x, y)))] = True
    by_el = np.zeros_like(seeds)
    for d in range(-min(el_pad, _EL_BINS - 1), min(el_pad, _EL_BINS - 1) + 1):
        lo, hi = max(d, 0), _EL_BINS + min(d, 0)
        by_el[:, lo:hi] |= seeds[:, lo - d : hi - d]
    out = np.zeros_like(seeds)
    for d in range(-min(az_pad, _AZ_BINS), min(az_pad, _AZ_BINS) + 1):
        out |= np.roll(by_el, d, axis=0)
    return out


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(0, 0), (3, 4), (10, 7), (600, 200)]))
def test_sector_table_matches_dilation(seed: int, pads: tuple[int, int]) -> None:
    rng = np.random.default_rng(seed)
    xyz = np.vstack([rng.normal(size=(60, 3)) * 20, [[0.0, 0.0, 1.0], [-5.0, 0.0, 0.0], [-5.0, -1e-9, 0.0]]])
    np.testing.assert_array_equal(_sector_kernel(xyz, *pads), _sector_reference(xyz, *pads))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(0.2, 0.45), (1.0, 2.0), (7.0, 9.0)]))
def test_near_cells_pick_every_shared_cell(seed: int, cells: tuple[float, float]) -> None:
    """Near points crowded across the +-180 deg seam, straight up and down, and at steep elevations,
    so that columns hold rows far apart; every scene point in a near point's cell must be picked, with
    the key and range of :func:`range_cells`."""
    rng = np.random.default_rng(seed)
    az, el = cells
    d = rng.uniform(1, 60, 400)
    a = np.pi + rng.normal(0, 0.05, 400)
    e = rng.choice([-1.2, -0.1, 0.0, 0.3, 1.4], 400) + rng.normal(0, 0.05, 400)
    scene = np.column_stack([d * np.cos(e) * np.cos(a), d * np.cos(e) * np.sin(a), d * np.sin(e)])
    scene = np.vstack([scene, rng.uniform(-60, 60, (300, 3)), [[0, 0, 3.0], [0, 0, -3.0], [0, 0, 0]]])
    near = scene[rng.random(len(scene)) < 0.1] * rng.uniform(0.8, 1.2)
    near = np.vstack([near, [[0, 0, 5.0], [0, 0, 0]]])
    idx, keys, ranges = near_cells(scene, az, el, near)
    all_keys, all_r = range_cells(scene, az, el)
    assert (np.diff(idx) > 0).all()
    np.testing.assert_array_equal(keys, all_keys[idx])
    np.testing.assert_array_equal(ranges, all_r[idx])
    shared = np.flatnonzero(np.isin(all_keys, range_cells(near, az, el)[0]))
    assert np.isin(shared, idx).all()
    again = near_cells(scene, az, el, near, range_cells(near, az, el)[0])
    for x, y in zip(again, (idx, keys, ranges), strict=True):
        np.testing.assert_array_equal(x, y)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_occlusion_on_the_near_cells_alone(seed: int) -> None:
    """The occlusion masks computed on the near cells only equal those on the whole scene (keys -1
    elsewhere), for any active flags: how the sampler runs it."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.1, 0.1, 700)
    e = rng.uniform(-0.1, 0.05, 700)
    d = rng.uniform(3, 60, 700)
    xyz = np.column_stack([d * np.cos(e) * np.cos(a), d * np.cos(e) * np.sin(a), d * np.sin(e)])
    scene, pasted = xyz[:500], xyz[500:]
    scene = np.vstack([scene, rng.uniform(-60, 60, (200, 3))])
    owner = rng.integers(0, 4, len(pasted))
    active = rng.random(len(scene)) < 0.8
    p_active = rng.random(len(pasted)) < 0.9
    pasted_cells = range_cells(pasted, 0.2, 0.45)
    full = occlusion_masks(range_cells(scene, 0.2, 0.45, near=pasted), active, pasted_cells, owner, p_active)
    idx, keys, ranges = near_cells(scene, 0.2, 0.45, pasted)
    sub_s, sub_p = occlusion_masks((keys, ranges), active[idx], pasted_cells, owner, p_active)
    keep_s = active.copy()
    keep_s[idx] = sub_s
    np.testing.assert_array_equal(keep_s, full[0])
    np.testing.assert_array_equal(sub_p, full[1])
    assert (~full[0] & active).any()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 8))
def test_disk_bins_and_take_bins(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-15, 15, (1500, 2)), rng.normal(-1.7, 0.3, 1500)])
    centres, radii = rng.uniform(-15, 15, (k, 2)), rng.uniform(0.2, 4.0, k)
    starts, members = disk_bins(pts, centres, radii)
    d = np.hypot(pts[:, None, 0] - centres[None, :, 0], pts[:, None, 1] - centres[None, :, 1])
    for j in range(k):
        assert np.isin(np.flatnonzero(d[:, j] <= radii[j]), members[starts[j] : starts[j + 1]]).all()
    everyone = (np.arange(k + 1) * len(pts), np.tile(np.arange(len(pts)), k))
    np.testing.assert_array_equal(
        ground_heights(pts, centres, radii, 30.0, 3, (starts, members)),
        ground_heights(pts, centres, radii, 30.0, 3, everyone),
    )
    rows = rng.permutation(k)[: int(rng.integers(0, k + 1))]
    sub_starts, sub_members = take_bins((starts, members), rows)
    assert len(sub_starts) == len(rows) + 1
    for i, j in enumerate(rows):
        np.testing.assert_array_equal(
            sub_members[sub_starts[i] : sub_starts[i + 1]], members[starts[j] : starts[j + 1]]
        )
