"""Hand-computed cases and an independent per-point implementation of the flow label rules."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.flow.labels import (
    FlowLabels,
    compute_flow,
    label_points,
    label_points_reference,
)
from dft_data.geometry import (
    SE3,
    box_corners,
    box_motion,
    box_motions,
    points_in_boxes_reference,
    rot_z,
    transform_boxes,
)


def _box(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    return np.array([[x, y, z, 4.0, 2.0, 1.5, yaw]])


def test_box_turning_90_deg_about_its_centre() -> None:
    p = np.array([[11.0, 0.5, 0.2], [10.0, 0.0, 0.0]])
    b0, b1 = _box(10, 0, 0.0), _box(10, 0, np.pi / 2)
    lab = compute_flow(p, b0, [7], b1, [7], SE3.identity(), box_margin=0.0)
    # local (1, 0.5, 0.2) turned by 90 deg is (-0.5, 1, 0.2): the point goes to (9.5, 1, 0.2)
    np.testing.assert_allclose(lab.flow, [[-1.5, 0.5, 0.0], [0.0, 0.0, 0.0]], atol=1e-6)
    assert lab.valid.all() and lab.track_id.tolist() == [7, 7]
    assert lab.flow.dtype == np.float32 and lab.valid.dtype == bool and lab.track_id.dtype == np.int32
    trans = compute_flow(p, b0, [7], b1, [7], SE3.identity(), method="translation", box_margin=0.0)
    np.testing.assert_allclose(trans.flow, 0.0, atol=1e-7)


def test_box_moving_straight_both_methods_agree() -> None:
    p = np.array([[10.5, 0.2, 0.3], [9.0, -0.5, -0.5], [30.0, 30.0, 0.0]])
    b0, b1 = _box(10, 0, 0.3), _box(11.2, 0.4, 0.3)
    for method in ("transformation", "translation"):
        lab = compute_flow(p, b0, [1], b1, [1], SE3.identity(), method=method, box_margin=0.0)
        np.testing.assert_allclose(lab.flow[:2], [[1.2, 0.4, 0.0]] * 2, atol=1e-6)
        np.testing.assert_allclose(lab.flow[2], 0.0)
        assert lab.track_id.tolist() == [1, 1, -1] and lab.valid.all()


def test_track_that_ends_is_invalid() -> None:
    p = np.array([[10.0, 0.0, 0.0], [20.0, 0.0, 0.0], [40.0, 0.0, 0.0]])
    b0 = np.vstack([_box(10, 0, 0), _box(20, 0, 0)])
    lab = compute_flow(p, b0, [3, 4], _box(21, 0, 0), [4], SE3.from_yaw(0.0, [0.5, 0, 0]), box_margin=0.0)
    assert lab.valid.tolist() == [False, True, True]
    assert lab.track_id.tolist() == [3, 4, -1]
    np.testing.assert_allclose(lab.flow, [[0, 0, 0], [1, 0, 0], [0.5, 0, 0]], atol=1e-6)


def test_background_follows_ego_motion_or_is_invalid() -> None:
    p = np.array([[20.0, 5.0, 1.0]])
    ego = SE3.from_yaw(0.1, [1.0, 2.0, 0.0])
    c, s = np.cos(0.1), np.sin(0.1)
    want = np.array([c * 20 - s * 5 + 1.0, s * 20 + c * 5 + 2.0, 1.0]) - p[0]
    lab = compute_flow(p, np.zeros((0, 7)), [], np.zeros((0, 7)), [], ego)
    np.testing.assert_allclose(lab.flow[0], want, atol=1e-5)
    assert lab.valid.all() and lab.track_id.tolist() == [-1]
    unknown = compute_flow(p, np.zeros((0, 7)), [], np.zeros((0, 7)), [], None)
    assert not unknown.valid.any() and (unknown.flow == 0).all()


def test_static_object_seen_from_moving_ego_moves_like_the_background() -> None:
    ego = SE3.from_yaw(0.05, [1.3, -0.2, 0.01])
    b0 = _box(12, 3, 0.7)
    b1 = transform_boxes(ego, b0)
    p = np.array([[12.5, 3.2, 0.1], [11.2, 2.9, -0.6]])
    lab = compute_flow(p, b0, [5], b1, [5], ego, box_margin=0.0)
    np.testing.assert_allclose(lab.flow, ego.transform_from(p) - p, atol=1e-5)


def test_point_in_two_boxes_goes_to_the_deepest() -> None:
    b0 = np.vstack([_box(10, 0, 0), _box(12.5, 0, 0)])  # overlap for 10.5 < x < 12
    b1 = np.vstack([_box(10, 0, 0), _box(13.5, 0, 0)])
    p = np.array([[11.2, 0.0, 0.0], [11.8, 0.0, 0.0]])  # deeper in box 0 / deeper in box 1
    lab = compute_flow(p, b0, [0, 1], b1, [0, 1], SE3.identity(), box_margin=0.0)
    assert lab.track_id.tolist() == [0, 1]
    np.testing.assert_allclose(lab.flow[:, 0], [0.0, 1.0], atol=1e-6)


def test_margin_grows_length_and_width_not_height() -> None:
    p = np.array([[12.03, 0.0, 0.0], [10.0, 1.03, 0.0], [10.0, 0.0, -0.78], [10.0, 0.0, 0.78]])
    lab = compute_flow(p, _box(10, 0, 0), [2], _box(11, 0, 0), [2], SE3.identity(), box_margin=0.05)
    assert lab.track_id.tolist() == [2, 2, -1, -1]  # beside: in; 3 cm below the bottom / above the top: out


def test_ground_clearance_invalidates_the_bottom_slab() -> None:
    b0 = _box(10, 0, 0.0, z=0.75)  # bottom face at z = 0
    p = np.array([[10.0, 0.0, 0.02], [10.0, 0.0, 0.06], [10.0, 0.0, 1.0], [20.0, 0.0, 0.0]])
    lab = compute_flow(p, b0, [1], _box(11, 0, 0.0, z=0.75), [1], SE3.identity(), ground_clearance=0.05)
    assert lab.valid.tolist() == [False, True, True, True] and lab.track_id.tolist() == [1, 1, 1, -1]
    assert (lab.flow[0] == 0).all() and lab.flow[1, 0] == pytest.approx(1.0)
    off = compute_flow(p, b0, [1], _box(11, 0, 0.0, z=0.75), [1], SE3.identity())
    assert off.valid.all()


def test_excluded_class_points_are_invalid_and_margin_grows_boxes() -> None:
    p = np.array([[10.0, 0.0, 0.0], [30.0, 0.0, 0.0], [12.04, 0.0, 0.0]])
    lab = compute_flow(p, _box(10, 0, 0), [2], _box(11, 0, 0), [2], SE3.identity(), box_margin=0.05,
                       exclude_boxes_tm1=_box(30, 0, 0))
    assert lab.valid.tolist() == [True, False, True]
    assert lab.track_id.tolist() == [2, -1, 2]
    tight = compute_flow(p, _box(10, 0, 0), [2], _box(11, 0, 0), [2], SE3.identity(), box_margin=0.0)
    assert tight.track_id.tolist() == [2, -1, -1]


def test_bad_arguments_raise() -> None:
    p = np.zeros((1, 3))
    with pytest.raises(ValueError, match="duplicate"):
        compute_flow(p, np.vstack([_box(0, 0, 0)] * 2), [1, 1], _box(0, 0, 0), [1], None)
    with pytest.raises(ValueError, match="method"):
        compute_flow(p, _box(0, 0, 0), [1], _box(0, 0, 0), [1], None, method="icp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="shapes"):
        FlowLabels(np.zeros((2, 3), np.float32), np.zeros(3, bool), np.zeros(2, np.int32))


def _reference_flow(p, b0, ids0, b1, ids1, ego, method, margin) -> tuple[np.ndarray, np.ndarray]:
    """Point by point with SE3 objects: an independent reading of the SPEC formulas."""
    grown = b0.copy()
    grown[:, 3:5] += 2 * margin  # the margin widens and lengthens, never heightens
    idx = points_in_boxes_reference(p, grown, 0.0)
    flow, valid = np.zeros_like(p), np.zeros(len(p), dtype=bool)
    for i, j in enumerate(idx):
        if j < 0:
            if ego is not None:
                flow[i], valid[i] = ego.transform_from(p[i]) - p[i], True
            continue
        hits = np.flatnonzero(ids1 == ids0[j])
        if len(hits) == 0:
            continue
        k = hits[0]
        if method == "transformation":
            flow[i] = box_motion(b0[j], b1[k]).transform_from(p[i]) - p[i]
        else:
            flow[i] = b1[k, :3] - b0[j, :3]
        valid[i] = True
    return flow, valid


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), method=st.sampled_from(["transformation", "translation"]),
       ego_known=st.booleans())
def test_matches_independent_reference(seed: int, method: str, ego_known: bool) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(0, 6))
    b0 = np.column_stack([rng.uniform(-8, 8, (m, 3)), rng.uniform(1, 5, (m, 3)), rng.uniform(-4, 4, m)])
    ids0 = rng.permutation(20)[:m]
    keep = rng.random(m) < 0.7
    b1 = b0[keep] + np.column_stack([rng.normal(0, 1, (keep.sum(), 3)), np.zeros((keep.sum(), 3)),
                                     rng.normal(0, 0.5, keep.sum())])
    ids1 = ids0[keep]
    order = rng.permutation(len(ids1))
    p = rng.uniform(-10, 10, (300, 3))
    ego = SE3(rot_z(rng.normal(0, 0.1)), rng.normal(0, 1, 3)) if ego_known else None
    lab = compute_flow(p, b0, ids0, b1[order], ids1[order], ego, method=method, box_margin=0.1)
    ref_flow, ref_valid = _reference_flow(p, b0, ids0, b1, ids1, ego, method, 0.1)
    np.testing.assert_array_equal(lab.valid, ref_valid)
    np.testing.assert_allclose(lab.flow, ref_flow, atol=2e-5)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_transformation_maps_box_corners_onto_the_box_at_t(seed: int) -> None:
    rng = np.random.default_rng(seed)
    parts = [rng.uniform(-20, 20, 3), rng.uniform(0.5, 5, 3), rng.uniform(-np.pi, np.pi, 1)]
    b0 = np.concatenate(parts)[None]
    b1 = b0.copy()
    b1[0, :3] += rng.normal(0, 2, 3)
    b1[0, 6] += rng.uniform(-np.pi, np.pi)
    r, t = box_motions(b0, b1)
    np.testing.assert_allclose(box_corners(b0)[0] @ r[0].T + t[0], box_corners(b1)[0], atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_label_kernel_matches_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(0, 8))
    rot = rot_z(rng.uniform(-np.pi, np.pi, m + 1))
    trans = rng.normal(0, 5, (m + 1, 3))
    p = rng.uniform(-50, 50, (1000, 3)).astype(np.float32)
    idx = rng.integers(-1, m, 1000).astype(np.int32)
    row_valid, ids = rng.random(m + 1) < 0.7, rng.permutation(50)[:m]
    excluded = (rng.random(1000) < 0.1) & (idx < 0)
    got = label_points(p, idx, rot, trans, row_valid, ids, excluded)
    want = label_points_reference(p, idx, rot, trans, row_valid, ids, excluded)
    np.testing.assert_allclose(got[0], want[0], atol=1e-5)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[2], want[2])


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), clearance=st.sampled_from([0.0, 0.1]))
def test_float32_scan_read_in_place_gives_the_labels_of_its_float64_copy(seed: int, clearance: float) -> None:
    """A float32 (N, 4) scan goes to the kernels without a copy; each value widens exactly, so the labels
    are bit for bit those of the float64 x y z copy."""
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 6))
    b0 = np.column_stack([rng.uniform(-8, 8, (m, 3)), rng.uniform(1, 5, (m, 3)), rng.uniform(-4, 4, m)])
    b1 = b0 + np.column_stack([rng.normal(0, 1, (m, 3)), np.zeros((m, 3)), rng.normal(0, 0.5, m)])
    scan = np.column_stack([rng.uniform(-10, 10, (2000, 3)), rng.random(2000)]).astype(np.float32)
    ego = SE3(rot_z(rng.normal(0, 0.1)), rng.normal(0, 1, 3))
    ids = np.arange(m)
    exclude = b0[:1] + [5.0, 5.0, 0, 0, 0, 0, 0]
    kw = {"box_margin": 0.1, "ground_clearance": clearance, "exclude_boxes_tm1": exclude}
    got = compute_flow(scan, b0, ids, b1, ids, ego, **kw)
    want = compute_flow(scan[:, :3].astype(np.float64), b0, ids, b1, ids, ego, **kw)
    for a, b in zip((got.flow, got.valid, got.track_id), (want.flow, want.valid, want.track_id), strict=True):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    with pytest.raises(ValueError, match="points must be"):
        compute_flow(scan[:, :2], b0, ids, b1, ids, ego)
