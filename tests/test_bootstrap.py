"""The paired bootstrap: a hand-computed recombination, agreement with TrackEval's combine_sequences over a
multiset and with evaluate()'s combined figures, degenerate intervals, determinism, and frame windows
(on the real KITTI labels, with perturbed copies as trackers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trackeval
from hypothesis import given
from hypothesis import strategies as st
from perturb_tracks import perturbed_result

from dft_bench.eval import evaluate
from dft_bench.eval.bootstrap import (
    BootstrapConfig,
    UnitCounts,
    frame_windows,
    full_sample,
    paired_intervals,
    percentile_interval,
    recombine,
    resample_weights,
    unit_counts,
    window_data,
)
from dft_bench.eval.config import CLASS_RULES, EvalConfig
from dft_bench.eval.data import read_tracking_file, sequence_lengths
from dft_bench.eval.kitti3d import scored_sequence
from dft_bench.eval.preprocess import preprocess_sequence
from dft_bench.eval.runner import evaluate_units
from dft_data.kitti.root import TrackingRoot

SEQS = ["0012", "0014", "0016"]
HOTA = trackeval.metrics.HOTA()


def _eval(data: dict) -> dict:
    return type(HOTA).eval_sequence.__wrapped__(HOTA, data)


@pytest.fixture(scope="module")
def trackers(kitti_tracking: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """TRACKERS_DIR with two perturbed copies of three real label sequences, ``a`` and ``b``."""
    out = tmp_path_factory.mktemp("trackers")
    root = TrackingRoot(kitti_tracking)
    lengths = sequence_lengths(root, SEQS)
    for k, name in enumerate(("a", "b")):
        (out / name / "data").mkdir(parents=True)
        for i, s in enumerate(SEQS):
            rows = read_tracking_file(root.label_path(s), lengths[s])
            text = perturbed_result(rows, np.random.default_rng([k, i]))
            (out / name / "data" / f"{s}.txt").write_text(text)
    return out


@pytest.fixture(scope="module")
def evaluated(kitti_tracking: Path, trackers: Path):
    return evaluate(kitti_tracking, trackers, SEQS, config=EvalConfig(classes=("car", "pedestrian")))


def _units(res, tracker: str, cls: str) -> list[dict]:
    return [res.details[tracker][cls][s]["HOTA"] for s in SEQS]


def test_recombination_of_a_hand_case() -> None:
    """Two units, two alphas; the resample holds unit 0 twice and unit 1 once."""
    u = UnitCounts(
        tp=np.array([[8.0, 4.0], [2.0, 0.0]]),
        fn=np.array([[2.0, 6.0], [0.0, 2.0]]),
        fp=np.array([[2.0, 6.0], [1.0, 3.0]]),
        ass_tp=np.array([[0.5 * 8, 0.25 * 4], [1.0 * 2, 0.0]]),
    )
    got = recombine(u, np.array([[2, 1]]))
    # alpha 0: TP 18, FN 4, FP 5 -> DetA 18/27; AssA (2*4 + 2) / 18 = 10/18 -> HOTA sqrt(10/27)
    # alpha 1: TP 8, FN 14, FP 15 -> DetA 8/37; AssA (2*1 + 0) / 8 = 1/4 -> HOTA sqrt(2/37)
    assert got["DetA"][0] == pytest.approx(50 * (18 / 27 + 8 / 37))
    assert got["AssA"][0] == pytest.approx(50 * (10 / 18 + 1 / 4))
    assert got["HOTA"][0] == pytest.approx(50 * (np.sqrt(10 / 27) + np.sqrt(2 / 37)))
    # a unit drawn zero times contributes nothing; no TP at all gives 0, not nan
    only1 = recombine(u, np.array([[0, 1], [0, 0]]))
    assert only1["DetA"][0] == pytest.approx(50 * (2 / 3 + 0))
    assert only1["HOTA"][1] == 0.0 and np.isfinite(only1["AssA"]).all()


def test_recombine_equals_trackeval_combine_over_the_multiset(evaluated) -> None:
    """Each resample equals TrackEval's combine_sequences over the units repeated as often as drawn."""
    results = _units(evaluated, "a", "car")
    units = unit_counts(results)
    weights = resample_weights(len(results), 25, np.random.default_rng(3))
    got = recombine(units, weights)
    for b, row in enumerate(weights):
        multiset = {f"{i}-{r}": results[i] for i, n in enumerate(row) for r in range(n)}
        want = HOTA.combine_sequences(multiset)
        for f in ("HOTA", "DetA", "AssA"):
            assert got[f][b] == pytest.approx(100 * float(np.mean(want[f])), abs=1e-9)


def test_full_sample_equals_evaluate_combined(evaluated) -> None:
    for tracker in ("a", "b"):
        for cls in ("car", "pedestrian"):
            full = full_sample(unit_counts(_units(evaluated, tracker, cls)))
            for f in ("HOTA", "DetA", "AssA"):
                assert full[f] == pytest.approx(evaluated.summary[tracker][cls][f], abs=1e-9)


def test_identical_units_give_a_point_interval(evaluated) -> None:
    one = evaluated.details["a"]["car"][SEQS[0]]["HOTA"]
    units = unit_counts([one] * 5)
    point = full_sample(units)
    ivs = paired_intervals({"a": {"car": units}}, {"a": {"car": point}},
                           resample_weights(5, 200, np.random.default_rng(0)), None)
    for f in ("HOTA", "DetA", "AssA"):
        lo, hi = ivs.intervals["a"]["car"][f"{f}_ci"]
        assert lo == pytest.approx(point[f], abs=1e-9) and hi == pytest.approx(point[f], abs=1e-9)
    assert ivs.differences == {}


def test_paired_difference_of_a_tracker_with_itself_is_zero(evaluated) -> None:
    units = unit_counts(_units(evaluated, "a", "car"))
    points = {k: {"car": evaluated.summary["a"]["car"]} for k in ("base", "same")}
    weights = resample_weights(len(SEQS), 300, np.random.default_rng(1))
    ivs = paired_intervals({"base": {"car": units}, "same": {"car": units}}, points, weights, "base")
    assert set(ivs.differences) == {"same"}
    for f in ("HOTA", "DetA", "AssA"):
        assert ivs.differences["same"]["car"][f] == 0.0
        assert ivs.differences["same"]["car"][f"{f}_ci"] == [0.0, 0.0]
        lo, hi = ivs.intervals["same"]["car"][f"{f}_ci"]
        assert lo < hi  # three different sequences do vary


def test_paired_difference_of_two_trackers(evaluated) -> None:
    """b - a: the reported difference, and an interval the same as recomputing both on the same draws."""
    units = {k: {"car": unit_counts(_units(evaluated, k, "car"))} for k in ("a", "b")}
    weights = resample_weights(len(SEQS), 400, np.random.default_rng(2))
    ivs = paired_intervals(units, evaluated.summary, weights, "a")
    d = ivs.differences["b"]["car"]
    summary = evaluated.summary
    assert d["HOTA"] == pytest.approx(summary["b"]["car"]["HOTA"] - summary["a"]["car"]["HOTA"])
    by_hand = recombine(units["b"]["car"], weights)["HOTA"] - recombine(units["a"]["car"], weights)["HOTA"]
    assert d["HOTA_ci"] == pytest.approx(list(percentile_interval(by_hand)), abs=1e-9)


def test_resample_weights_are_deterministic_multiplicities() -> None:
    w = resample_weights(7, 1000, np.random.default_rng([5, 1]))
    assert w.shape == (1000, 7) and (w.sum(axis=1) == 7).all() and (w >= 0).all()
    assert np.array_equal(w, resample_weights(7, 1000, np.random.default_rng([5, 1])))
    assert not np.array_equal(w, resample_weights(7, 1000, np.random.default_rng([6, 1])))
    # each unit is drawn once per resample on average
    assert w.mean() == pytest.approx(1.0, abs=0.05)


def test_percentile_interval_and_config() -> None:
    assert percentile_interval(np.arange(101.0)) == pytest.approx((2.5, 97.5))
    assert percentile_interval(np.arange(101.0), 0.5) == pytest.approx((25.0, 75.0))
    with pytest.raises(ValueError):
        BootstrapConfig(level=1.0)
    with pytest.raises(ValueError):
        BootstrapConfig(window_frames=0)


@given(st.integers(1, 2000), st.integers(1, 100))
def test_frame_windows_partition_the_sequence(n: int, window: int) -> None:
    w = frame_windows(n, window)
    assert len(w) == max(1, n // window)
    assert w[0][0] == 0 and w[-1][1] == n
    assert all(a[1] == b[0] for a, b in zip(w[:-1], w[1:], strict=True))
    lengths = [b - a for a, b in w]
    assert max(lengths) - min(lengths) <= 1 and min(lengths) >= min(window, n)


def _datas(kitti_tracking: Path, trackers: Path, seq: str) -> list[dict]:
    cfg = EvalConfig(sim="2d", classes=("car", "pedestrian"), metrics=("hota",))
    root = TrackingRoot(kitti_tracking)
    n = sequence_lengths(root, [seq])[seq]
    gt = read_tracking_file(root.label_path(seq), n)
    trk = read_tracking_file(trackers / "a" / "data" / f"{seq}.txt", n)
    return preprocess_sequence(scored_sequence(seq, n, "2d", gt, trk, None), [CLASS_RULES["car"]], cfg)


def test_a_window_over_a_whole_sequence_scores_as_it(kitti_tracking: Path, trackers: Path) -> None:
    data = _datas(kitti_tracking, trackers, "0012")[0]
    whole = _eval(data)
    win = _eval(window_data(data, 0, data["num_timesteps"]))
    for f in ("HOTA_TP", "HOTA_FN", "HOTA_FP", "AssA", "DetA", "HOTA", "LocA"):
        assert np.allclose(win[f], whole[f])


def test_window_data_keeps_identities_and_counts(kitti_tracking: Path, trackers: Path) -> None:
    data = _datas(kitti_tracking, trackers, "0014")[0]
    a, b = 30, 55
    win = window_data(data, a, b)
    assert win["num_timesteps"] == b - a and len(win["gt_ids"]) == b - a
    assert win["num_gt_dets"] == sum(len(i) for i in data["gt_ids"][a:b])
    assert win["num_tracker_dets"] == sum(len(i) for i in data["tracker_ids"][a:b])
    for key, count in (("gt_ids", "num_gt_ids"), ("tracker_ids", "num_tracker_ids")):
        old = np.concatenate(data[key][a:b])
        new = np.concatenate(win[key])
        assert sorted(set(new.tolist())) == list(range(win[count]))
        # the relabelling is one-to-one: same original id <-> same new id
        pairs = set(zip(old.tolist(), new.tolist(), strict=True))
        assert len(pairs) == len(set(old.tolist())) == len(set(new.tolist()))
    for t in range(b - a):
        assert np.array_equal(win["similarity_scores"][t], data["similarity_scores"][a + t])
    # the windows' detection counts add up to the sequence's
    wins = [_eval(window_data(data, s, e)) for s, e in frame_windows(data["num_timesteps"], 20)]
    whole = _eval(data)
    assert sum(w["HOTA_TP"][0] + w["HOTA_FN"][0] for w in wins) == pytest.approx(whole["HOTA_TP"][0]
                                                                              + whole["HOTA_FN"][0])


def test_evaluate_units(kitti_tracking: Path, trackers: Path, evaluated) -> None:
    names, units = evaluate_units(kitti_tracking, trackers, SEQS, 25, config=EvalConfig(classes=("car",)))
    lengths = sequence_lengths(TrackingRoot(kitti_tracking), SEQS)
    assert len(names) == sum(len(frame_windows(lengths[s], 25)) for s in SEQS)
    assert names[0] == "0012[0:26]" and set(units) == {"a", "b"} and len(units["a"]["car"]) == len(names)
    # the windows' ground-truth detections add up to the sequences'
    gt = sum(u["HOTA_TP"][0] + u["HOTA_FN"][0] for u in units["a"]["car"])
    want = sum(evaluated.details["a"]["car"][s]["HOTA"]["HOTA_TP"][0]
               + evaluated.details["a"]["car"][s]["HOTA"]["HOTA_FN"][0] for s in SEQS)
    assert gt == pytest.approx(want)
    # one window per sequence: the units are the sequences
    _, whole = evaluate_units(kitti_tracking, trackers, SEQS, 10_000, config=EvalConfig(classes=("car",)))
    for s, u in zip(SEQS, whole["b"]["car"], strict=True):
        assert np.allclose(u["HOTA"], evaluated.details["b"]["car"][s]["HOTA"]["HOTA"])
