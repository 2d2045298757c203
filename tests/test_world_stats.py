"""Label statistics (dft_data.kitti.stats) on hand-built labels, and the default synthetic world against
the real KITTI val labels (AB3DMOT's split)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.kitti.labels import lidar_boxes_to_labels
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import split_sequences
from dft_data.kitti.stats import (
    compare,
    ks_distance,
    motion_pairs,
    object_table,
    objects_per_frame,
    root_samples,
    stats_table,
    summarise,
    yaw_change,
)
from dft_data.synth import SynthConfig, build_world, counts, synthesize
from dft_data.synth.agents import cdf_misfit
from dft_data.synth.config import template_calib

CALIB = template_calib()


def _labels(rows: list[tuple[int, int, str, float, float, float]]) -> pd.DataFrame:
    """Label rows of (frame, track id, type, lidar x, lidar y, lidar yaw): boxes 4 x 1.8 x 1.5 m."""
    boxes = np.array([[x, y, -0.98, 4.0, 1.8, 1.5, yaw] for _, _, _, x, y, yaw in rows]).reshape(-1, 7)
    return lidar_boxes_to_labels(
        boxes,
        CALIB,
        [r[2] for r in rows],
        track_ids=[r[1] for r in rows],
        frames=[r[0] for r in rows],
        truncated=[0.0] * len(rows),
        occluded=[0] * len(rows),
    )


def test_ks_distance_known_values() -> None:
    assert ks_distance([1, 2, 3], [1, 2, 3]) == 0.0
    assert ks_distance([1, 2], [3, 4]) == 1.0
    # F_a jumps to 1/2 at 1 and 1 at 3; F_b jumps to 1/3 at 2, 2/3 at 3, 1 at 4: largest gap 1/2 at 1
    assert ks_distance([1, 3], [2, 3, 4]) == pytest.approx(0.5)
    # F_a = 1/4 at 1, F_b = 0 until 2 ... ; a = 1 2 3 4, b = 2.5: gap 2/4 at 2
    assert ks_distance([1, 2, 3, 4], [2.5]) == pytest.approx(0.5)
    assert ks_distance([], []) == 0.0 and ks_distance([1.0], []) == 1.0


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-100, 100), min_size=1, max_size=40),
    st.lists(st.floats(-100, 100), min_size=1, max_size=40),
)
def test_ks_distance_matches_brute_force(a: list[float], b: list[float]) -> None:
    grid = np.array(sorted(set(a) | set(b)))
    fa = (np.array(a)[None] <= grid[:, None]).mean(axis=1)
    fb = (np.array(b)[None] <= grid[:, None]).mean(axis=1)
    assert ks_distance(a, b) == pytest.approx(float(np.abs(fa - fb).max()))
    assert ks_distance(a, b) == pytest.approx(ks_distance(b, a))


def test_yaw_change_ignores_flips() -> None:
    before = np.radians([0.0, 10.0, 179.0, -175.0, 0.0])
    after = np.radians([2.0, -5.0, -179.0, 4.0, 180.0])
    d = np.degrees(yaw_change(before, after))
    np.testing.assert_allclose(d, [2.0, 15.0, 2.0, 1.0, 0.0], atol=1e-9)


def test_object_table_motion_pairs_and_per_frame_on_hand_built_labels() -> None:
    rows = [
        # a car at 10 m ahead moving 1 m a frame along x, yawing 1 deg a frame, then flipping by 180 deg
        (0, 0, "Car", 10.0, 0.0, 0.0),
        (1, 0, "Car", 11.0, 0.0, np.radians(1.0)),
        (2, 0, "Car", 12.0, 0.0, np.radians(1.0) + np.pi),
        # a pedestrian 3-4-5: range 5 m, 0.5 m a frame sideways, seen in frames 0 and 2 only (no pair)
        (0, 1, "Pedestrian", 3.0, 4.0, 0.5),
        (2, 1, "Pedestrian", 3.0, 5.0, 0.5),
        # a cyclist standing still, and a van that is no class of the statistics
        (1, 2, "Cyclist", 6.0, -8.0, -1.0),
        (2, 2, "Cyclist", 6.0, -8.0, -1.0),
        (1, 3, "Van", 20.0, 0.0, 0.0),
    ]
    labels = _labels(rows)
    obj = object_table(labels, CALIB, "0007")
    assert list(obj["type"]).count("Van") == 0 and len(obj) == 7
    np.testing.assert_allclose(obj["range"], [10.0, 11.0, 12.0, 5.0, np.hypot(3, 5), 10.0, 10.0], atol=1e-6)
    pairs = motion_pairs(obj)
    car = pairs[pairs["type"] == "Car"]
    np.testing.assert_allclose(car["speed"], [10.0, 10.0], atol=1e-5)  # 1 m a frame at 10 Hz
    np.testing.assert_allclose(car["yaw_change_deg"], [1.0, 0.0], atol=1e-5)  # the flip counts as none
    assert (pairs["type"] == "Pedestrian").sum() == 0  # a gap makes no pair
    cyc = pairs[pairs["type"] == "Cyclist"]
    np.testing.assert_allclose(cyc[["speed", "yaw_change_deg"]].to_numpy(), [[0.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(objects_per_frame(obj, {"0007": 5}), [2, 2, 3, 0, 0])


def test_summary_shares_and_comparison_with_itself(kitti_tracking: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    samples = root_samples(root, ["0001", "0006"])
    stats = summarise(samples)
    for c in stats.classes.values():
        assert sum(c.occlusion) == pytest.approx(1.0) or c.rows == 0
    assert stats.frames == 447 + 270
    cmp = compare(samples, samples)
    assert all(v == 0.0 for ks in cmp.ks.values() for v in ks.values()) and cmp.ks_per_frame == 0.0
    table = stats_table(cmp.stats, cmp)
    assert list(table["class"]) == ["Car", "Car", "Pedestrian", "Pedestrian", "Cyclist", "Cyclist"]


def test_real_labels_match_the_notes(kitti_tracking: Path) -> None:
    """KITTI_NOTES.md: frame pairs 26,719 / 11,303 / 1,901 and car yaw change p50 / p90 / p99 0.06 / 0.78 /
    2.98 deg over all 21 sequences (camera frame there, lidar here: a rotation about nearly the same axis)."""
    root = TrackingRoot(kitti_tracking)
    stats = summarise(root_samples(root, root.sequences()))
    assert [stats.classes[c].pairs for c in ("Car", "Pedestrian", "Cyclist")] == [26719, 11303, 1901]
    np.testing.assert_allclose(stats.classes["Car"].yaw_change_q, [0.06, 0.78, 2.98], atol=0.01)
    assert stats.per_frame_max == 21


@pytest.fixture(scope="module")
def default_world(tmp_path_factory: pytest.TempPathFactory) -> TrackingRoot:
    """The default world of `dft synth OUT` (2 sequences x 30 frames, seed 0), one process a sequence."""
    root = tmp_path_factory.mktemp("world") / "root"
    synthesize(root, SynthConfig(), seed=0, workers=2)
    return TrackingRoot(root)


def test_default_world_labels_every_class(default_world: TrackingRoot) -> None:
    """Every class in the default world, all three in its even-numbered sequence 0000."""
    world = root_samples(default_world, default_world.sequences())
    assert default_world.sequences() == ["0000", "0001"]
    first = world.objects.loc[world.objects["seq"] == "0000", "type"]
    for cls in ("Car", "Pedestrian", "Cyclist"):
        assert (first == cls).sum() >= 10, cls


def _kitti_rates(kitti_tracking: Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per class the labelled objects per frame of each real sequence (21,), and the frame counts (21,)."""
    root = TrackingRoot(kitti_tracking)
    seqs = root.sequences()
    frames = np.array([root.num_frames(s) for s in seqs], dtype=np.float64)
    rates = {}
    for cls in ("Car", "Pedestrian", "Cyclist"):
        n = [int((root.labels(s)["type"] == cls).sum()) for s in seqs]
        rates[cls] = np.array(n) / frames
    return rates, frames


def _whole(root: TrackingRoot, config: SynthConfig) -> dict[str, int]:
    """Per sequence the frames covered by whole windows of ``config.n_frames``."""
    return {s: root.num_frames(s) // config.n_frames * config.n_frames for s in root.sequences()}


def test_count_model_is_fitted_to_the_real_labels(kitti_tracking: Path) -> None:
    """The gamma of a sequence's rate has the frame-weighted mean and variance of KITTI's 21 sequences,
    and a sequence draws at most the actors for the densest real sequence's rate."""
    rates, frames = _kitti_rates(kitti_tracking)
    w = frames / frames.sum()
    for cls, r in rates.items():
        mean = float((w * r).sum())
        assert counts.KITTI_RATE_MEAN[cls] == pytest.approx(mean, abs=1e-3), cls
        assert counts.KITTI_RATE_VAR[cls] == pytest.approx(float((w * (r - mean) ** 2).sum()), abs=1e-3), cls
        assert counts.MAX_ACTORS[cls] == int(np.ceil(r.max() / counts.IN_VIEW_SHARE[cls])), cls


def test_drawn_counts_vary_like_kittis_sequences(kitti_tracking: Path) -> None:
    """Over many sequences the drawn counts times the in-view shares give KITTI's objects per frame: the
    mean within 10 % (the floors add a little), the spread of all frames within 20 %, and sequences
    without pedestrians or cyclists about as often as KITTI's 30-frame windows lack them (63 % and 78 %)
    where no floor applies (odd numbers: 54 % and 81 %)."""
    rates, frames = _kitti_rates(kitti_tracking)
    config = SynthConfig()
    drawn = [counts.sequence_counts(np.random.default_rng([3, s]), config, s) for s in range(4000)]
    cars = np.array([c.moving_cars + c.parked_cars for c in drawn])
    peds = np.array([c.pedestrians for c in drawn])
    cycs = np.array([c.cyclists for c in drawn])
    share = counts.IN_VIEW_SHARE
    expected = share["Car"] * cars + share["Pedestrian"] * peds + share["Cyclist"] * cycs
    kitti_mean = sum(float((frames * r).sum() / frames.sum()) for r in rates.values())
    assert expected.mean() == pytest.approx(kitti_mean, rel=0.1)
    # a frame's count: each actor in view with its class's share (binomial within a sequence); the short
    # synthetic sequences vary less within and more between them than KITTI's, but the spread of all
    # frames must be KITTI's
    by_class = {"Car": cars, "Pedestrian": peds, "Cyclist": cycs}
    within = sum(share[c] * (1 - share[c]) * n for c, n in by_class.items())
    root = TrackingRoot(kitti_tracking)
    per_frame = root_samples(root, root.sequences()).per_frame
    assert np.sqrt(expected.var() + within.mean()) == pytest.approx(per_frame.std(), rel=0.2)
    assert (cars >= config.n_turning_cars).all() and (cars <= counts.MAX_ACTORS["Car"]).all()
    even = np.arange(len(drawn)) % 2 == 0
    assert (peds[even] >= 1).all() and (cycs[even] >= 1).all()
    objects = root_samples(root, root.sequences()).objects
    windows = objects.assign(window=objects["frame"] // config.n_frames)
    n_windows = sum(root.num_frames(s) // config.n_frames for s in root.sequences())
    for n, cls in ((peds, "Pedestrian"), (cycs, "Cyclist")):
        # KITTI's share of whole windows of a synthetic sequence's length without the class
        w = windows[(windows["type"] == cls) & (windows["frame"] < windows["seq"].map(_whole(root, config)))]
        kitti_empty = 1.0 - len(w[["seq", "window"]].drop_duplicates()) / n_windows
        assert np.mean(n[~even] == 0) == pytest.approx(kitti_empty, abs=0.15), (cls, kitti_empty)


def test_given_counts_are_exact_and_drawn_ones_deterministic() -> None:
    given = SynthConfig(n_seqs=1, n_frames=8, n_moving_cars=2, n_parked_cars=1, n_pedestrians=3, n_cyclists=0)
    kinds = [a.kind for a in build_world(given, 4, 1).agents]
    assert sum(k in ("Car", "Van") for k in kinds) == 3 and kinds.count("Pedestrian") == 3
    assert kinds.count("Cyclist") == 0
    config = SynthConfig(n_seqs=1, n_frames=8)
    a, b = (counts.sequence_counts(np.random.default_rng([4, 1]), config, 1) for _ in range(2))
    assert a == b
    partly = counts.sequence_counts(np.random.default_rng([4, 1]), SynthConfig(n_pedestrians=9), 1)
    assert partly == counts.Counts(a.moving_cars, a.parked_cars, 9, a.cyclists)


@pytest.fixture(scope="module")
def pooled_world(tmp_path_factory: pytest.TempPathFactory) -> TrackingRoot:
    """Ten sequences of 12 frames at a coarse lidar (0.5 deg), seed 0: enough sequences for KITTI's
    between-sequence spread to show."""
    root = tmp_path_factory.mktemp("pooled") / "root"
    synthesize(root, SynthConfig(n_seqs=10, n_frames=12, azimuth_step_deg=0.5), seed=0, workers=2)
    return TrackingRoot(root)


def test_world_objects_per_frame_and_ranges_like_kittis(
    pooled_world: TrackingRoot, kitti_tracking: Path
) -> None:
    """Against KITTI's val labels: objects per frame mean within 1.5 and KS <= 0.3, range KS per class
    <= 0.15 / 0.2 / 0.35. Real label windows of this shape (10 sequences x 12 frames, drawn from the 21)
    have KS distances to val of 0.19 / 0.31 (median / p90; objects per frame) and medians of 0.15 / 0.27 /
    0.42 (car, pedestrian, cyclist ranges): `benchmarks/bench_world.py`'s yardstick; the placement does
    better on ranges."""
    world = root_samples(pooled_world, pooled_world.sequences())
    val = root_samples(TrackingRoot(kitti_tracking), split_sequences("ab3dmot-val"))
    cmp = compare(world, val)
    assert abs(cmp.stats.per_frame_mean - cmp.reference.per_frame_mean) <= 1.5
    assert cmp.ks_per_frame <= 0.3, cmp.ks_per_frame
    for cls, limit in (("Car", 0.15), ("Pedestrian", 0.2), ("Cyclist", 0.35)):
        assert cmp.stats.classes[cls].tracks >= 2, cls
        assert cmp.ks[cls]["range"] <= limit, (cls, cmp.ks[cls])


def test_placement_misfit_known_values() -> None:
    """The placement's CDF misfit (largest + mean difference at the inner quantiles)."""
    quantiles = (0.0, 1.0, 2.0, 3.0, 4.0)  # uniform on [0, 4]: F = 0.25, 0.5, 0.75 at 1, 2, 3
    assert cdf_misfit(np.array([0.5, 1.5, 2.5, 3.5]), quantiles) == pytest.approx(0.0)
    assert cdf_misfit(np.full(4, 3.5), quantiles) == pytest.approx(0.75 + 0.5)
    assert cdf_misfit(np.zeros(0), quantiles) == 2.0
