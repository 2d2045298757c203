"""Fitting the detector model: hand-counted chains, a perfect detector, known parameters recovered from a
large simulated sample, the model JSON, determinism over sequence subsets, the CLI and bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import KITTI_TRACKING
from dft_cli.main import app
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
    scale_of,
    tail_persistence,
)
from dft_bench.detections.model import QUANTILE_LEVELS, DetectorModel
from dft_bench.detections.simulator import Latent, _apply_errors
from dft_data.errors import DftInputError
from dft_data.kitti import (
    TrackingRoot,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
    read_calib,
    write_calib,
    write_tracking_labels,
)

CALIB = read_calib(KITTI_TRACKING / "calib" / "0000.txt")
runner = CliRunner()


def make_root(path: Path, tracks: list[dict], seq: str = "0000", frames: int | None = None) -> TrackingRoot:
    """A label-only KITTI tracking root: each track dict has id, type, frames, start (x, y) lidar,
    velocity (m/frame), occluded; boxes of the type's usual size heading along +x."""
    sizes = {
        "Car": (4.0, 1.7, 1.5),
        "Pedestrian": (0.8, 0.6, 1.75),
        "Cyclist": (1.8, 0.6, 1.7),
        "Van": (5.0, 2.0, 2.2),
    }
    rows = []
    for t in tracks:
        f = np.asarray(t["frames"])
        x = t["start"][0] + t.get("v", (0.0, 0.0))[0] * f
        y = t["start"][1] + t.get("v", (0.0, 0.0))[1] * f
        ln, w, h = sizes[t["type"]]
        boxes = np.column_stack(
            [x, y, np.full(len(f), -1.73 + h / 2), np.full((len(f), 3), (ln, w, h)), np.zeros(len(f))]
        )
        rows.append(
            lidar_boxes_to_labels(
                boxes,
                CALIB,
                t["type"],
                track_ids=np.full(len(f), t["id"]),
                frames=f,
                occluded=np.full(len(f), t.get("occluded", 0)),
            )
        )
    lab = pd.concat(rows, ignore_index=True).sort_values(["frame", "track_id"], kind="stable")
    if frames is not None and lab["frame"].max() < frames - 1:
        # a DontCare row in the last frame fixes the sequence length
        last = lab.iloc[[0]].assign(frame=frames - 1, type="DontCare", track_id=-1)
        lab = pd.concat([lab, last], ignore_index=True)
    write_tracking_labels(path / "training" / "label_02" / f"{seq}.txt", lab.reset_index(drop=True))
    write_calib(path / "training" / "calib" / f"{seq}.txt", CALIB)
    return TrackingRoot(path)


def write_dets(
    root: TrackingRoot, out: Path, seq: str, keep: dict[int, set[int]] | None = None, score: float = 5.0
) -> None:
    """Perfect detections (the labels with a score), only frames ``keep[track]`` of the tracks in ``keep``."""
    lab = root.labels(seq)
    lab = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])]
    if keep is not None:
        ok = [
            keep.get(int(t), None) is None or int(f) in keep[int(t)]
            for t, f in zip(lab["track_id"], lab["frame"], strict=True)
        ]
        lab = lab[ok]
    write_tracking_labels(out / f"{seq}.txt", lab.assign(score=score, track_id=-1).reset_index(drop=True))


def cell_of(model: DetectorModel, cls: str, x: float, occ: int = 0) -> tuple[int, int, int]:
    return int(bin_index(np.array([x]), model.classes[cls].range_edges)[0]), occ, 0


def test_hand_counted_chain(tmp_path: Path) -> None:
    """A car detected in frames 0-4, missed 5-7, detected 8-9: stay 5/6, recover 1/3, first 1; the
    shrinkage keeps a lone cell's own rates; the run-age factors count by hand."""
    root = make_root(tmp_path / "root", [{"id": 1, "type": "Car", "frames": range(10), "start": (15.0, 2.0)}])
    write_dets(root, tmp_path / "dets", "0000", keep={1: {0, 1, 2, 3, 4, 8, 9}})
    m = fit_model(root, tmp_path / "dets", ["0000"])
    ch = m.classes["Car"].detect
    r, o, t = cell_of(m, "Car", 15.0)
    assert ch.p_stay[r][o][t] == pytest.approx(5 / 6, abs=1e-4)
    assert ch.p_recover[r][o][t] == pytest.approx(1 / 3, abs=1e-4)
    assert ch.p_first[r][o][t] == pytest.approx(1.0)
    # other cells shrink towards the class rate, which is the same here
    assert ch.p_stay[0][3][1] == pytest.approx(5 / 6, abs=1e-4)
    # recoveries after 1, 2, 3 misses (frames 6, 7, 8): 0, 0, 1, each expected 1/3; misses after 1 hit
    # (frames 1, 9): 0, after 2 (frame 2): 0, after >= 3 (frames 3, 4, 5): 1, each expected 1/6;
    # 5 pseudo-counts towards 1
    e = 1 / 3
    expected = [(0 + 5) / (e + 5), (0 + 5) / (e + 5), (1 + 5) / (e + 5), 1.0, 1.0, 1.0]
    np.testing.assert_allclose(ch.recover_age_factor, expected, atol=1e-4)
    m1 = 1 / 6
    expected = [5 / (2 * m1 + 5), 5 / (m1 + 5), 6 / (3 * m1 + 5)]
    np.testing.assert_allclose(ch.miss_age_factor, expected, atol=1e-4)
    counts = m.provenance["counts"]["Car"]
    assert counts["true_positives"] == 7 and counts["false_positives"] == 0 and counts["labelled_rows"] == 10
    assert m.provenance["sequences"] == ["0000"]


def test_matching_rule_gates_and_neighbours(tmp_path: Path) -> None:
    """A car detection 1.5 m off matches (gate 2 m), 2.5 m off is a false positive; a car detection on a
    Van is a neighbour detection, not a false positive."""
    root = make_root(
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
    root = make_root(tmp_path / "root", tracks)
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
        detectability_sigma=0.0,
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
    root = make_root(tmp_path / "root", tracks)
    known = _known_model(bundled_model())
    write_simulated_detections(root, tmp_path / "sim", ["0000"], known, seed=5, ab3dmot=False)
    fitted = fit_model(root, tmp_path / "sim", ["0000"]).classes["Car"]
    r, o, t = cell_of(known, "Car", 25.0)
    assert fitted.detect.p_stay[r][o][t] == pytest.approx(0.9, abs=0.015)
    assert fitted.detect.p_recover[r][o][t] == pytest.approx(0.4, abs=0.04)
    assert fitted.detect.detectability_sigma <= 0.25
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
    assert d["version"] == 1 and set(d["classes"]) == {"Car", "Pedestrian", "Cyclist"}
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
    root = make_root(tmp_path / "root", tracks)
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


def test_detector_reach_bounds_the_chain_and_the_simulation(tmp_path: Path) -> None:
    """A car 30 m ahead detected in every frame and one 80 m ahead never: the reach is the detected car's
    forward distance, the far car counts as no hidden track, and simulated detections never come beyond the
    reach."""
    root = make_root(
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


def test_fitted_chain_reproduces_recoveries_of_heterogeneous_tracks(tmp_path: Path) -> None:
    """Known model with easy and hard tracks (detectability sigma 1) and no run-age effects: the hard tracks
    recover more slowly, so the recovery rate falls with the miss age. The model fitted to its output
    (detectability and run-age factors) simulates the same recovery rates by miss age."""
    az = np.linspace(-1.0, 1.0, 12)
    tracks = [
        {"id": i, "type": "Car", "frames": range(400), "start": (25 * np.cos(a), 25 * np.sin(a))}
        for i, a in enumerate(az)
    ]
    root = make_root(tmp_path / "root", tracks)
    car = _known_model(bundled_model()).classes["Car"]
    known = DetectorModel({"Car": replace(car, detect=replace(car.detect, detectability_sigma=1.0))}, {})
    write_simulated_detections(root, tmp_path / "sim", ["0000"], known, seed=7, ab3dmot=False)
    fitted = fit_model(root, tmp_path / "sim", ["0000"])
    write_simulated_detections(root, tmp_path / "again", ["0000"], fitted, seed=8, ab3dmot=False)
    first = _recovery_by_miss_age(root, tmp_path / "sim")
    again = _recovery_by_miss_age(root, tmp_path / "again")
    assert first[0] > first[3] + 0.05
    np.testing.assert_allclose(again, first, atol=0.06)
