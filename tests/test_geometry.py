"""Geometry: hand-computed cases, independent implementations (shapely, numpy) and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from dft_data.geometry import (
    SE3,
    alpha_from_ry,
    bev_corners,
    bev_intersection,
    bev_iou,
    bev_iou_reference,
    box_corners,
    box_motion,
    box_motions,
    camera_to_lidar_boxes,
    giou_3d,
    grow_boxes,
    iou_3d,
    kernel_points,
    lidar_to_camera_boxes,
    points_in_boxes,
    points_in_boxes_mask,
    points_in_boxes_reference,
    project_boxes,
    rot_z,
    transform_boxes,
    wrap_angle,
)
from dft_data.kitti.calib import read_calib

coord = st.floats(-20, 20, allow_nan=False)
size = st.floats(0.2, 6.0, allow_nan=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
box_st = st.tuples(coord, coord, st.floats(-2, 2), size, size, size, angle).map(np.array)


def random_boxes(rng: np.random.Generator, n: int, spread: float = 6.0) -> np.ndarray:
    b = np.zeros((n, 7))
    b[:, :2] = rng.uniform(-spread, spread, (n, 2))
    b[:, 2] = rng.uniform(-1, 1, n)
    b[:, 3:6] = rng.uniform(0.3, 5, (n, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return b


def shapely_iou(a: np.ndarray, b: np.ndarray, three_d: bool) -> float:
    pa, pb = Polygon(bev_corners(a)[0]), Polygon(bev_corners(b)[0])
    inter = pa.intersection(pb).area
    if not three_d:
        return inter / pa.union(pb).area
    zo = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    vi = inter * zo
    return vi / (a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - vi)


# --- SE3 -------------------------------------------------------------------------------------------


def test_se3_inverse_compose_and_naming() -> None:
    a_SE3_b = SE3(rot_z(0.3), np.array([1.0, 2.0, 3.0]))
    b_SE3_c = SE3(rot_z(-1.1), np.array([-4.0, 0.5, 0.0]))
    p_c = np.array([[0.1, 0.2, 0.3], [5.0, -1.0, 2.0]])
    np.testing.assert_allclose(
        (a_SE3_b @ b_SE3_c).transform_from(p_c), a_SE3_b.transform_from(b_SE3_c.transform_from(p_c))
    )
    np.testing.assert_allclose(a_SE3_b.inverse().transform_from(a_SE3_b.transform_from(p_c)), p_c, atol=1e-12)
    np.testing.assert_allclose(SE3.from_matrix(a_SE3_b.as_matrix()).as_matrix(), a_SE3_b.as_matrix())
    assert a_SE3_b.yaw == pytest.approx(0.3)


def test_wrap_angle_range() -> None:
    w = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.0, -0.5, 7.0]))
    np.testing.assert_allclose(w, [np.pi, np.pi, np.pi, 0.0, -0.5, 7.0 - 2 * np.pi])


# --- boxes -----------------------------------------------------------------------------------------


def test_box_corners_hand_computed() -> None:
    c = box_corners(np.array([1.0, 2.0, 3.0, 4.0, 2.0, 1.0, np.pi / 2]))[0]
    # yaw 90 deg: length along +y. Corner 0 = front-left-bottom = centre + R (2, 1, -0.5).
    np.testing.assert_allclose(c[0], [1.0 - 1.0, 2.0 + 2.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(c[6], [1.0 + 1.0, 2.0 - 2.0, 3.5], atol=1e-12)
    assert Polygon(c[:4, :2]).exterior.is_ccw


def test_box_motion_turning_90_deg_about_centre() -> None:
    b0 = np.array([10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0])
    b1 = np.array([10.0, 0.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2])
    m = box_motion(b0, b1)
    np.testing.assert_allclose(m.transform_from(np.array([12.0, 0.0, 0.0])), [10.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m.transform_from(np.array([10.0, 1.0, 0.5])), [9.0, 0.0, 0.5], atol=1e-12)


def test_box_motions_are_box_motion_of_each_box() -> None:
    rng = np.random.default_rng(2)
    b0, b1 = random_boxes(rng, 12), random_boxes(rng, 12)
    rot, trans = box_motions(b0, b1)
    for k in range(12):
        m = box_motion(b0[k], b1[k])  # SE3 composition of the two poses: an independent path
        np.testing.assert_allclose(rot[k], m.rotation, atol=1e-12)
        np.testing.assert_allclose(trans[k], m.translation, atol=1e-12)
    # Hand-computed: a box turning 90 deg about its centre at (10, 0, 0).
    r, t = box_motions(np.array([[10.0, 0, 0, 4, 2, 1.5, 0]]), np.array([[10.0, 0, 0, 4, 2, 1.5, np.pi / 2]]))
    np.testing.assert_allclose(r[0] @ [12.0, 0.0, 0.0] + t[0], [10.0, 2.0, 0.0], atol=1e-12)
    assert box_motions(np.zeros((0, 7)), np.zeros((0, 7)))[0].shape == (0, 3, 3)
    with pytest.raises(ValueError, match="matched"):
        box_motions(b0, b1[:3])


def test_transform_boxes_matches_corners() -> None:
    rng = np.random.default_rng(0)
    boxes = random_boxes(rng, 10)
    t = SE3(rot_z(0.7), np.array([3.0, -2.0, 0.5]))
    moved = transform_boxes(t, boxes)
    np.testing.assert_allclose(
        np.sort(box_corners(moved).reshape(-1, 3), axis=0),
        np.sort(t.transform_from(box_corners(boxes).reshape(-1, 3)), axis=0),
        atol=1e-9,
    )


# --- points in boxes -------------------------------------------------------------------------------


def test_points_in_boxes_boundary_rule() -> None:
    box = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    pts = np.array([[1.0, 0.0, 0.0], [1.0 + 1e-9, 0.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, 1.01]])
    np.testing.assert_array_equal(points_in_boxes(pts, box), [0, -1, 0, -1])
    # The margin grows length and width only (the project's one margin rule), never the height.
    np.testing.assert_array_equal(points_in_boxes(pts, box, margin=0.05), [0, 0, 0, -1])
    np.testing.assert_array_equal(points_in_boxes([[0.0, 1.04, 0.0]], box, margin=0.05), [0])
    np.testing.assert_array_equal(points_in_boxes_reference(pts, box, margin=0.05), [0, 0, 0, -1])


def test_points_in_boxes_margin_is_grow_boxes_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    boxes = random_boxes(rng, 20, spread=8)
    pts = rng.uniform(-12, 12, (20000, 3))
    pts[:, 2] = rng.uniform(-3, 3, 20000)
    for margin in (0.05, 0.3, 1.0 / 3.0):
        grown = grow_boxes(boxes, margin)
        np.testing.assert_array_equal(points_in_boxes(pts, boxes, margin), points_in_boxes(pts, grown))
        mask = points_in_boxes_mask(pts, boxes, margin)
        np.testing.assert_array_equal(mask, points_in_boxes_mask(pts, grown))
        ref = points_in_boxes_reference(pts, boxes, margin)
        np.testing.assert_array_equal(ref, points_in_boxes(pts, grown))


def test_points_in_overlapping_boxes_go_to_the_deepest() -> None:
    boxes = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0], [1.5, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]])
    pts = np.array([[0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.75, 0.0, 0.0]])
    # depths in box 0: 0.25 0.5 0.6 0.375; in box 1: 0.5 0.25 0.15 0.375 (tie -> lower index)
    np.testing.assert_array_equal(points_in_boxes(pts, boxes), [0, 1, 1, 0])
    np.testing.assert_array_equal(points_in_boxes_reference(pts, boxes), [0, 1, 1, 0])


def test_points_in_boxes_matches_reference_on_many_points() -> None:
    rng = np.random.default_rng(1)
    boxes = random_boxes(rng, 30, spread=10)
    pts = rng.uniform(-14, 14, (20000, 3))
    pts[:, 2] = rng.uniform(-3, 3, 20000)
    for margin in (0.0, 0.2):
        fast = points_in_boxes(pts, boxes, margin)
        np.testing.assert_array_equal(fast, points_in_boxes_reference(pts, boxes, margin))
        mask = points_in_boxes_mask(pts, boxes, margin)
        np.testing.assert_array_equal(fast >= 0, mask.any(axis=1))
    assert (fast >= 0).sum() > 1000


@settings(max_examples=60, deadline=None)
@given(box_st, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_points_in_box_local_coordinates(box: np.ndarray, u: float, v: float, w: float) -> None:
    local = np.array([u * box[3] / 2, v * box[4] / 2, w * box[5] / 2]) * 0.999
    p = rot_z(box[6]) @ local + box[:3]
    assert points_in_boxes(p[None], box[None])[0] == 0
    outside = rot_z(box[6]) @ (local + np.array([box[3], 0.0, 0.0])) + box[:3]
    assert points_in_boxes(outside[None], box[None])[0] == -1


def test_empty_inputs() -> None:
    assert points_in_boxes(np.zeros((0, 3)), np.zeros((3, 7))).shape == (0,)
    np.testing.assert_array_equal(points_in_boxes(np.zeros((4, 3)), np.zeros((0, 7))), [-1] * 4)
    assert bev_iou(np.zeros((0, 7)), np.zeros((5, 7))).shape == (0, 5)


# --- IoU -------------------------------------------------------------------------------------------


def test_iou_hand_computed() -> None:
    a = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]])  # half overlap in x
    c = np.array([[0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0]])  # half overlap in z
    d = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, np.pi / 4]])  # rotated square
    assert bev_iou(a, b)[0, 0] == pytest.approx(1 / 3)
    assert iou_3d(a, b)[0, 0] == pytest.approx(1 / 3)
    assert bev_iou(a, c)[0, 0] == pytest.approx(1.0)
    assert iou_3d(a, c)[0, 0] == pytest.approx(1 / 3)
    # square vs the same square rotated 45 deg: the octagon of area 8 (sqrt2 - 1)
    inter = 8 * (np.sqrt(2) - 1)
    assert bev_intersection(a, d)[0, 0] == pytest.approx(inter)
    assert bev_iou(a, d)[0, 0] == pytest.approx(inter / (8 - inter))
    # GIoU of disjoint boxes: two unit cubes 1 m apart in x: hull 3 x 1 x 1, union 2
    e = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    f = np.array([[2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    assert giou_3d(e, f)[0, 0] == pytest.approx(0.0 - (3 - 2) / 3)
    assert giou_3d(a, a)[0, 0] == pytest.approx(1.0)


def test_iou_against_shapely() -> None:
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 40), random_boxes(rng, 45)
    fast_bev, fast_3d = bev_iou(a, b), iou_3d(a, b)
    ref_bev = np.array([[shapely_iou(x, y, False) for y in b] for x in a])
    ref_3d = np.array([[shapely_iou(x, y, True) for y in b] for x in a])
    np.testing.assert_allclose(fast_bev, ref_bev, atol=1e-9)
    np.testing.assert_allclose(fast_3d, ref_3d, atol=1e-9)
    np.testing.assert_allclose(bev_iou_reference(a, b), ref_bev, atol=1e-9)
    assert (ref_bev > 0).sum() > 100


@settings(max_examples=80, deadline=None)
@given(box_st, box_st, angle, coord, coord)
def test_iou_properties(a: np.ndarray, b: np.ndarray, theta: float, tx: float, ty: float) -> None:
    ab, ba = bev_iou(a[None], b[None])[0, 0], bev_iou(b[None], a[None])[0, 0]
    assert ab == pytest.approx(ba, abs=1e-9)
    assert -1e-12 <= ab <= 1 + 1e-12
    assert bev_iou(a[None], a[None])[0, 0] == pytest.approx(1.0)
    assert iou_3d(a[None], a[None])[0, 0] == pytest.approx(1.0)
    motion = SE3(rot_z(theta), np.array([tx, ty, 0.3]))
    ma, mb = transform_boxes(motion, a[None]), transform_boxes(motion, b[None])
    assert bev_iou(ma, mb)[0, 0] == pytest.approx(ab, abs=1e-7)
    assert iou_3d(ma, mb)[0, 0] == pytest.approx(iou_3d(a[None], b[None])[0, 0], abs=1e-7)
    assert iou_3d(a[None], b[None])[0, 0] <= ab + 1e-9 or a[5] != b[5]
    g = giou_3d(a[None], b[None])[0, 0]
    assert -1 - 1e-9 <= g <= iou_3d(a[None], b[None])[0, 0] + 1e-9


# --- camera ----------------------------------------------------------------------------------------


def test_camera_lidar_round_trip_on_real_labels(kitti_tracking) -> None:
    calib = read_calib(kitti_tracking / "calib" / "0000.txt")
    rows = [r.split() for r in (kitti_tracking / "label_02" / "0000.txt").read_text().splitlines()]
    rows = [r for r in rows if r[2] != "DontCare"][:200]
    loc = np.array([[float(v) for v in r[13:16]] for r in rows])
    hwl = np.array([[float(v) for v in r[10:13]] for r in rows])
    ry = np.array([float(r[16]) for r in rows])
    alpha = np.array([float(r[5]) for r in rows])
    boxes = camera_to_lidar_boxes(loc, hwl, ry, calib.cam_from_lidar)
    loc2, hwl2, ry2 = lidar_to_camera_boxes(boxes, calib.cam_from_lidar)
    np.testing.assert_allclose(loc2, loc, atol=1e-9)
    np.testing.assert_allclose(hwl2, hwl)
    np.testing.assert_allclose(wrap_angle(ry2 - ry), 0.0, atol=1e-12)
    # lidar boxes sit in front of the car (x forward), near the ground (z around -1 m for the centre)
    assert np.all(boxes[:, 0] > 0) and np.median(boxes[:, 2]) < 0
    # the labelled alpha is close to ry - atan2(x, z) (KITTI's annotation tool used a slightly different ray)
    err_alpha = np.abs(wrap_angle(alpha_from_ry(ry, loc) - alpha))
    assert np.median(err_alpha) < 0.015 and err_alpha.max() < 0.05
    # projected 2D boxes agree with the hand-labelled ones (KITTI's 2D boxes are annotated separately)
    xyxy, _, visible = project_boxes(boxes, calib.cam_from_lidar, calib.P2)
    labelled = np.array([[float(v) for v in r[6:10]] for r in rows])
    assert visible.all()
    err = np.abs(xyxy - labelled)
    assert np.median(err) < 3.0


def test_project_boxes_hand_case_and_truncation() -> None:
    # identity extrinsics (camera z forward, x right, y down) and a simple pinhole
    f, cu, cv = 100.0, 50.0, 40.0
    P2 = np.array([[f, 0, cu, 0], [0, f, cv, 0], [0, 0, 1, 0]], dtype=float)
    cam_from_lidar = np.eye(4)
    # a "lidar" box used directly in camera coordinates: centre z = 10, extent 2 x 2 x 2, yaw 0 -> x/y/z axes
    box = np.array([[0.0, 0.0, 10.0, 2.0, 2.0, 2.0, 0.0]])
    xyxy, trunc, vis = project_boxes(box, cam_from_lidar, P2, image_size=(100, 80))
    # nearest face at z = 9: u = 50 +- 100/9
    np.testing.assert_allclose(xyxy[0], [cu - f / 9, cv - f / 9, cu + f / 9, cv + f / 9])
    assert trunc[0] == pytest.approx(0.0) and vis[0]
    shifted = box.copy()
    shifted[0, 0] = 4.0  # partly right of the image
    xyxy, trunc, vis = project_boxes(shifted, cam_from_lidar, P2, image_size=(100, 80))
    assert xyxy[0, 2] == pytest.approx(99.0) and 0 < trunc[0] < 1 and vis[0]
    behind = box.copy()
    behind[0, 2] = -10.0
    _, trunc, vis = project_boxes(behind, cam_from_lidar, P2, image_size=(100, 80))
    assert not vis[0] and trunc[0] == 1.0


def test_points_in_boxes_reads_float32_scans_as_float64() -> None:
    rng = np.random.default_rng(3)
    scan = rng.uniform(-10, 10, (30000, 4)).astype(np.float32)
    boxes = random_boxes(rng, 12, spread=8)
    boxes[:, 5] = 30.0
    np.testing.assert_array_equal(
        points_in_boxes(scan, boxes), points_in_boxes_reference(scan[:, :3].astype(np.float64), boxes)
    )


def test_grow_boxes_grows_length_and_width_only() -> None:
    boxes = np.array([[1.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.3]])
    grown = grow_boxes(boxes, 0.05)
    np.testing.assert_allclose(grown, [[1.0, 2.0, -0.8, 4.1, 1.9, 1.5, 0.3]])
    np.testing.assert_array_equal(boxes, [[1.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.3]])  # input untouched
    # a point 3 cm beside the box is taken in, one 3 cm below its bottom face is not
    beside = np.array([[1.0 - 0.93 * np.sin(0.3), 2.0 + 0.93 * np.cos(0.3), -0.8]])
    below = np.array([[1.0, 2.0, -0.8 - 0.78]])
    assert points_in_boxes(beside, grown)[0] == 0 and points_in_boxes(beside, boxes)[0] == -1
    assert points_in_boxes(below, grown)[0] == -1
    assert grow_boxes(np.zeros((0, 7)), 0.1).shape == (0, 7)


def test_kernel_points_pass_float_scans_through_and_copy_the_rest() -> None:
    scan = np.arange(24, dtype=np.float32).reshape(6, 4)
    assert kernel_points(scan) is scan  # a float32 (N, 4) scan: no copy
    wide = scan.astype(np.float64)
    assert kernel_points(wide) is wide
    for other in (scan[::2], scan.astype(np.int32), scan.T.copy().T):  # strided, integer, Fortran order
        got = kernel_points(other)
        assert got.dtype == np.float64 and got.flags.c_contiguous and got.shape == (len(other), 3)
        np.testing.assert_array_equal(got, np.asarray(other, dtype=np.float64)[:, :3])
    with pytest.raises(ValueError, match="points must be"):
        kernel_points(scan[:, :2])
