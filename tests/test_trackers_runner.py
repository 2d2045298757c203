"""Running trackers over a KITTI tracking root: TrackEval layout, identities, formats, determinism, CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from dft_cli.main import app
from helpers import OBJECTS, build_world
from typer.testing import CliRunner

from dft_bench.trackers.runner import TrackerSpec, parse_tracker_key, run_tracker
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, read_tracking_labels, write_ab3dmot_detections, write_tracking_labels

KEYS = ("ab3dmot", "translation+oracle", "detflowtrack+oracle", "detflowtrack+icp")
FRAMES = 12


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrackingRoot, Path]:
    """The tiny flow world (5 objects, 12 frames) and perfect detections (its labels with score 1)."""
    base = tmp_path_factory.mktemp("trk")
    root = TrackingRoot(build_world(base / "root", seqs=1, frames=FRAMES))
    lab = root.labels("0000")
    lab = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])].assign(score=1.0, track_id=-1)
    write_tracking_labels(base / "dets" / "0000.txt", lab)
    write_ab3dmot_detections(base / "dets_ab3dmot" / "0000.txt", lab)
    return root, base


@pytest.mark.parametrize("key", [*KEYS, "ab3dmot@updated"])
def test_perfect_detections_give_one_id_per_object(world: tuple[TrackingRoot, Path], key: str) -> None:
    root, base = world
    summary = run_tracker(root, base / "dets", base / "out", parse_tracker_key(key), ["0000"])
    path = base / "out" / key / "data" / "0000.txt"
    assert summary.out_dir == base / "out" / key and summary.frames == FRAMES and summary.seconds > 0
    out = read_tracking_labels(path)
    assert "score" in out.columns and len(out.columns) == 18
    gt = root.labels("0000")
    gt = gt[gt["type"].isin(["Car", "Pedestrian", "Cyclist"])]
    n_objects = sum(o[0] in ("Car", "Pedestrian", "Cyclist") for o in OBJECTS)
    assert out["track_id"].nunique() == n_objects
    # AB3DMOT reports coasting tracks: the cyclist, unlabelled in the last frame, is written there once more
    coasting = (out["type"] == "Cyclist") & (out["frame"] == FRAMES - 1)
    assert coasting.sum() == (1 if key == "ab3dmot" else 0)
    if key == "ab3dmot":
        out = out[~coasting]
    # every output row sits on its object's label (camera frame bottom centre within 0.3 m)
    for _, row in out.iterrows():
        same = gt[(gt["frame"] == row["frame"]) & (gt["type"] == row["type"])]
        d = np.hypot(same["x"] - row["x"], same["z"] - row["z"]).min()
        assert d < 0.3
    # one id per ground-truth track
    pairs = set()
    for _, row in out.iterrows():
        same = gt[(gt["frame"] == row["frame"]) & (gt["type"] == row["type"])]
        k = int(np.argmin(np.hypot(same["x"] - row["x"], same["z"] - row["z"])))
        pairs.add((int(same["track_id"].iloc[k]), int(row["track_id"])))
    assert len({g for g, _ in pairs}) == len(pairs)


def test_ab3dmot_csv_and_kitti_results_track_alike_and_reruns_are_identical(
    world: tuple[TrackingRoot, Path],
) -> None:
    root, base = world
    spec = TrackerSpec("detflowtrack", "oracle")
    run_tracker(root, base / "dets", base / "a", spec, ["0000"])
    run_tracker(root, base / "dets", base / "b", spec, ["0000"])
    run_tracker(root, base / "dets_ab3dmot", base / "c", spec, ["0000"])
    a = (base / "a" / spec.key / "data" / "0000.txt").read_bytes()
    assert a == (base / "b" / spec.key / "data" / "0000.txt").read_bytes()
    icp = TrackerSpec("detflowtrack", "icp")
    run_tracker(root, base / "dets", base / "d", icp, ["0000"])
    run_tracker(root, base / "dets", base / "e", icp, ["0000"])
    assert (base / "d" / icp.key / "data" / "0000.txt").read_bytes() == (
        base / "e" / icp.key / "data" / "0000.txt"
    ).read_bytes()
    c = read_tracking_labels(base / "c" / spec.key / "data" / "0000.txt")
    ka = read_tracking_labels(base / "a" / spec.key / "data" / "0000.txt")
    assert ka["track_id"].tolist() == c["track_id"].tolist()
    np.testing.assert_allclose(ka[["x", "y", "z", "ry"]], c[["x", "y", "z", "ry"]], atol=1e-5)


def test_missing_scan_is_bridged(world: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    """A frame without a scan: the flow trackers move boxes by the ego motion there, and do not crash."""
    root, base = world
    copy = build_world(tmp_path / "root", seqs=1, frames=FRAMES)
    (copy / "training" / "velodyne" / "0000" / "000005.bin").unlink()
    tr = TrackingRoot(copy)
    assert tr.missing_scans("0000") == [5]
    s = run_tracker(tr, base / "dets", tmp_path / "out", TrackerSpec("detflowtrack", "icp"), ["0000"])
    assert s.frames == FRAMES
    out = read_tracking_labels(tmp_path / "out" / "detflowtrack+icp" / "data" / "0000.txt")
    assert out["track_id"].nunique() <= 6


def test_specs_and_bad_input(world: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    root, base = world
    assert parse_tracker_key("detflowtrack+icp") == TrackerSpec("detflowtrack", "icp")
    assert TrackerSpec("ab3dmot").key == "ab3dmot" and TrackerSpec("ab3dmot").min_score is None
    assert parse_tracker_key("ab3dmot@updated", 0.5) == TrackerSpec("ab3dmot", None, 0.5, "updated")
    assert parse_tracker_key("ab3dmot@updated").key == "ab3dmot@updated"
    for bad in (("ab3dmot", "icp"), ("detflowtrack", None), ("kalman", None), ("translation", "magic"),
                ("ab3dmot", None, None, "coasting"), ("translation", "icp", None, "updated")):
        with pytest.raises(ValueError):
            TrackerSpec(*bad)
    with pytest.raises(DftInputError, match="missing"):
        run_tracker(root, tmp_path, tmp_path / "out", TrackerSpec("ab3dmot"), ["0000"])


def test_cli_track_and_simdets(world: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    root, base = world
    runner = CliRunner()
    r = runner.invoke(app, ["simdets", str(root.path), str(tmp_path / "sim"), "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "sim" / "0000.txt").is_file() and (tmp_path / "sim" / "ab3dmot" / "0000.txt").is_file()
    r = runner.invoke(
        app,
        ["track", str(root.path), str(tmp_path / "sim"), str(tmp_path / "out"), "--tracker", "detflowtrack",
         "--flow", "icp", "--no-progress"],
    )
    assert r.exit_code == 0, r.output
    assert "detflowtrack+icp" in r.output
    assert (tmp_path / "out" / "detflowtrack+icp" / "data" / "0000.txt").is_file()
    r = runner.invoke(app, ["track", str(root.path), str(tmp_path / "nope"), str(tmp_path / "o2")])
    assert r.exit_code == 2 and "detection folder missing" in r.output
    sim = str(tmp_path / "sim")
    r = runner.invoke(app, ["track", str(root.path), sim, str(tmp_path / "o3"), "--tracker=x"])
    assert r.exit_code == 2 and "unknown tracker" in r.output
    assert not (tmp_path / "o3").exists()
    r = runner.invoke(app, ["track", str(root.path), sim, str(tmp_path / "o5"), "--tracker", "detflowtrack"])
    assert r.exit_code == 2 and "needs a flow source (oracle, icp, model)" in r.output
    r = runner.invoke(app, ["track", str(root.path), sim, str(tmp_path / "o6"), "--report", "updated",
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o6" / "ab3dmot@updated" / "data" / "0000.txt").is_file()
    r = runner.invoke(app, ["track", str(root.path), sim, str(tmp_path / "o7"), "--tracker", "translation",
                            "--flow", "oracle", "--report", "updated"])
    assert r.exit_code == 2 and "--report is an ab3dmot option" in r.output
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "0000.txt").write_text("0 -1 Car 0 0 0.1 10 10 50 50 1.5 1.6 3.9 1.0 1.5 20.0 0.1 oops\n")
    r = runner.invoke(app, ["track", str(root.path), str(bad), str(tmp_path / "o4"), "--no-progress"])
    assert r.exit_code == 2 and "0000.txt:1" in r.output


def test_cli_track_refuses_flow_trackers_without_scans(shared_data: Path, tmp_path: Path) -> None:
    """The label-only real root has no velodyne: a flow tracker would score nothing meaningful there."""
    runner = CliRunner()
    root, dets = shared_data / "kitti_tracking", shared_data / "detections" / "pointrcnn"
    for tracker in ("translation", "detflowtrack"):
        r = runner.invoke(app, ["track", str(root), str(dets), str(tmp_path / "o"), "--tracker", tracker,
                                "--flow", "oracle", "--seqs", "12"])
        assert r.exit_code == 2 and "no scans" in r.output and "sequence 0012" in r.output
        assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_cli_track_on_a_testing_root(world: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    """A KITTI testing root has scans, calib and oxts but no labels: ab3dmot and icp flow run there."""
    root, base = world
    test_root = tmp_path / "kitti"
    shutil.copytree(root.base, test_root / "testing", ignore=shutil.ignore_patterns("label_02", "sim_flow"))
    runner = CliRunner()
    for extra in ([], ["--tracker", "detflowtrack", "--flow", "icp"]):
        r = runner.invoke(app, ["track", str(test_root), str(base / "dets"), str(tmp_path / "out"),
                                "--subset", "testing", "--no-progress", *extra])
        assert r.exit_code == 0, r.output
    assert (tmp_path / "out" / "ab3dmot" / "data" / "0000.txt").stat().st_size > 0
    assert (tmp_path / "out" / "detflowtrack+icp" / "data" / "0000.txt").stat().st_size > 0
    r = runner.invoke(app, ["track", str(test_root), str(base / "dets"), str(tmp_path / "o2"),
                            "--subset", "testing", "--tracker", "detflowtrack", "--flow", "oracle"])
    assert r.exit_code == 2 and "needs the ground-truth labels" in r.output
    r = runner.invoke(app, ["track", str(test_root), str(base / "dets"), str(tmp_path / "o3"),
                            "--subset", "x"])
    assert r.exit_code == 2 and "training or testing" in r.output


def test_run_tracker_reports_every_frame_through_its_callback(world: tuple[TrackingRoot, Path],
                                                              tmp_path: Path) -> None:
    root, base = world
    calls: list[tuple[int, int]] = []
    run_tracker(root, base / "dets", tmp_path / "out", parse_tracker_key("ab3dmot"), ["0000"],
                progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, FRAMES) for k in range(1, FRAMES + 1)]
