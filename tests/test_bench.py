"""`dft bench` end to end at tiny sizes: the SPEC results.json, the 2D table, timings, plots, markdown;
with a KITTI-layout ROOT and given detections through the CLI; and the joint model's wiring."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pytest
from dft_cli.main import app
from test_flow_world import build_world
from typer.testing import CliRunner

from dft_bench.bench import BASELINE_KEYS, MODEL_KEY, _synth_root, model_status, run_bench, tiny_config
from dft_bench.trackers.runner import TrackerSpec, run_tracker
from dft_data.kitti import TrackingRoot, write_tracking_labels

FIELDS = {"HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr", "MOTA", "MOTP", "IDF1", "IDSW"}


def test_embedded_bench_writes_the_spec_results(tmp_path: Path) -> None:
    cfg = replace(tiny_config(), with_model=False)
    res = run_bench(tmp_path / "b", config=cfg, seed=0)
    out = tmp_path / "b"
    results = json.loads((out / "results.json").read_text())
    assert set(results) == {"val", "hard"}
    for ds in ("val", "hard"):
        assert set(results[ds]) == set(BASELINE_KEYS)
        for key in BASELINE_KEYS:
            assert set(results[ds][key]) == {"car", "pedestrian"}
            for m in results[ds][key].values():
                assert set(m) == FIELDS
                assert 0.0 <= m["HOTA"] <= 100.0
    assert results["val"]["ab3dmot"]["car"]["HOTA"] > 20
    two_d = json.loads((out / "results_2d.json").read_text())
    assert set(two_d) == {"val", "hard"} and set(two_d["val"]) == set(BASELINE_KEYS)
    timings = json.loads((out / "timings.json").read_text())
    for ds in ("val", "hard"):
        for key in BASELINE_KEYS:
            assert timings[ds][key]["frames"] == 12 and timings[ds][key]["fps"] > 0
    for ds in ("val", "hard"):
        for sim in ("3d", "2d"):
            png = out / "plots" / f"hota_{ds}_{sim}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results.md").read_text()
    assert "## hard, 3d similarity" in md and "detflowtrack+icp" in md and "Tracking speed" in md
    assert (out / "data" / "hard" / "perturbations.csv").is_file()
    assert res.results == results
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
    assert set(results) == {"val", "hard"} and set(BASELINE_KEYS) <= set(results["val"])
    assert "HOTA" in r.output
    # perfect detections: every tracker finds the cars
    assert all(results["val"][k]["car"]["DetA"] > 50 for k in BASELINE_KEYS)
    r = CliRunner().invoke(app, ["bench", str(tmp_path / "nothing"), "--out", str(tmp_path / "o2")])
    assert r.exit_code == 2


def test_model_flow_source_through_detflowtrack(tmp_path: Path) -> None:
    """The bundled joint model: its detections and flow through detflowtrack (needs torch + weights)."""
    model, why = model_status()
    if model is None:
        pytest.skip(why)
    from dft_bench.bench import model_detections
    from dft_bench.trackers.flow_sources import ModelFlow

    root = TrackingRoot(build_world(tmp_path / "root", seqs=1, frames=3))
    model_detections(root, tmp_path / "dets", ["0000"], model)
    s = run_tracker(root, tmp_path / "dets", tmp_path / "out", TrackerSpec("detflowtrack", "model"), ["0000"],
                    flow_source=ModelFlow(model))
    assert s.key == MODEL_KEY and (tmp_path / "out" / MODEL_KEY / "data" / "0000.txt").is_file()
