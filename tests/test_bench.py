"""`dft bench` end to end at tiny sizes: the SPEC results.json (three sets, intervals), the 2D table,
timings, plots, markdown, determinism; with a KITTI-layout ROOT and given detections through the CLI; a
label-only root (ab3dmot only, the flow trackers n/a); outputs never inside an input; the joint model."""

from __future__ import annotations

import inspect
import json
import os
from dataclasses import replace
from pathlib import Path

import pytest
from dft_cli import bench_cmd
from dft_cli.main import app
from helpers import build_world
from typer.testing import CliRunner

from dft_bench.bench import (
    BASELINE_KEYS,
    DATASETS,
    MODEL_KEY,
    _synth_root,
    model_status,
    run_bench,
    tiny_config,
)
from dft_bench.eval.bootstrap import BootstrapConfig
from dft_bench.trackers.runner import TrackerSpec, run_tracker
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, write_tracking_labels

CI = {"HOTA_ci", "DetA_ci", "AssA_ci"}
FIELDS = {"HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr", "MOTA", "MOTP", "IDF1", "IDSW"}
FIELDS |= {"MT", "PT", "ML", "Frag", "TP", "FN", "FP", "IDR", "IDP", "IDTP", "IDFN", "IDFP", "Dets",
           "GT_Dets", "IDs", "GT_IDs"}  # TrackEval's counts (dft eval --json)
FIELDS |= CI
SETS = {"val", "hard", "hard_gaussian"}


def _check_scores(results: dict, keys: set[str]) -> None:
    assert set(results) == SETS
    for ds in SETS:
        assert set(results[ds]) == keys
        for key in keys:
            assert set(results[ds][key]) == {"car", "pedestrian"}
            for m in results[ds][key].values():
                assert set(m) == FIELDS
                assert 0.0 <= m["HOTA"] <= 100.0
                for f in ("HOTA", "DetA", "AssA"):
                    lo, hi = m[f"{f}_ci"]
                    assert 0.0 <= lo <= hi <= 100.0
                    assert list(m).index(f"{f}_ci") == list(m).index(f) + 1


def test_embedded_bench_writes_the_spec_results(tmp_path: Path) -> None:
    cfg = replace(tiny_config(), with_model=False)
    res = run_bench(tmp_path / "b", config=cfg, seed=0)
    out = tmp_path / "b"
    results = json.loads((out / "results.json").read_text())
    _check_scores(results, set(BASELINE_KEYS))
    assert results["val"]["ab3dmot"]["car"]["HOTA"] > 20
    two_d = json.loads((out / "results_2d.json").read_text())
    _check_scores(two_d, set(BASELINE_KEYS))
    timings = json.loads((out / "timings.json").read_text())
    assert set(timings) == SETS
    for ds in SETS:
        for key in BASELINE_KEYS:
            assert timings[ds][key]["frames"] == 12 and timings[ds][key]["fps"] > 0
    for ds in SETS:
        for sim in ("3d", "2d"):
            png = out / "plots" / f"hota_{ds}_{sim}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results.md").read_text()
    for ds in SETS:
        assert f"## {ds}, 3d similarity" in md and f"## Difference to ab3dmot, {ds}, 2d similarity" in md
    assert "detflowtrack+icp" in md and "Tracking speed" in md
    assert "score threshold for every tracker: none, every detection" in md
    assert "n/a" not in md
    # the hard sets: the paper's uniform one with --seed, the authors' gaussian one with --seed + 1
    for ds, dist, seed in (("hard", "uniform", 0), ("hard_gaussian", "gaussian", 1)):
        manifest = json.loads((out / "data" / ds / "manifest.json").read_text())
        assert manifest["method"] == dist and manifest["options"]["seed"] == seed
        assert (out / "data" / ds / "perturbations.csv").is_file()
    g = json.loads((out / "data" / "hard_gaussian" / "manifest.json").read_text())["options"]
    assert (g["sigma_trans"], g["sigma_yaw_deg"], g["clip_sigmas"]) == (0.5, 10.0, None)
    # one sequence: the units are 4-frame windows, the same for every set; differences to ab3dmot
    boot = json.loads((out / "bootstrap.json").read_text())
    assert boot["unit_names"] == ["0016[0:4]", "0016[4:8]", "0016[8:12]"] == res.units
    assert boot["config"]["n_boot"] == 200 and boot["units"] == "windows of about 4 frames"
    diff = boot["differences"]["3d"]["hard"]["detflowtrack+icp"]["car"]
    want = results["hard"]["detflowtrack+icp"]["car"]["HOTA"] - results["hard"]["ab3dmot"]["car"]["HOTA"]
    assert diff["HOTA"] == pytest.approx(want) and diff["HOTA_ci"][0] <= diff["HOTA_ci"][1]
    assert set(boot["differences"]["3d"]["val"]) == set(BASELINE_KEYS) - {"ab3dmot"}
    assert set(boot["car_hota_drops"]["3d"]) == {"hard", "hard_gaussian"}
    assert res.results == results
    # the same seed gives the same bytes, in another folder too
    run_bench(tmp_path / "c", config=cfg, seed=0)
    for name in ("results.json", "results_2d.json", "bootstrap.json"):
        assert (out / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    # a rerun reuses the synthetic root made with the same options and seed
    manifest = out / "data" / "val" / "manifest.json"
    before = os.stat(manifest).st_mtime_ns
    _synth_root(out / "data" / "val", cfg.synth, 0)
    assert os.stat(manifest).st_mtime_ns == before


def test_cli_bench_with_a_root_and_detections(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", seqs=1, frames=8)
    tr = TrackingRoot(root)
    lab = tr.labels("0000")
    lab = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])].assign(score=1.0, track_id=-1)
    write_tracking_labels(tmp_path / "dets" / "0000.txt", lab)
    args = ["bench", str(root), "--seqs", "0", "--dets", str(tmp_path / "dets"), "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(app, [*args, "--no-model"])
    assert r.exit_code == 0, r.output
    results = json.loads((tmp_path / "o" / "results.json").read_text())
    assert set(results) == SETS and set(BASELINE_KEYS) <= set(results["val"])
    assert "HOTA" in r.output
    # perfect detections: every tracker finds the cars
    assert all(results["val"][k]["car"]["DetA"] > 50 for k in BASELINE_KEYS)
    r = CliRunner().invoke(app, ["bench", str(tmp_path / "nothing"), "--out", str(tmp_path / "o2")])
    assert r.exit_code == 2
    # never into an input: OUT inside ROOT, or DETS where the bench writes
    args = ["bench", str(root), "--seqs", "0", "--out", str(root / "bench"), "--no-model"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and "never writes" in r.output and not (root / "bench").exists()
    with pytest.raises(DftInputError, match="inside what the bench writes"):
        run_bench(tmp_path / "o", root, seqs="0", dets=tmp_path / "o" / "dets" / "hard")


def test_label_only_root_runs_ab3dmot_only(kitti_tracking: Path, tmp_path: Path) -> None:
    """The real label-only KITTI root: no scans, so no flow-based rows, only a one-line n/a."""
    args = ["bench", str(kitti_tracking), "--seqs", "12,14", "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    out = tmp_path / "o"
    _check_scores(json.loads((out / "results.json").read_text()), {"ab3dmot"})
    _check_scores(json.loads((out / "results_2d.json").read_text()), {"ab3dmot"})
    assert set(json.loads((out / "timings.json").read_text())["val"]) == {"ab3dmot"}
    md = (out / "results.md").read_text()
    flow_keys = ", ".join([*BASELINE_KEYS[1:], MODEL_KEY])
    why = f"n/a (not run): {flow_keys}: the root has no lidar scans, and flow-based trackers need the points"
    assert md.count(why) == 1 and why in r.output.replace("\n", " ")
    assert md.count("| translation+oracle |") == 1 and "| ab3dmot | car |" in md  # the speed table only
    assert not list(kitti_tracking.rglob("*bench*"))
    # eleven sequences would be resampled as sequences; here two, so windows unless told otherwise
    cfg = replace(tiny_config(), bootstrap=BootstrapConfig(n_boot=50, min_sequences=2))
    res = run_bench(tmp_path / "s", kitti_tracking, cfg, seqs="12,14")
    assert res.units == ["0012", "0014"] and set(res.results["hard"]) == {"ab3dmot"}
    assert json.loads((tmp_path / "s" / "bootstrap.json").read_text())["units"] == "sequences"


def test_default_output_folders_are_not_the_current_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    for command in (bench_cmd.bench, bench_cmd.demo):
        assert inspect.signature(command).parameters["out"].default is None
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert bench_cmd.default_out("demo") == tmp_path / "cache" / "dft" / "demo"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert bench_cmd.default_out("bench") == Path.home() / ".cache" / "dft" / "bench"
    assert DATASETS == ("val", "hard", "hard_gaussian")


def test_model_flow_source_through_detflowtrack(tmp_path: Path) -> None:
    """The bundled joint model: its detections and flow through detflowtrack (needs torch + weights)."""
    model, why = model_status()
    if model is None:
        pytest.skip(why)
    from dft_bench.bench import model_detections
    from dft_bench.trackers.flow_sources import ModelFlow

    root = TrackingRoot(build_world(tmp_path / "root", seqs=1, frames=3))
    calls: list[tuple[int, int]] = []
    model_detections(root, tmp_path / "dets", ["0000"], model, lambda done, n: calls.append((done, n)))
    assert calls == [(1, 3), (2, 3), (3, 3)]  # one call a scan
    s = run_tracker(root, tmp_path / "dets", tmp_path / "out", TrackerSpec("detflowtrack", "model"), ["0000"],
                    flow_source=ModelFlow(model))
    assert s.key == MODEL_KEY and (tmp_path / "out" / MODEL_KEY / "data" / "0000.txt").is_file()


def test_model_row_encodes_each_scan_once(tmp_path: Path) -> None:
    """The bench writes the model's detections a sequence at a time just before tracking it: the flow
    reuses the detection pass's encodings (one backbone run a scan, warm-up included), the files are those
    of a separate detection pass, and the progress counts every scan once across the sequences."""
    model, why = model_status()
    if model is None:
        pytest.skip(why)
    from dft_bench.bench import _SequenceDetections, model_detections
    from dft_bench.model.api import CACHE_FRAMES
    from dft_bench.trackers.flow_sources import ModelFlow

    root = TrackingRoot(build_world(tmp_path / "root", seqs=2, frames=4))
    seqs = root.sequences()
    model_detections(root, tmp_path / "separate", seqs, model)
    encode = model.model.encode
    runs: list[int] = []

    def counted(*args: object, **kwargs: object) -> object:
        runs.append(1)
        return encode(*args, **kwargs)

    model.clear_cache()
    model.model.encode = counted  # type: ignore[method-assign]
    calls: list[tuple[int, int]] = []
    try:
        detect = _SequenceDetections(root, tmp_path / "dets", seqs, model, lambda d, n: calls.append((d, n)))
        run_tracker(root, tmp_path / "dets", tmp_path / "out", TrackerSpec("detflowtrack", "model"), seqs,
                    flow_source=ModelFlow(model), before_sequence=detect)
    finally:
        del model.model.encode
        model.cache_frames = CACHE_FRAMES
    assert len(runs) == 8 and detect.seconds > 0
    assert calls == [(k, 8) for k in range(1, 9)]
    for seq in seqs:
        written = (tmp_path / "dets" / f"{seq}.txt").read_text()
        assert written == (tmp_path / "separate" / f"{seq}.txt").read_text()
