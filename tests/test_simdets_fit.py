"""Fitting the detector model: hand-counted chains, a perfect detector, known parameters recovered from a
large simulated sample, the model JSON, determinism over sequence subsets, the CLI and bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from dft_cli.main import app
from helpers import KITTI_TRACKING, REAL_CALIB, make_label_root, write_dets
from numpy.typing import NDArray
from typer.testing import CliRunner

from dft_bench.detections import (
    bundled_model,
    fit_model,
    load_model,
    match_sequence,
    model_from_dict,
    model_to_dict,
    save_model,
    simulate_sequence,
    write_simulated_detections,
)
from dft_bench.detections.fit import (
    bin_index,
    box_errors,
    conditional_logit,
    lag_pairs,
    memory_of,
    mixture_cdf,
    quality_bin,
    range_weights,
    row_quantiles,
    scale_of,
    tail_persistence,
)
from dft_bench.detections.model import QUANTILE_LEVELS, AnchorOffset, DetectChain, DetectorModel
from dft_bench.detections.simulator import Latent, _apply_errors, _latent_params, _Out, _simulate_track
from dft_data.errors import DftInputError
from dft_data.kitti import (
    TrackingRoot,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
    read_calib,
    write_tracking_labels,
)

CALIB = read_calib(REAL_CALIB)
runner = CliRunner()


def cell_of(model: DetectorModel, cls: str, x: float, occ: int = 0) -> tuple[int, int, int]:
    return int(bin_index(np.array([x]), model.classes[cls].range_edges)[0]), occ, 0


def test_hand_counted_chain(tmp_path: Path) -> None:
    """A car detected in frames 0-4, missed 5-7, detected 8-9: first 1; the shrinkage gives every cell the
    lone cell's rates; the fitted chain is the maximum of the hand-written likelihood."""
    track = {"id": 1, "type": "Car", "frames": range(10), "start": (15.0, 2.0)}
    root = make_label_root(tmp_path / "root", [track])
    write_dets(root, tmp_path / "dets", "0000", keep={1: {0, 1, 2, 3, 4, 8, 9}})
    m = fit_model(root, tmp_path / "dets", ["0000"])
    ch = m.classes["Car"].detect
    r, o, t = cell_of(m, "Car", 15.0)
    assert ch.p_first[r][o][t] == pytest.approx(1.0, abs=1e-4)
    # other cells shrink towards the class rate, which is the lone cell's here
    assert ch.p_stay[0][3][1] == pytest.approx(ch.p_stay[r][o][t], abs=1e-4)
    assert ch.p_recover[0][3][1] == pytest.approx(ch.p_recover[r][o][t], abs=1e-4)
    assert ch.miss_age_factor[-1] == 1.0 and ch.recover_age_factor[0] == 1.0
    hits = [True] * 5 + [False] * 3 + [True] * 2

    def loglik(chain: DetectChain) -> float:
        return np.log(_chain_probability(hits, chain, (r, o, t)))

    best = loglik(ch)
    for field, delta in (("p_stay", 0.03), ("p_recover", 0.05), ("p_stay", -0.03), ("p_recover", -0.05)):
        table = np.asarray(getattr(ch, field)) + delta
        assert loglik(replace(ch, **{field: table.tolist()})) <= best + 1e-3
    assert m.provenance["counts"]["Car"]["true_positives"] == 7
    counts = m.provenance["counts"]["Car"]
    assert counts["false_positives"] == 0 and counts["labelled_rows"] == 10
    assert m.provenance["sequences"] == ["0000"]


def _chain_probability(hits: list[bool], ch: DetectChain, cell: tuple[int, int, int]) -> float:
    """P(outcomes of one track (consecutive frames) | detected at least once) under a chain (independent
    implementation: a loop over the frames, u integrated on a fine grid)."""
    from scipy.special import expit

    s = ch.detectability_sigma
    u = np.linspace(-8.0, 8.0, 4001)
    dens = np.exp(-0.5 * u**2)
    dens /= dens.sum()
    tables = (ch.p_first, ch.p_stay, ch.p_recover)
    a = [float(conditional_logit(np.array([np.asarray(t)[cell]]), sk)[0])
         for t, sk in zip(tables, s, strict=True)]

    def path(states: list[bool]) -> np.ndarray:
        p = np.ones_like(u)
        age = 0
        for i, d in enumerate(states):
            to_end = len(states) - 1 - i
            el, eh = (f[to_end] if to_end < len(f) else 1.0 for f in (ch.end_loss_factor, ch.end_hit_factor))
            if i == 0:
                q = expit(a[0] + s[0] * u) * eh
            elif states[i - 1]:
                q = 1 - (1 - expit(a[1] + s[1] * u)) * ch.miss_age_factor[min(age, 3) - 1] * el
            else:
                q = expit(a[2] + s[2] * u) * ch.recover_age_factor[min(age, 6) - 1] * eh
            q = np.clip(q, 0.0, 1.0)
            p = p * (q if d else 1 - q)
            age = age + 1 if i > 0 and states[i - 1] == d else 1
        return p

    return float((path(hits) * dens).sum() / ((1 - path([False] * len(hits))) * dens).sum())


def test_matching_rule_gates_and_neighbours(tmp_path: Path) -> None:
    """A car detection 1.5 m off matches (gate 2 m), 2.5 m off is a false positive; a car detection on a
    Van is a neighbour detection, not a false positive."""
    root = make_label_root(
        tmp_path / "root",
        [
            {"id": 1, "type": "Car", "frames": [0, 1], "start": (15.0, 2.0)},
            {"id": 2, "type": "Van", "frames": [0, 1], "start": (25.0, -4.0)},
        ],
    )
    boxes = np.array(
        [
            [16.5, 2.0, -0.98, 4.0, 1.7, 1.5, 0.0],
            [17.5, 2.0, -0.98, 4.0, 1.7, 1.5, 0.0],
            [25.0, -4.0, -0.63, 4.0, 1.7, 1.5, 0.0],
        ]
    )
    dets = lidar_boxes_to_labels(
        boxes, CALIB, "Car", frames=np.array([0, 1, 0]), scores=np.array([5.0, 5.0, 2.0])
    )
    write_tracking_labels(tmp_path / "dets" / "0000.txt", dets)
    m = match_sequence(root, tmp_path / "dets", "0000").classes["Car"]
    status = {
        (int(f), round(float(x), 1)): int(s)
        for f, x, s in zip(m.dets["frame"], m.det_boxes[:, 0], m.status, strict=True)
    }
    assert status == {(0, 16.5): 1, (1, 17.5): 0, (0, 25.0): 2}
    assert sorted(m.gt_det.tolist())[0] == -1 and (m.gt_det >= 0).sum() == 1
    assert (m.nb_det >= 0).sum() == 1


def test_perfect_detector_gives_recall_one_and_no_false_positives(tmp_path: Path) -> None:
    tracks = [
        {"id": i, "type": "Car", "frames": range(40), "start": (8.0 + 6 * i, 3.0 * (i % 2)), "v": (0.3, 0.0)}
        for i in range(5)
    ]
    tracks.append(
        {"id": 9, "type": "Pedestrian", "frames": range(40), "start": (12.0, -4.0), "v": (0.0, 0.05)}
    )
    root = make_label_root(tmp_path / "root", tracks)
    write_dets(root, tmp_path / "dets", "0000")
    m = fit_model(root, tmp_path / "dets", ["0000"])
    for cls in ("Car", "Pedestrian"):
        cm = m.classes[cls]
        assert np.all(np.asarray(cm.detect.p_stay) == 1.0) and np.all(np.asarray(cm.detect.p_first) == 1.0)
        assert cm.fp.birth_free == 0 and all(v == 0 for v in cm.fp.birth_per_object.values())
        assert cm.fp.birth_default == 0
        np.testing.assert_allclose(cm.errors.quantiles, 0.0, atol=1e-4)
        assert cm.detect.p_hidden == tuple(0.0 for _ in cm.detect.p_hidden)
    # simulating with it reproduces the labels, scores on its scale
    sim = simulate_sequence(root, "0000", m, seed=0)
    lab = root.labels("0000")
    assert len(sim) == len(lab)
    np.testing.assert_allclose(np.sort(sim["z"].to_numpy()), np.sort(lab["z"].to_numpy()), atol=1e-4)
    np.testing.assert_allclose(sim["score"], 5.0)


def _known_model(base: DetectorModel) -> DetectorModel:
    """The bundled model with known Car parameters: stay 0.9, recover 0.4, first 0.8, no run-age effects or
    heterogeneity,
    radial error N(0, 0.2) with memory (0.6, 0.95, 0.3), no other errors, 0.5 free false positives a frame
    living 1, 2 or 3 frames with probabilities 0.5, 0.3, 0.2, no anchored ones."""
    from scipy.stats import norm

    car = base.classes["Car"]
    det = car.detect
    shape = np.asarray(det.p_stay).shape
    n_q = len(car.errors.quantiles)
    q = np.zeros((n_q, 7, len(QUANTILE_LEVELS)))
    q[:, 0, :] = norm.ppf(QUANTILE_LEVELS) * 0.2
    memory = [[0.6, 0.95, 0.3]] + [[0.0, 0.0, 0.0]] * 6
    detect = replace(
        det,
        p_stay=np.full(shape, 0.9).tolist(),
        p_recover=np.full(shape, 0.4).tolist(),
        p_first=np.full(shape, 0.8).tolist(),
        recover_age_factor=(1.0,) * 6,
        miss_age_factor=(1.0,) * 3,
        end_loss_factor=(1.0,) * 3,
        end_hit_factor=(1.0,) * 3,
        detectability_sigma=(0.0, 0.0, 0.0),
        p_hidden=tuple(0.0 for _ in det.p_hidden),
    )
    errors = replace(
        car.errors,
        quantiles=q.tolist(),
        correlation=np.eye(7).tolist(),
        memory=memory,
        scale_sigma=0.0,
        flip_start=tuple(0.0 for _ in car.errors.flip_start),
    )
    fp = replace(
        car.fp,
        birth_per_object={},
        birth_default=0.0,
        birth_free=0.5,
        lifetime=(0.5, 0.3, 0.2),
        free_range=tuple(np.linspace(45.0, 75.0, len(QUANTILE_LEVELS))),
        free_azimuth=tuple(np.linspace(-1.4, 1.4, len(QUANTILE_LEVELS))),
    )
    neighbour = replace(car.neighbour, p_first=0.0, p_stay=0.0, p_recover=0.0)
    return DetectorModel({"Car": replace(car, detect=detect, errors=errors, fp=fp, neighbour=neighbour)}, {})


def test_known_parameters_are_recovered(tmp_path: Path) -> None:
    """Simulate 12 parked cars (25 m away, 4.5 m apart) x 400 frames with known parameters (false positives
    45-75 m away), fit the simulated detections: recovered within sampling tolerance."""
    az = np.linspace(-1.0, 1.0, 12)
    tracks = [
        {"id": i, "type": "Car", "frames": range(400), "start": (25 * np.cos(a), 25 * np.sin(a))}
        for i, a in enumerate(az)
    ]
    root = make_label_root(tmp_path / "root", tracks)
    known = _known_model(bundled_model())
    write_simulated_detections(root, tmp_path / "sim", ["0000"], known, seed=5, ab3dmot=False)
    fitted = fit_model(root, tmp_path / "sim", ["0000"]).classes["Car"]
    r, o, t = cell_of(known, "Car", 25.0)
    assert fitted.detect.p_stay[r][o][t] == pytest.approx(0.9, abs=0.015)
    assert fitted.detect.p_recover[r][o][t] == pytest.approx(0.4, abs=0.04)
    assert np.abs(fitted.detect.detectability_sigma).max() <= 0.25
    np.testing.assert_allclose(fitted.detect.recover_age_factor, 1.0, atol=0.2)
    np.testing.assert_allclose(fitted.detect.miss_age_factor, 1.0, atol=0.15)
    qb = int(quality_bin(np.array([r]), np.array([o]), np.array([t]), np.array([True]))[0])  # 10 of 12 cars
    rad = np.asarray(fitted.errors.quantiles)[qb, 0]
    assert rad[QUANTILE_LEVELS.index(0.5)] == pytest.approx(
        0.0, abs=0.045
    )  # slow memory: few effective samples
    iqr = rad[QUANTILE_LEVELS.index(0.8)] - rad[QUANTILE_LEVELS.index(0.2)]
    assert iqr == pytest.approx(2 * 0.8416 * 0.2, rel=0.15)
    w, rs, rf = fitted.errors.memory[0]
    c1 = w * rs + (1 - w) * rf
    assert c1 == pytest.approx(0.6 * 0.95 + 0.4 * 0.3, abs=0.06)
    assert w * rs**10 + (1 - w) * rf**10 == pytest.approx(0.6 * 0.95**10, abs=0.08)
    assert fitted.fp.birth_free == pytest.approx(0.5, rel=0.15)
    np.testing.assert_allclose(fitted.fp.lifetime[:3], [0.5, 0.3, 0.2], atol=0.07)


def test_helpers_known_answers() -> None:
    # bins: lower edges, below the first edge -> bin 0
    np.testing.assert_array_equal(
        bin_index(np.array([-1.0, 0.0, 9.9, 10.0, 75.0]), (0.0, 10.0, 20.0)), [0, 0, 0, 1, 2]
    )
    # lag pairs of a track with a gap
    pairs = lag_pairs(np.array([1, 1, 1, 2, 2]), np.array([0, 1, 3, 0, 1]), 1)
    assert pairs.tolist() == [[0, 1], [3, 4]]
    # a memory made of lag correlations of known parameters is found again
    lags = np.array([1, 2, 3, 5, 10, 20])
    c = 0.6 * 0.95**lags + 0.4 * 0.3**lags
    assert memory_of(c.tolist(), [1000] * 6) == [0.6, 0.95, 0.3]
    assert memory_of(c.tolist(), [3] * 6) == [0.0, 0.0, 0.0]
    # conditional logits keep the population mean
    from scipy.special import expit

    from dft_bench.detections.fit import _GH_W, _GH_X

    a = conditional_logit(np.array([0.1, 0.5, 0.97]), 1.5)
    mean = (expit(a[:, None] + 1.5 * _GH_X) * _GH_W).sum(axis=1)
    np.testing.assert_allclose(mean, [0.1, 0.5, 0.97], atol=1e-6)
    # the scale mixture's CDF against a Monte Carlo one
    rng = np.random.default_rng(0)
    x = rng.standard_normal(200000) * np.exp(0.5 * rng.standard_normal(200000))
    for v in (-2.0, -0.5, 0.0, 1.0):
        assert mixture_cdf(np.array([v]), 0.5)[0] == pytest.approx((x <= v).mean(), abs=0.005)
    # tail persistence: independent rows 5 %, identical rows 100 %; a plain Gaussian copula needs no scale
    z = rng.standard_normal((40000, 3))
    half = np.column_stack([np.arange(20000), np.arange(20000, 40000)])
    assert tail_persistence(z, half) == pytest.approx(0.05, abs=0.01)
    assert tail_persistence(z, np.column_stack([np.arange(100), np.arange(100)])) == 1.0
    apart = np.column_stack([np.arange(5000), np.arange(5000, 10000)])
    sigma, _ = scale_of(z[:20000], apart, np.eye(3), np.zeros((3, 3)), np.random.default_rng(1))
    assert sigma <= 0.1
    # a latent with memory has lag-k correlation w rs^k + (1 - w) rf^k and unit variance
    lat = Latent(np.array([[0.6, 0.95, 0.3]]), rng.standard_normal((2, 20000)))
    z = [lat.value.copy()]
    for _ in range(5):
        lat.step(rng.standard_normal((2, 20000)))
        z.append(lat.value.copy())
    assert np.std(z[-1]) == pytest.approx(1.0, abs=0.03)
    assert np.corrcoef(z[0], z[5])[0, 1] == pytest.approx(0.6 * 0.95**5 + 0.4 * 0.3**5, abs=0.03)


def test_box_errors_round_trip() -> None:
    """Errors measured by box_errors and applied by the simulator give back the detection."""
    rng = np.random.default_rng(3)
    gt = np.column_stack(
        [
            rng.uniform(5, 50, 50),
            rng.uniform(-20, 20, 50),
            rng.uniform(-1, 0, 50),
            rng.uniform(3, 5, 50),
            rng.uniform(1.5, 2, 50),
            rng.uniform(1.4, 1.8, 50),
            rng.uniform(-np.pi, np.pi, 50),
        ]
    )
    det = gt + rng.normal(0, [0.3, 0.3, 0.1, 0.2, 0.1, 0.1, 0.05], (50, 7))
    det[::7, 6] += np.pi
    e, flip = box_errors(gt, det)
    assert flip.sum() == len(det[::7])
    back = np.array([_apply_errors(g, x, f) for g, x, f in zip(gt, e, flip, strict=True)])
    np.testing.assert_allclose(back[:, :6], det[:, :6], atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 6] - det[:, 6]), 1.0, atol=1e-9)


def test_model_json_round_trip_and_bad_files(tmp_path: Path) -> None:
    m = bundled_model()
    save_model(m, tmp_path / "m.json")
    again = load_model(tmp_path / "m.json")
    assert model_to_dict(again) == model_to_dict(m)
    assert again == model_from_dict(json.loads((tmp_path / "m.json").read_text()))
    d = json.loads((tmp_path / "m.json").read_text())
    assert d["version"] == 2 and set(d["classes"]) == {"Car", "Pedestrian", "Cyclist"}
    assert {"sequences", "counts", "command", "detections"} <= set(d["provenance"])
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DftInputError, match="not JSON"):
        load_model(bad)
    del d["classes"]["Car"]["errors"]["memory"]
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match=r"Car\.errors: missing key 'memory'"):
        load_model(bad)
    d = json.loads((tmp_path / "m.json").read_text())
    d["classes"]["Car"]["fp"]["jitter"] = "big"
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match="jitter: expected a number"):
        load_model(bad)
    d["classes"]["Car"]["fp"]["jitter"] = 0.1
    good = d["classes"]["Car"]["fp"]["offset_by_type"]
    d["classes"]["Car"]["fp"]["offset_by_type"] = {"Car": {"distance": [1.0]}}
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match=r"offset_by_type\.Car: missing key 'bearing'"):
        load_model(bad)
    d["classes"]["Car"]["fp"]["offset_by_type"] = [1.0]
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match="offset_by_type: expected an object"):
        load_model(bad)
    d["classes"]["Car"]["fp"]["offset_by_type"] = good
    d["classes"]["Car"]["detect"]["detectability_sigma"] = 0.5
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match="detectability_sigma: expected a list"):
        load_model(bad)
    d = json.loads((tmp_path / "m.json").read_text())
    d["version"] = 1
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match="version 1, this dft reads version 2"):
        load_model(bad)
    d["version"] = 7
    bad.write_text(json.dumps(d))
    with pytest.raises(DftInputError, match="version"):
        load_model(bad)
    with pytest.raises(DftInputError, match="missing"):
        load_model(tmp_path / "nope.json")


def test_simulation_is_deterministic_over_sequence_subsets(tmp_path: Path) -> None:
    root = TrackingRoot(KITTI_TRACKING)
    write_simulated_detections(root, tmp_path / "a", ["0003", "0012"], seed=7)
    write_simulated_detections(root, tmp_path / "b", ["0012"], seed=7)
    write_simulated_detections(root, tmp_path / "c", ["0012"], seed=8)
    a = (tmp_path / "a" / "0012.txt").read_bytes()
    assert a == (tmp_path / "b" / "0012.txt").read_bytes()
    assert a != (tmp_path / "c" / "0012.txt").read_bytes()
    assert (tmp_path / "a" / "ab3dmot" / "0012.txt").is_file()


def test_cli_fit_simulate_and_bad_input(tmp_path: Path) -> None:
    tracks = [
        {"id": i, "type": "Car", "frames": range(30), "start": (10.0 + 7 * i, 0.0), "v": (0.2, 0.0)}
        for i in range(3)
    ]
    root = make_label_root(tmp_path / "root", tracks)
    write_dets(root, tmp_path / "dets", "0000", keep={0: set(range(0, 30, 2))})
    model = tmp_path / "model.json"
    r = runner.invoke(
        app, ["simdets", "fit", str(root.path), str(tmp_path / "dets"), "--out", str(model), "--no-progress"]
    )
    assert r.exit_code == 0, r.output
    m = load_model(model)
    assert m.provenance["command"].startswith("dft simdets fit ") and m.provenance["sequences"] == ["0000"]
    r = runner.invoke(
        app,
        [
            "simdets",
            str(root.path),
            str(tmp_path / "sim"),
            "--model",
            str(model),
            "--seed",
            "2",
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "sim" / "0000.txt").is_file()
    # the default command with the bundled model, options before the arguments
    r = runner.invoke(app, ["simdets", "--seed", "2", str(root.path), str(tmp_path / "sim2")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["simdets", "fit", str(root.path), str(tmp_path / "nope"), "--out", str(model)])
    assert r.exit_code == 2 and "detection folder missing" in r.output
    r = runner.invoke(
        app,
        [
            "simdets",
            "fit",
            str(root.path),
            str(tmp_path / "dets"),
            "--out",
            str(tmp_path / "dets" / "m.json"),
        ],
    )
    assert r.exit_code == 2 and "is inside the input" in r.output
    assert not (tmp_path / "dets" / "m.json").exists()
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1}')
    r = runner.invoke(app, ["simdets", str(root.path), str(tmp_path / "sim3"), "--model", str(bad)])
    assert r.exit_code == 2 and "not a detector model" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "sim3").exists()
    r = runner.invoke(app, ["simdets", "--help"])
    assert r.exit_code == 0 and "fit" in r.output and "compare" in r.output


def test_two_faces_and_quality_bins_known_answers() -> None:
    """One face in view when the ray runs along a box axis (within 15 degrees), two faces on a diagonal view;
    the quality bin is 6 * range bin + 2 * (clear 0, occluded 1, truncated 2) + two faces."""
    from dft_bench.detections.fit import two_faces

    boxes = np.zeros((5, 7))
    boxes[:, 0] = 10.0
    boxes[:, 6] = [0.0, np.pi / 4, np.pi / 2, np.radians(14.0), np.radians(16.0)]
    assert two_faces(boxes).tolist() == [False, True, False, False, True]
    side = np.array([[10.0, 10.0, 0, 4, 2, 1.5, 0.0]])  # ray at 45 degrees to a box heading along +x
    assert two_faces(side).tolist() == [True]
    got = quality_bin(np.array([0, 2, 2, 3]), np.array([0, 1, 1, 0]), np.array([0, 0, 1, 0]),
                      np.array([False, True, False, True]))
    assert got.tolist() == [0, 12 + 2 + 1, 12 + 4, 18 + 1]


def test_range_interpolated_marginals_known_answers() -> None:
    """Per-range-bin tables are mixed linearly between the bins' centres (5, 15, 25 m for edges 0, 10, 20;
    the last bin as wide as the one before), held beyond the first and last centre; a row gets its quality
    level's quantiles of the two nearest bins."""
    lo, hi, w = range_weights(np.array([0.0, 5.0, 10.0, 12.5, 25.0, 40.0]), (0.0, 10.0, 20.0))
    assert lo.tolist() == [0, 0, 0, 0, 2, 2] and hi.tolist() == [1, 1, 1, 1, 2, 2]
    np.testing.assert_allclose(w, [0.0, 0.0, 0.5, 0.75, 0.0, 0.0])
    table = np.array([[[10.0 * b + v, 10.0 * b + v + 1.0]] for b in range(3) for v in range(6)])  # (18, 1, 2)
    got = row_quantiles(table, np.array([3, 0, 5]), np.array([12.5, 2.0, 30.0]), (0.0, 10.0, 20.0))
    np.testing.assert_allclose(got[:, 0], [[0.25 * 3 + 0.75 * 13, 0.25 * 4 + 0.75 * 14], [0, 1], [25, 26]])
    # the bundled car tables: continuous across a bin edge, the bin's own quantiles at its centre
    q = np.asarray(bundled_model().classes["Car"].errors.quantiles)
    edges = bundled_model().classes["Car"].range_edges
    near = row_quantiles(q, np.array([0, 0]), np.array([20.0 - 1e-6, 20.0 + 1e-6]), edges)
    np.testing.assert_allclose(near[0], near[1], atol=1e-5)
    assert np.abs(q[6] - q[12]).max() > 0.01
    np.testing.assert_allclose(row_quantiles(q, np.array([1]), np.array([25.0]), edges)[0], q[12 + 1])


def test_latent_components_keep_their_own_memory_and_the_frame_correlation() -> None:
    """Correlated innovations (:mod:`dft_bench.detections.latent`): every component is a unit normal with
    the lag-k correlation of its own memory, however different the memories, and the components of one frame
    have the wanted correlation, from the first frame on; equal memories need no correction (R = C), and one
    innovation drives two AR(1) processes to the correlation sqrt((1 - a^2)(1 - b^2)) / (1 - a b)."""
    from dft_bench.detections.latent import Latent, _ar_coupling, innovation_correlation

    k = np.sqrt(0.19)
    np.testing.assert_allclose(_ar_coupling(np.array([0.0, 0.9])), [[1.0, k], [k, 1.0]])
    c = np.array([[1.0, 0.5, -0.3], [0.5, 1.0, 0.2], [-0.3, 0.2, 1.0]])
    same = np.tile([0.5, 0.9, 0.2], (3, 1))
    np.testing.assert_allclose(innovation_correlation(c, same), c, atol=1e-9)
    memory = np.array([[0.8, 0.98, 0.3], [0.2, 0.9, 0.1], [0.5, 0.9, 0.0]])
    rng = np.random.default_rng(5)
    n = 60000
    lat = Latent(memory, rng.standard_normal((2, n, 3)), innovation_correlation(c, memory))
    z = [lat.value.copy()]
    for _ in range(5):
        lat.step(rng.standard_normal((2, n, 3)))
        z.append(lat.value.copy())
    for t in (0, 5):
        np.testing.assert_allclose(np.corrcoef(z[t].T), c, atol=0.02)
        np.testing.assert_allclose(z[t].std(axis=0), 1.0, atol=0.02)
    for k in (1, 5):
        want = memory[:, 0] * memory[:, 1] ** k + (1 - memory[:, 0]) * memory[:, 2] ** k
        got = [np.corrcoef(z[0][:, j], z[k][:, j])[0, 1] for j in range(3)]
        np.testing.assert_allclose(got, want, atol=0.015)
    # a slow and a memoryless component share only the fast part: C / h is no correlation matrix and the
    # nearest positive definite one is taken; a purely slow and a purely fast one share nothing
    m_far = np.array([[0.5, 0.99, 0.0], [0.0, 0.0, 0.0]])
    m_apart = np.array([[1.0, 0.99, 0.0], [0.0, 0.0, 0.0]])
    far = innovation_correlation(np.array([[1.0, 0.9], [0.9, 1.0]]), m_far)
    assert np.all(np.linalg.eigvalsh(far) > 0) and np.allclose(np.diag(far), 1.0) and 0.9 < far[0, 1] < 1.0
    apart = innovation_correlation(np.array([[1.0, 0.9], [0.9, 1.0]]), m_apart)
    np.testing.assert_allclose(apart, np.eye(2))


def test_simulated_errors_change_smoothly_across_range_bins() -> None:
    """A car detected in every frame while it drives from 15 to 25 m, in a model whose across-the-ray error
    is +1 m in the 10-20 m bin and -1 m in the 20-30 m bin (every other error 0, no flips): the drawn error
    falls linearly, 1 - 2 (r - 15) / 10, instead of jumping at 20 m (real errors do not jump at a bin
    edge)."""
    cm = bundled_model().classes["Car"]
    table = np.zeros(np.asarray(cm.errors.quantiles).shape)
    table[6:12, 1] = 1.0
    table[12:18, 1] = -1.0
    errors = replace(cm.errors, quantiles=table.tolist(), flip_start=(0.0,) * 8, flip_stay=0.0)
    cm = replace(cm, errors=errors)
    r = np.arange(15.0, 25.01, 0.5)
    size_yaw = np.tile([4.0, 1.8, 1.5, 0.0], (len(r), 1))
    boxes = np.column_stack([r, np.zeros((len(r), 1)), np.full(len(r), -1.0), size_yaw])
    cells = np.column_stack([bin_index(r, cm.range_edges), np.zeros((len(r), 2), dtype=np.int64)])
    out = _Out()
    _simulate_track(np.random.default_rng(0), cm, "Car", np.arange(len(r)), boxes, cells,
                    lambda i, cont, age: 1.0, 0.0, _latent_params(cm), out)
    e, flip = box_errors(boxes, np.asarray(out.boxes))
    assert not flip.any()
    np.testing.assert_allclose(e[:, 1], 1.0 - 2.0 * (r - 15.0) / 10.0, atol=1e-6)
    np.testing.assert_allclose(e[:, [0, 2, 3, 4, 5, 6]], 0.0, atol=1e-6)


def test_detector_reach_bounds_the_chain_and_the_simulation(tmp_path: Path) -> None:
    """A car 30 m ahead detected in every frame and one 80 m ahead never: the reach is the detected car's
    forward distance, the far car counts as no hidden track, and simulated detections never come beyond the
    reach."""
    root = make_label_root(
        tmp_path / "root",
        [
            {"id": 1, "type": "Car", "frames": range(10), "start": (30.0, 2.0)},
            {"id": 2, "type": "Car", "frames": range(10), "start": (80.0, -3.0)},
        ],
    )
    write_dets(root, tmp_path / "dets", "0000", keep={2: set()})
    m = fit_model(root, tmp_path / "dets", ["0000"])
    ch = m.classes["Car"].detect
    assert ch.max_forward == pytest.approx(30.0, abs=0.01)
    assert ch.p_hidden == tuple(0.0 for _ in ch.p_hidden)
    for model in (m, bundled_model()):
        sim = simulate_sequence(root, "0000", model, seed=3)
        boxes = labels_to_lidar_boxes(sim, root.calib("0000"))
        assert len(boxes) and boxes[:, 0].max() <= model.classes["Car"].detect.max_forward + 2.5


def _recovery_by_miss_age(root: TrackingRoot, dets: Path) -> NDArray[np.float64]:
    """Recovery rate after 1, 2, 3 and >= 4 missed frames of the labelled cars of sequence 0000."""
    m = match_sequence(root, dets, "0000").classes["Car"]
    got, n = np.zeros(4), np.zeros(4)
    for _, g in m.gt.assign(hit=m.gt_det >= 0).sort_values("frame").groupby("track_id"):
        age = 0
        for hit in g["hit"]:
            if age > 0:
                n[min(age, 4) - 1] += 1
                got[min(age, 4) - 1] += hit
            age = 0 if hit else age + 1
    return got / n


def test_fitted_chain_of_heterogeneous_tracks_has_no_run_age_effects(tmp_path: Path) -> None:
    """Known model with easy and hard tracks (detectability sigma 1) and no run-age effects, 24 cars x 300
    frames through the simulator: the hard tracks recover more slowly, so the raw recovery rate falls with
    the miss age; the joint fit gives that to the detectability (sigma about 1) and finds no run-age effect
    (recovery factors about 1, where factors measured against the population tables fall with the age)."""
    az = np.linspace(-1.0, 1.0, 12)
    tracks = [
        {"id": 12 * k + i, "type": "Car", "frames": range(300), "start": (r * np.cos(a), r * np.sin(a))}
        for k, r in enumerate((25.0, 35.0))
        for i, a in enumerate(az)
    ]
    root = make_label_root(tmp_path / "root", tracks)
    car = _known_model(bundled_model()).classes["Car"]
    ones = (1.0, 1.0, 1.0)
    known = DetectorModel({"Car": replace(car, detect=replace(car.detect, detectability_sigma=ones))}, {})
    write_simulated_detections(root, tmp_path / "sim", ["0000"], known, seed=7, ab3dmot=False)
    first = _recovery_by_miss_age(root, tmp_path / "sim")
    assert first[0] > first[3] + 0.05
    ch = fit_model(root, tmp_path / "sim", ["0000"]).classes["Car"].detect
    np.testing.assert_allclose(ch.detectability_sigma, 1.0, atol=0.35)
    assert np.mean(ch.recover_age_factor[1:]) == pytest.approx(1.0, abs=0.2)
    assert np.mean(ch.miss_age_factor[:-1]) == pytest.approx(1.0, abs=0.2)
    # (the 24 track ends hold too few events to pin the end factors; the known chain of 300 tracks does)


def _simulate_chain(
    rng: np.random.Generator, n_tracks: int, n_frames: int, load: tuple[float, float, float],
    p: tuple[float, float, float], fm: tuple[float, ...], fr: tuple[float, ...], el: tuple[float, ...],
    eh: tuple[float, ...],
) -> tuple[NDArray, NDArray, NDArray]:
    """Rows (track, frame, detected) of tracks drawn from a known chain in one cell, detectability loadings
    (start, stay, recover) (a loop over frames, independent of the simulator)."""
    from scipy.special import expit

    a = [float(conditional_logit(np.array([v]), sk)[0]) for v, sk in zip(p, load, strict=True)]
    track, frame, hit = [], [], []
    for k in range(n_tracks):
        z = rng.standard_normal()
        prev, age = None, 0
        for f in range(n_frames):
            to_end = n_frames - 1 - f
            e_loss, e_hit = (e[to_end] if to_end < len(e) else 1.0 for e in (el, eh))
            if prev is None:
                q = expit(a[0] + load[0] * z) * e_hit
            elif prev:
                q = 1 - (1 - expit(a[1] + load[1] * z)) * fm[min(age, len(fm)) - 1] * e_loss
            else:
                q = expit(a[2] + load[2] * z) * fr[min(age, len(fr)) - 1] * e_hit
            d = bool(rng.random() < min(max(q, 0.0), 1.0))
            age = age + 1 if prev is not None and d == prev else 1
            prev = d
            track.append(k)
            frame.append(f)
            hit.append(d)
    return np.asarray(track), np.asarray(frame), np.asarray(hit)


def test_joint_chain_fit_recovers_a_known_chain() -> None:
    """300 tracks x 100 frames from detectability loadings (start, stay, recover) (1, 1, 0.3) with run-age
    effects (freshly re-acquired tracks lost 1.6 times as often, recovery after 2-3 misses 0.8 / 0.7 times
    the first) and misses at the tracks' ends (loss 3 / 2 times as likely, starts and recoveries 0.3 / 0.7
    times as likely in the last / second last frame): the
    joint maximum-likelihood fit finds the loadings, the factors and the tables again; its likelihood is
    the hand-written one."""
    from dft_bench.detections.chain import chain_events, chain_log_likelihood, fit_chain_ml

    fm, fr = (1.6, 1.2, 1.0), (1.0, 0.8, 0.7, 0.9, 1.0, 1.0)
    el, eh = (3.0, 2.0, 1.0), (0.3, 0.7, 1.0)
    load = (1.0, 1.0, 0.3)
    t, f, h = _simulate_chain(np.random.default_rng(1), 300, 100, load, (0.8, 0.9, 0.4), fm, fr, el, eh)
    seen = np.isin(t, np.unique(t[h]))
    t, f, h = t[seen], f[seen], h[seen]
    ev = chain_events(t, f, np.zeros((len(t), 3), dtype=np.int64), h)
    counts = [h[ev_rows].mean() for ev_rows in _kind_rows(t, f, h)]
    ml = fit_chain_ml(ev, tuple(np.full((1, 1, 1), c) for c in counts))
    np.testing.assert_allclose(ml.sigma, load, atol=0.25)
    np.testing.assert_allclose(ml.miss_age_factor, fm, rtol=0.1)
    # slower recovery with the miss age trades against the spread of the recovery loading: a looser bound
    np.testing.assert_allclose(ml.recover_age_factor[:3], fr[:3], rtol=0.2)
    np.testing.assert_allclose(ml.end_loss_factor[:2], el[:2], rtol=0.2)
    assert ml.end_hit_factor[0] == pytest.approx(eh[0], rel=0.2)
    assert ml.end_hit_factor[1] == pytest.approx(eh[1], abs=0.35)  # about 70 recoveries: 2 standard errors
    np.testing.assert_allclose([ml.p_first[0, 0, 0], ml.p_stay[0, 0, 0], ml.p_recover[0, 0, 0]],
                               [0.8, 0.9, 0.4], atol=0.03)
    # the likelihood of a few short tracks against the independent one
    ch = replace(bundled_model().classes["Car"].detect, p_first=[[[0.7]]], p_stay=[[[0.85]]],
                 p_recover=[[[0.35]]], miss_age_factor=fm, recover_age_factor=fr, end_loss_factor=el,
                 end_hit_factor=eh,
                 detectability_sigma=(0.8, 0.5, -0.3))
    tracks = [[True, True, False, False, True], [False, True, True, True, False, False, False, True], [True]]
    tt = np.concatenate([np.full(len(x), k) for k, x in enumerate(tracks)])
    ff = np.concatenate([np.arange(len(x)) for x in tracks])
    hh = np.concatenate(tracks)
    ev = chain_events(tt, ff, np.zeros((len(tt), 3), dtype=np.int64), hh)
    tables = (ch.p_first, ch.p_stay, ch.p_recover)
    load = ch.detectability_sigma
    logits = tuple(conditional_logit(np.asarray(x), sk) for x, sk in zip(tables, load, strict=True))
    got = chain_log_likelihood(ev, logits, load, np.asarray(fm), np.asarray(fr), np.r_[el, eh])
    want = sum(np.log(_chain_probability(x, ch, (0, 0, 0))) for x in tracks)
    assert got == pytest.approx(want, abs=1e-3)


def _kind_rows(t: NDArray, f: NDArray, h: NDArray) -> list[NDArray]:
    """Rows of chain starts, rows after a detected row, rows after a missed row (rows sorted by track and
    frame)."""
    cont = np.r_[False, (t[1:] == t[:-1]) & (f[1:] == f[:-1] + 1)]
    prev = np.r_[False, h[:-1]]
    return [np.nonzero(~cont)[0], np.nonzero(cont & prev)[0], np.nonzero(cont & ~prev)[0]]


def test_anchored_false_positive_offsets_by_anchor_type(tmp_path: Path) -> None:
    """Known model: car false positives 1.0-1.5 m from pedestrians (people in groups) and 5-6 m from cars,
    one frame each; 3 cars and 3 pedestrians 20 m apart x 300 frames. The fit gives each anchor type its own
    offsets (the pooled ones mix both), and a type without enough samples falls back to the pooled ones."""
    tracks = [
        {"id": i, "type": typ, "frames": range(300), "start": (15.0 + 20.0 * (i % 3), y)}
        for i, (typ, y) in enumerate([("Car", -10.0)] * 3 + [("Pedestrian", 10.0)] * 3)
    ]
    root = make_label_root(tmp_path / "root", tracks)
    car = _known_model(bundled_model()).classes["Car"]
    n_q = len(QUANTILE_LEVELS)
    bearing = tuple(np.linspace(0.0, np.pi, n_q))
    own = {
        "Pedestrian": AnchorOffset(tuple(np.linspace(1.0, 1.5, n_q)), bearing, (0.0,) * n_q),
        "Car": AnchorOffset(tuple(np.linspace(5.0, 6.0, n_q)), bearing, (0.0,) * n_q),
    }
    fp = replace(car.fp, birth_per_object={"Car": 0.3, "Pedestrian": 0.3}, birth_free=0.0, lifetime=(1.0,),
                 offset_by_type=own)
    known = DetectorModel({"Car": replace(car, fp=fp)}, {})
    write_simulated_detections(root, tmp_path / "sim", ["0000"], known, seed=3, ab3dmot=False)
    fitted = fit_model(root, tmp_path / "sim", ["0000"]).classes["Car"].fp
    assert set(fitted.offset_by_type) == {"Car", "Pedestrian"}
    mid = QUANTILE_LEVELS.index(0.5)
    assert fitted.offset_by_type["Pedestrian"].distance[mid] == pytest.approx(1.25, abs=0.05)
    assert fitted.offset_by_type["Car"].distance[mid] == pytest.approx(5.5, abs=0.1)
    assert fitted.offset_distance[mid] > 2.0  # the pooled table mixes both
    # a type with fewer than MIN_SAMPLES anchored tracks has no table of its own: the simulator pools
    few = replace(fp, birth_per_object={"Car": 0.3, "Pedestrian": 0.02}, offset_by_type=own)
    few_model = DetectorModel({"Car": replace(car, fp=few)}, {})
    write_simulated_detections(root, tmp_path / "few", ["0000"], few_model, seed=3, ab3dmot=False)
    assert set(fit_model(root, tmp_path / "few", ["0000"]).classes["Car"].fp.offset_by_type) == {"Car"}
