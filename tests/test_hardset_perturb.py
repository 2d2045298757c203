"""Pure functions of the hard set: the draws, the overlap rule, moving points, rewriting labels."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from dft_data.geometry import (
    bev_intersection,
    box_motion,
    camera_to_lidar_boxes,
    points_in_boxes,
    points_in_boxes_mask,
    project_boxes,
    rot_z,
)
from dft_data.hardset import (
    LEVEL1_CLIPPED_SHARE,
    HardsetConfig,
    draw_perturbations,
    move_points,
    near_boxes,
    near_boxes_reference,
    perturb_boxes,
    perturb_frame,
    rewrite_labels,
    truncation_after_move,
)
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, read_tracking_labels


def test_uniform_draws_stay_in_range_and_span_it() -> None:
    cfg = HardsetConfig(max_trans=0.5, max_yaw_deg=20.0)
    p = draw_perturbations(np.random.default_rng(1), 20000, cfg)
    dist = np.hypot(p[:, 0], p[:, 1])
    yaw = np.degrees(p[:, 2])
    assert dist.max() <= 0.5 and np.abs(yaw).max() <= 20.0
    assert dist.max() > 0.499 and dist.min() < 0.001
    assert yaw.max() > 19.99 and yaw.min() < -19.99 and np.abs(yaw).min() < 0.01
    # The paper's text: distance uniform in [0, max], direction uniform, |yaw| uniform, sign fair.
    assert stats.kstest(dist / 0.5, "uniform").pvalue > 1e-3
    assert stats.kstest(np.abs(yaw) / 20.0, "uniform").pvalue > 1e-3
    direction = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi) / (2 * np.pi)
    assert stats.kstest(direction, "uniform").pvalue > 1e-3
    assert abs(np.mean(yaw > 0) - 0.5) < 0.02


def test_gaussian_draws_have_the_authors_moments() -> None:
    n = 200_000
    p = draw_perturbations(np.random.default_rng(2), n, HardsetConfig(dist="gaussian"))
    sd = np.array([0.5, 0.5, np.radians(10.0)])
    assert np.all(np.abs(p.mean(0)) < 5 * sd / np.sqrt(n))
    assert np.allclose(p.std(0), sd, rtol=0.01)
    assert np.allclose(stats.kurtosis(p, axis=0), 0.0, atol=0.05)  # normal, not clipped
    assert abs(np.corrcoef(p[:, 0], p[:, 1])[0, 1]) < 0.01
    assert np.abs(p[:, :2]).max() > 3 * 0.5  # unclipped tails are there


def test_clipped_gaussian_is_a_truncated_normal() -> None:
    n = 200_000
    cfg = HardsetConfig(dist="gaussian", clip_sigmas=1.5, sigma_trans=0.3, sigma_yaw_deg=8.0)
    p = draw_perturbations(np.random.default_rng(3), n, cfg)
    sd = np.array([0.3, 0.3, np.radians(8.0)])
    assert np.all(np.abs(p) <= 1.5 * sd)
    expected = stats.truncnorm(-1.5, 1.5).std() * sd
    assert np.allclose(p.std(0), expected, rtol=0.01)
    assert np.all(np.abs(p.mean(0)) < 5 * expected / np.sqrt(n))


def test_draws_are_deterministic_per_seed() -> None:
    cfg = HardsetConfig()
    a = draw_perturbations(np.random.default_rng([7, 16, 3]), 5, cfg)
    b = draw_perturbations(np.random.default_rng([7, 16, 3]), 5, cfg)
    c = draw_perturbations(np.random.default_rng([7, 16, 4]), 5, cfg)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_config_rejects_bad_options() -> None:
    with pytest.raises(ValueError, match="dist"):
        HardsetConfig(dist="laplace")
    with pytest.raises(ValueError, match="max_trans"):
        HardsetConfig(max_trans=-1.0)
    with pytest.raises(ValueError, match="DontCare"):
        HardsetConfig(classes=("Car", "DontCare"))
    with pytest.raises(ValueError, match="unknown classes Cars"):
        HardsetConfig(classes=("Cars", "Van"))
    cfg = HardsetConfig(classes=(" car", "Pedestrian "))
    assert cfg.is_target("Car") and cfg.is_target("Pedestrian") and not cfg.is_target("Van")
    assert not HardsetConfig().is_target("DontCare") and HardsetConfig().is_target("Misc")


def test_perturb_boxes_by_hand() -> None:
    box = np.array([[10.0, 2.0, -0.8, 4.0, 1.8, 1.5, np.pi - 0.1]])
    out = perturb_boxes(box, np.array([[0.3, -0.4, 0.2]]))
    assert np.allclose(out, [[10.3, 1.6, -0.8, 4.0, 1.8, 1.5, -np.pi + 0.1]])


def _boxes_grid(rng: np.random.Generator, n: int, gap: float) -> np.ndarray:
    """n car-like boxes on a grid, `gap` metres apart (edge to edge, in x and y)."""
    side = int(np.ceil(np.sqrt(n)))
    ij = np.array([(i, j) for i in range(side) for j in range(side)][:n], dtype=float)
    length, width = 4.0, 1.8
    boxes = np.zeros((n, 7))
    boxes[:, 0] = 5.0 + ij[:, 0] * (length + gap)
    boxes[:, 1] = ij[:, 1] * (width + gap)
    boxes[:, 2] = -0.9
    boxes[:, 3:6] = [length, width, 1.6]
    boxes[:, 6] = rng.uniform(-0.05, 0.05, n)
    return boxes


def _new_overlaps(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    was = bev_intersection(before, before) > 0
    now = bev_intersection(after, after) > 0
    np.fill_diagonal(now, False)
    return now & ~was


def test_crowded_frame_gets_no_new_overlaps_and_counts_redraws() -> None:
    rng = np.random.default_rng(4)
    boxes = _boxes_grid(rng, 16, gap=0.4)
    targets = np.ones(16, dtype=bool)
    targets[5] = False
    fp = perturb_frame(boxes, targets, np.random.default_rng(5), HardsetConfig())
    assert not _new_overlaps(boxes, fp.boxes).any()
    assert np.array_equal(fp.boxes[5], boxes[5]) and np.all(fp.perturbations[5] == 0)
    assert np.allclose(perturb_boxes(boxes, fp.perturbations), fp.boxes)
    assert fp.redraws > 0
    dist = np.hypot(fp.perturbations[:, 0], fp.perturbations[:, 1])
    assert dist.max() <= 0.5 and np.abs(fp.perturbations[:, 2]).max() <= np.radians(20.0)


def test_boxed_in_target_is_reduced_then_left_in_place() -> None:
    rng = np.random.default_rng(6)
    boxes = _boxes_grid(rng, 9, gap=0.001)
    boxes[:, 6] = 0.0
    targets = np.zeros(9, dtype=bool)
    targets[4] = True  # the centre box of the 3 x 3 grid, 1 mm from its neighbours
    cfg = HardsetConfig(max_tries=3, max_halvings=2)
    fp = perturb_frame(boxes, targets, np.random.default_rng(7), cfg)
    assert fp.redraws == 2 and fp.halvings == 2
    assert fp.unmoved[4] and not fp.reduced[4] and np.array_equal(fp.boxes, boxes)
    # With room to shrink into, halving finds a free pose.
    boxes2 = _boxes_grid(rng, 9, gap=0.02)
    boxes2[:, 6] = 0.0
    cfg2 = HardsetConfig(max_tries=1, max_halvings=30)
    fp2 = perturb_frame(boxes2, targets, np.random.default_rng(8), cfg2)
    assert fp2.reduced[4] and not fp2.unmoved[4] and fp2.halvings > 0
    assert np.any(fp2.perturbations[4] != 0) and not _new_overlaps(boxes2, fp2.boxes).any()


def test_pairs_overlapping_in_the_input_are_exempt() -> None:
    boxes = np.array([[10.0, 0.0, -1.0, 0.8, 0.6, 1.7, 0.0], [10.5, 0.1, -1.0, 0.8, 0.6, 1.7, 0.3]])
    fp = perturb_frame(boxes, np.ones(2, dtype=bool), np.random.default_rng(9), HardsetConfig())
    assert fp.redraws == 0 and not fp.unmoved.any() and np.all(fp.perturbations != 0)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(2, 12),
    st.floats(0.02, 1.0),
    st.sampled_from(["uniform", "gaussian"]),
)
def test_no_new_bev_overlaps_property(seed: int, n: int, gap: float, dist: str) -> None:
    rng = np.random.default_rng(seed)
    boxes = _boxes_grid(rng, n, gap)
    boxes[:, 6] = rng.uniform(-0.2, 0.2, n)
    targets = rng.random(n) < 0.8
    fp = perturb_frame(boxes, targets, rng, HardsetConfig(dist=dist))
    assert not _new_overlaps(boxes, fp.boxes).any()
    assert np.array_equal(fp.boxes[~targets], boxes[~targets])


def _cloud(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    """n points uniformly inside a box (7,), as (n, 4) float32 with a reflectance."""
    local = (rng.random((n, 3)) - 0.5) * box[3:6] * 0.98
    p = local @ rot_z(box[6]).T + box[:3]
    return np.column_stack([p, rng.random(n)]).astype(np.float32)


def test_move_points_by_hand() -> None:
    box = np.array([10.0, 0.0, -1.0, 2.0, 1.0, 1.0, 0.0])
    new = np.array([11.0, 1.0, -1.0, 2.0, 1.0, 1.0, np.pi / 2])
    pts = np.array(
        [
            [10.5, 0.2, -1.0, 0.1],  # object point: rotates 90 deg about the centre, then shifts
            [20.0, 5.0, -1.0, 0.2],  # scene point far away: untouched
            [11.0, 1.8, -1.0, 0.3],  # scene point where the moved box lands: removed
        ],
        dtype=np.float32,
    )
    out = move_points(pts, box[None], new[None])
    assert out.moved == 1 and out.removed == 1
    # Rz(90)(0.5, 0.2) = (-0.2, 0.5); + new centre (11, 1).
    assert np.allclose(out.points, [[10.8, 1.5, -1.0, 0.1], [20.0, 5.0, -1.0, 0.2]], atol=1e-6)


def test_move_points_every_box_holds_only_its_object() -> None:
    rng = np.random.default_rng(10)
    boxes = _boxes_grid(rng, 6, gap=0.3)
    grow = np.array([0.0, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0])  # the 0.05 m margin: length and width only
    clouds = [_cloud(rng, b, 300) for b in boxes]
    scene = np.column_stack([rng.uniform(0, 20, (6000, 2)), rng.uniform(-1.7, 0.5, 6000), rng.random(6000)])
    scene = scene.astype(np.float32)
    scene = scene[points_in_boxes(scene, boxes + grow) < 0]
    pts = np.concatenate(clouds + [scene])
    fp = perturb_frame(boxes, np.ones(6, dtype=bool), rng, HardsetConfig())
    owner = points_in_boxes(pts, boxes + grow)
    out = move_points(pts, boxes, fp.boxes, 0.05)
    assert out.removed > 0 and out.moved == int((owner >= 0).sum()) == 1800
    assert len(out.points) == len(pts) - out.removed
    assert np.array_equal(out.points, move_points(pts, boxes, fp.boxes, 0.05).points[: len(out.points)])
    kept_owner = owner[out.kept]
    inside = points_in_boxes_mask(out.points, fp.boxes + grow)  # (K, M) in the grown boxes
    # No box holds a point that is not its own object's.
    foreign = inside & (kept_owner[:, None] != np.arange(len(boxes))[None, :])
    assert not foreign.any()
    # Each object's points are inside its new box, to float32 resolution, and almost all survive.
    for j, b in enumerate(fp.boxes):
        mine = out.points[kept_owner == j]
        assert len(mine) >= 290
        assert np.all(points_in_boxes(mine, b[None], 1e-4) == 0)
    # Scene points outside every new box are kept bit for bit.
    scene_kept = scene[points_in_boxes(scene, fp.boxes + grow) < 0]
    assert np.array_equal(out.points[kept_owner < 0], scene_kept)


def test_move_points_leaves_unmoved_boxes_alone() -> None:
    rng = np.random.default_rng(11)
    boxes = _boxes_grid(rng, 2, gap=1.0)
    pts = np.concatenate([_cloud(rng, b, 50) for b in boxes])
    out = move_points(pts, boxes, boxes.copy(), 0.05)
    assert out.moved == 0 and out.removed == 0 and np.array_equal(out.points, pts)
    shifted = boxes + [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # both move 0.3 m along x, 1 m apart: no drops
    out = move_points(pts, boxes, shifted, 0.05)
    assert out.moved == 100 and out.removed == 0
    np.testing.assert_allclose(out.points[:, 0], pts[:, 0] + 0.3, atol=1e-5)
    np.testing.assert_allclose(out.points[:, 1:], pts[:, 1:], atol=1e-6)


def _move_reference(
    points: np.ndarray, old: np.ndarray, new: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """move_points without a broad phase: every point tested against every box, box by box."""
    grow = np.array([0.0, 0.0, 0.0, 2 * margin, 2 * margin, 0.0, 0.0])
    pts = points.astype(np.float32).copy()
    owner = points_in_boxes(pts, old + grow)
    for j in range(len(old)):
        if (old[j] != new[j]).any():
            m = owner == j
            motion = box_motion(old[j], new[j])
            pts[m, :3] = motion.transform_from(pts[m, :3].astype(np.float64))
    keep = np.ones(len(pts), dtype=bool)
    for k in range(len(new)):
        inside = points_in_boxes(pts, (new + grow)[k : k + 1]) == 0
        keep &= ~(inside & (owner != k))
    return pts[keep], keep


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.05]), st.floats(0.0, 1.0), st.sampled_from([0, 3000]))
def test_move_points_matches_brute_force(seed: int, margin: float, gap: float, n_scene: int) -> None:
    """With a scene, moved boxes land on its points (some are dropped); without one and with a gap, the
    objects usually move clear of each other (nothing dropped): both ways through the output assembly."""
    rng = np.random.default_rng(seed)
    boxes = _boxes_grid(rng, 5, gap=gap)
    scene = np.column_stack(
        [rng.uniform(0, 25, (n_scene, 2)), rng.uniform(-1.7, 0.5, n_scene), rng.random(n_scene)]
    )
    pts = np.concatenate([*(_cloud(rng, b, 100) for b in boxes), scene.astype(np.float32)])
    pts = pts[rng.permutation(len(pts))]
    targets = rng.random(5) < 0.8
    moved = perturb_frame(boxes, targets, rng, HardsetConfig(max_trans=1.5, max_yaw_deg=30.0)).boxes
    out = move_points(pts, boxes, moved, margin)
    ref, keep = _move_reference(pts, boxes, moved, margin)
    np.testing.assert_array_equal(out.kept, keep)
    np.testing.assert_allclose(out.points, ref, atol=1e-5)
    # Points outside every box before and after come through bit for bit, in order.
    fixed = keep & (points_in_boxes(pts, boxes, margin) < 0)
    assert np.array_equal(out.points[fixed[keep]], pts[fixed])


def test_truncation_levels_follow_the_measured_share() -> None:
    t = np.array([0.0, 0.0, 1.0, 1.0, 2.0, 2.0])
    old = np.array([0.1, 0.6, 0.7, 0.9, 0.0, 0.9])
    new = np.array([0.7, 0.8, 0.2, 0.95, 0.9, 0.1])
    assert np.array_equal(truncation_after_move(t, old, new), [1.0, 0.0, 0.0, 1.0, 2.0, 2.0])
    assert np.array_equal(truncation_after_move(t, old, new, levels=False), new)


def test_truncation_rule_matches_the_real_labels(kitti_tracking) -> None:
    df = read_tracking_labels(kitti_tracking / "label_02" / "0019.txt")
    calib = read_calib(kitti_tracking / "calib" / "0019.txt")
    df = df[df["type"] != "DontCare"]
    boxes = camera_to_lidar_boxes(df[["x", "y", "z"]], df[["h", "w", "l"]], df["ry"], calib.cam_from_lidar)
    _, share, _ = project_boxes(boxes, calib.cam_from_lidar, calib.P2)
    level = df["truncated"].to_numpy()
    two = level < 2
    agree = (share[two] > LEVEL1_CLIPPED_SHARE) == (level[two] == 1)
    assert two.sum() > 1000 and agree.mean() > 0.99


def test_rewrite_labels_round_trips_to_the_new_boxes(kitti_tracking) -> None:
    df = read_tracking_labels(kitti_tracking / "label_02" / "0016.txt")
    calib = read_calib(kitti_tracking / "calib" / "0016.txt")
    rows = np.flatnonzero(df["type"].to_numpy() != "DontCare")[:50]
    old = labels_to_lidar_boxes(df.iloc[rows], calib)
    new = perturb_boxes(old, draw_perturbations(np.random.default_rng(12), len(rows), HardsetConfig()))
    out, left = rewrite_labels(df, calib, rows, old, new)
    assert len(out) == len(df) and left >= 0
    assert np.allclose(labels_to_lidar_boxes(out.iloc[rows], calib), new, atol=1e-9)
    rest = np.setdiff1d(np.arange(len(df)), rows)
    pd.testing.assert_frame_equal(out.iloc[rest], df.iloc[rest])
    same = ["frame", "track_id", "type", "occluded", "h", "w", "l"]
    pd.testing.assert_frame_equal(out.iloc[rows][same], df.iloc[rows][same])
    xyxy, _, _ = project_boxes(new, calib.cam_from_lidar, calib.P2)
    assert np.allclose(out.iloc[rows][["x1", "y1", "x2", "y2"]].to_numpy(), xyxy)
    alpha = out.iloc[rows]["ry"] - np.arctan2(out.iloc[rows]["x"], out.iloc[rows]["z"])
    assert np.allclose(np.angle(np.exp(1j * (alpha - out.iloc[rows]["alpha"]))), 0.0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 8), st.sampled_from([0.25, 0.5, 1.0]))
def test_broad_phase_matches_its_reference_and_misses_no_box_point(seed: int, m: int, cell: float) -> None:
    rng = np.random.default_rng(seed)
    centres = np.column_stack([rng.uniform(-30, 30, (m, 2)), rng.uniform(-1.5, 0, m)])
    boxes = np.column_stack([centres, rng.uniform(0.3, 6, (m, 3)), rng.uniform(-4, 4, m)])
    pts = np.column_stack([rng.uniform(-40, 40, (4000, 2)), rng.uniform(-2, 1, 4000), rng.random(4000)])
    pts = np.concatenate([pts, np.concatenate([_cloud(rng, b, 50) for b in boxes])]).astype(np.float32)
    near = near_boxes(pts, boxes, cell)
    assert np.array_equal(near, near_boxes_reference(pts, boxes, cell))
    assert np.all(near[points_in_boxes(pts, boxes) >= 0])
    assert near.mean() < 0.9


def test_isolated_targets_take_their_first_draw() -> None:
    boxes = _boxes_grid(np.random.default_rng(13), 4, gap=5.0)
    cfg = HardsetConfig()
    fp = perturb_frame(boxes, np.ones(4, dtype=bool), np.random.default_rng(14), cfg)
    assert np.array_equal(fp.perturbations, draw_perturbations(np.random.default_rng(14), 4, cfg))
    assert HardsetConfig(dist="gaussian").reach == np.inf
    assert np.isclose(HardsetConfig(dist="gaussian", clip_sigmas=2.0, sigma_trans=0.5).reach, np.sqrt(2.0))
