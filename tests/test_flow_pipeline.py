"""`run_flow` on the tiny world: format, truth, gaps, stride, resume, classes, workers and Dask."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import typer
from dft_cli import flow_cmd
from helpers import ENDING_TRACK, OBJECTS, build_world
from typer.testing import CliRunner

from dft_data.atomic import write_npz
from dft_data.errors import DftInputError
from dft_data.flow.pipeline import FlowConfig, flow_job, read_flow_npz, run_flow
from dft_data.jobs import run_job
from dft_data.kitti.root import TrackingRoot


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_world(tmp_path_factory.mktemp("world"), seqs=2, frames=6)


def _truth(root: Path, seq: str, frame: int) -> dict:
    with np.load(root / "training" / "sim_flow" / seq / f"{frame:06d}.npz") as z:
        return {k: z[k] for k in z.files}


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_format_and_manifest(world: Path, tmp_path: Path) -> None:
    man = run_flow(TrackingRoot(world), tmp_path, FlowConfig(), sequences=["0000", "0001"])
    root = TrackingRoot(world)
    poses = root.lidar_poses("0000")
    for f in range(5):
        d = read_flow_npz(tmp_path / "0000" / f"{f:06d}.npz")
        n = len(root.read_scan("0000", f))
        assert d["flow"].shape == (n, 3) and d["flow"].dtype == np.float32
        assert d["valid"].dtype == bool and d["track_id"].dtype == np.int32
        assert d["frame_to"] == f + 1 and d["method"] == "transformation"
        assert d["lidar_t_SE3_lidar_tm1"].dtype == np.float64
        want = np.linalg.inv(poses[f + 1]) @ poses[f]
        np.testing.assert_allclose(d["lidar_t_SE3_lidar_tm1"], want, atol=1e-7)
    with np.load(tmp_path / "0000" / "000000.npz", allow_pickle=False) as z:
        assert sorted(z.files) == sorted(["flow", "valid", "track_id", "frame_to", "method",
                                          "lidar_t_SE3_lidar_tm1"])
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == man and man["version"] == 1 and man["complete"]
    assert man["method"] == "transformation" and man["options"]["box_margin"] == 0.05
    assert "DontCare" not in man["options"]["classes"] and "Person" in man["options"]["classes"]
    assert man["ego_known"] == {"0000": True, "0001": True}
    assert man["counts"]["pairs"] == 10 and man["skipped_pairs"] == []
    assert man["counts"]["object_points"] == 10 * len(OBJECTS) * 400
    # the ending track's points in the last pair have no box at t
    assert man["counts"]["object_points"] - man["counts"]["object_valid"] == 2 * 400


def test_transformation_matches_truth_translation_grows_with_yaw(world: Path, tmp_path: Path) -> None:
    errors: dict[str, dict[int, list[np.ndarray]]] = {}
    for method in ("transformation", "translation"):
        run_flow(TrackingRoot(world), tmp_path / method, FlowConfig(method=method), sequences=["0000"])
        errors[method] = {k: [] for k in range(len(OBJECTS))}
        for f in range(5):
            lab, truth = read_flow_npz(tmp_path / method / "0000" / f"{f:06d}.npz"), _truth(world, "0000", f)
            epe = np.linalg.norm(lab["flow"] - truth["flow"], axis=1)
            for k in range(len(OBJECTS)):
                sel = (truth["track_id"] == k) & lab["valid"]
                np.testing.assert_array_equal(lab["track_id"][truth["track_id"] == k], k)
                errors[method][k].append(epe[sel])
            bg = truth["track_id"] == -1
            assert lab["valid"][bg].all() and (lab["track_id"][bg] == -1).all()
            assert epe[bg].max() < 1e-4  # background = ego motion from oxts, exact to float32
            ended = (truth["track_id"] == ENDING_TRACK) & ~lab["valid"]
            assert ended.any() == (f == 4)
    med = {m: [float(np.median(np.concatenate(errors[m][k]))) for k in range(len(OBJECTS))] for m in errors}
    assert max(med["transformation"]) <= 0.02
    rate = [o[9] for o in OBJECTS]
    order = np.argsort(rate)
    # translation's error follows the yaw change (the small pedestrian gains least per degree: compare
    # per metre of half-diagonal) and exceeds the transformation's on every object
    radius = np.array([np.hypot(o[1], o[2]) / 2 for o in OBJECTS])
    per_m = np.array(med["translation"]) / radius
    assert np.all(np.diff(per_m[order]) > 0)
    assert all(t > 2 * b for t, b in zip(med["translation"], med["transformation"], strict=True))


def test_without_oxts_background_is_invalid(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=3, oxts=False)
    man = run_flow(TrackingRoot(root), tmp_path / "out", FlowConfig(), sequences=["0000"])
    assert man["ego_known"] == {"0000": False}
    d = read_flow_npz(tmp_path / "out" / "0000" / "000000.npz")
    truth = _truth(root, "0000", 0)
    np.testing.assert_array_equal(d["lidar_t_SE3_lidar_tm1"], np.eye(4))
    assert not d["valid"][truth["track_id"] == -1].any()
    obj = truth["track_id"] >= 0
    assert d["valid"][obj].all()
    # boxes at t are in frame t's coordinates, so object labels still carry the ego motion
    assert np.median(np.linalg.norm(d["flow"][obj] - truth["flow"][obj], axis=1)) < 0.02


def test_missing_scans_are_skipped_and_listed_stride(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=6)
    (root / "training" / "velodyne" / "0000" / "000002.bin").unlink()
    man = run_flow(TrackingRoot(root), tmp_path / "s1", FlowConfig(), sequences=["0000"])
    assert sorted(p.name for p in (tmp_path / "s1" / "0000").iterdir()) == ["000000.npz", "000003.npz",
                                                                            "000004.npz"]
    assert man["skipped_pairs"] == [
        {"seq": "0000", "frame": 1, "frame_to": 2, "reason": "missing scan 000002"},
        {"seq": "0000", "frame": 2, "frame_to": 3, "reason": "missing scan 000002"},
    ]
    assert man["counts"]["pairs"] == 3 and man["counts"]["skipped_pairs"] == 2
    man2 = run_flow(TrackingRoot(root), tmp_path / "s2", FlowConfig(stride=2), sequences=["0000"])
    assert [(p["frame"], p["frame_to"]) for p in man2["skipped_pairs"]] == [(0, 2), (2, 4)]
    assert sorted(p.name for p in (tmp_path / "s2" / "0000").iterdir()) == ["000001.npz", "000003.npz"]
    d = read_flow_npz(tmp_path / "s2" / "0000" / "000001.npz")
    assert d["frame_to"] == 3
    poses = TrackingRoot(root).lidar_poses("0000")
    np.testing.assert_allclose(d["lidar_t_SE3_lidar_tm1"], np.linalg.inv(poses[3]) @ poses[1], atol=1e-7)


def test_resume_skips_finished_pairs_and_redoes_on_new_options(world: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = run_flow(TrackingRoot(world), out, FlowConfig(), sequences=["0000"])
    before = _files(out)
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")}
    (out / "0000" / "000003.npz").unlink()
    for p in stamp:
        if p.exists():
            os.utime(p, ns=(1, 1))
    again = run_flow(TrackingRoot(world), out, FlowConfig(), sequences=["0000"])
    assert again == first
    rewritten = [p.name for p in out.rglob("*.npz") if p.stat().st_mtime_ns != 1]
    assert rewritten == ["000003.npz"]
    assert _files(out) == before
    with pytest.raises(DftInputError, match="other options .*box_margin 0.05 -> 0.1.*--overwrite") as err:
        run_flow(TrackingRoot(world), out, FlowConfig(box_margin=0.1), sequences=["0000"])
    assert err.value.path == out / "manifest.json" and "\n" not in str(err.value)
    assert all(p.stat().st_mtime_ns == 1 for p in out.rglob("*.npz") if p.name != "000003.npz")
    with pytest.raises(DftInputError, match="sequences"):  # other inputs are refused the same way
        run_flow(TrackingRoot(world), out, FlowConfig(), sequences=["0000", "0001"])
    wide = run_flow(TrackingRoot(world), out, FlowConfig(box_margin=0.1), sequences=["0000"], overwrite=True)
    assert all(p.stat().st_mtime_ns != 1 for p in out.rglob("*.npz"))
    assert wide["options"]["box_margin"] == 0.1 and wide["counts"]["pairs"] == 5
    assert _files(out) != before


def test_interrupted_run_resumes(world: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    full = run_flow(TrackingRoot(world), out, FlowConfig(), sequences=["0000"])
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["complete"] = False  # as left before the first job of a run that was then killed
    (out / "manifest.json").write_text(json.dumps(manifest))
    for f in (1, 2):
        (out / "0000" / f"{f:06d}.npz").unlink()
    os.utime(out / "0000" / "000000.npz", ns=(1, 1))
    assert run_flow(TrackingRoot(world), out, FlowConfig(), sequences=["0000"]) == full
    assert (out / "0000" / "000000.npz").stat().st_mtime_ns == 1


def test_classes_option(world: Path, tmp_path: Path) -> None:
    man = run_flow(TrackingRoot(world), tmp_path, FlowConfig(classes=("car",)), sequences=["0000"])
    assert man["options"]["classes"] == ["Car"]
    d, truth = read_flow_npz(tmp_path / "0000" / "000000.npz"), _truth(world, "0000", 0)
    cars = [k for k, o in enumerate(OBJECTS) if o[0] == "Car"]
    others = (truth["track_id"] >= 0) & ~np.isin(truth["track_id"], cars)
    assert not d["valid"][others].any() and (d["track_id"][others] == -1).all()
    assert d["valid"][np.isin(truth["track_id"], cars)].all()
    with pytest.raises(ValueError, match="unknown class"):
        FlowConfig(classes=("DontCare",))


def test_workers_and_dask_give_identical_bytes(
    world: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)  # a pool even for this small job
    seqs = ["0000", "0001"]
    run_flow(TrackingRoot(world), tmp_path / "w1", FlowConfig(), sequences=seqs, workers=1)
    one = _files(tmp_path / "w1")
    assert len(one) == 11
    for workers in (2, 3):  # worker threads (flow's units release the GIL)
        run_flow(TrackingRoot(world), tmp_path / f"w{workers}", FlowConfig(), sequences=seqs, workers=workers)
        assert _files(tmp_path / f"w{workers}") == one
    # the same job on spawned processes, which import only dft_data.flow.pair_unit to run a pair
    job = flow_job(TrackingRoot(world), tmp_path / "p3", FlowConfig(), seqs)
    run_job(dataclasses.replace(job, threads=False), workers=3)
    assert _files(tmp_path / "p3") == one
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        run_flow(TrackingRoot(world), tmp_path / "dask", FlowConfig(), sequences=["0000", "0001"],
                 scheduler=address)
        # the same jobs through the command line's --scheduler
        app = typer.Typer()
        flow_cmd.register(app)
        args = [str(world), str(tmp_path / "dask_cli"), "--seqs", "0,1", "--scheduler", address]
        seen = len(cluster.scheduler.transition_log)
        result = CliRunner().invoke(app, ["flow", *args])
        assert result.exit_code == 0, result.output
        assert len(cluster.scheduler.transition_log) > seen  # the pairs ran on the cluster
    assert _files(tmp_path / "dask") == one
    assert _files(tmp_path / "dask_cli") == one


def test_cli_rerun_rule_and_overwrite(world: Path, tmp_path: Path) -> None:
    app = typer.Typer()
    flow_cmd.register(app)
    out = tmp_path / "cli"
    args = ["flow", str(world), str(out), "--seqs", "0", "--no-progress"]
    assert CliRunner().invoke(app, args).exit_code == 0
    res = CliRunner().invoke(app, [*args, "--box-margin", "0.1"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    line = next(t for t in res.output.splitlines() if t.startswith("error:"))
    assert str(out / "manifest.json") in line and "box_margin 0.05 -> 0.1" in line and "--overwrite" in line
    res = CliRunner().invoke(app, [*args, "--box-margin", "0.1", "--overwrite"])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "manifest.json").read_text())["options"]["box_margin"] == 0.1


def test_bad_inputs_name_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    root = build_world(tmp_path / "root", frames=3)
    label = root / "training" / "label_02" / "0000.txt"
    lines = label.read_text().splitlines()
    label.write_text("\n".join([*lines, lines[0]]) + "\n")
    with pytest.raises(DftInputError, match="appears twice") as err:
        run_flow(TrackingRoot(root), tmp_path / "out", FlowConfig(), sequences=["0000"])
    assert err.value.path == label
    label.write_text("\n".join([*lines, "0 1 Car 0 0"]) + "\n")
    with pytest.raises(DftInputError) as err:
        run_flow(TrackingRoot(root), tmp_path / "out", FlowConfig(), sequences=["0000"])
    assert err.value.path == label and err.value.line == len(lines) + 1
    label.write_text("\n".join(lines) + "\n")
    scan = root / "training" / "velodyne" / "0000" / "000001.bin"
    good = scan.read_bytes()
    scan.write_bytes(good[:-6])
    for workers in (1, 2):  # the error comes back intact from a worker thread
        with pytest.raises(DftInputError, match="multiple of 16") as err:
            run_flow(TrackingRoot(root), tmp_path / f"w{workers}", FlowConfig(), sequences=["0000"],
                     workers=workers)
        assert err.value.path == scan
        assert not (tmp_path / f"w{workers}" / "0000" / "000001.npz").exists()
    scan.write_bytes(good)
    (tmp_path / "out").mkdir(exist_ok=True)
    (tmp_path / "out" / "manifest.json").write_text("{not json")
    with pytest.raises(DftInputError, match="JSON"):
        run_flow(TrackingRoot(root), tmp_path / "out", FlowConfig(), sequences=["0000"])


def test_pair_unit_imports_no_planning_modules() -> None:
    """A spawned worker unpickles ``label_pair`` and its ``PairJob`` from dft_data.flow.pair_unit: that
    import leaves out pandas, scipy.spatial, the label and pose readers and the CLI (they cost a worker
    about half a second of start-up)."""
    heavy = ["pandas", "scipy.spatial", "dft_data.flow.pipeline", "dft_data.kitti.labels",
             "dft_data.kitti.oxts", "typer", "rich"]
    code = f"import sys, dft_data.flow.pair_unit; print([m for m in {heavy!r} if m in sys.modules])"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"


def test_write_npz_bytes_and_failed_write(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The npz written member by member straight into the temporary file has the bytes of numpy's own
    in-memory npz for every kind of array (C and Fortran order, strided, 0-d, empty, strings, structured,
    one whose header needs npy format 2.0), object arrays are refused, and a failing write leaves neither
    the output nor a temporary file."""
    import io

    import dft_data.atomic as atomic

    arrays = {"flow": np.arange(12, dtype=np.float32).reshape(4, 3), "valid": np.array([1, 0, 1, 1], bool),
              "method": np.str_("transformation"), "frame_to": np.int64(3),
              "fortran": np.asfortranarray(np.arange(12.0).reshape(3, 4)), "strided": np.arange(20)[::2],
              "empty": np.zeros((0, 3), np.float32), "types": np.array(["Car", "Pedestrian"]),
              "record": np.zeros(3, dtype=[("a", "<i4"), ("b", "<f8")]), "pose": np.eye(4),
              "wide": np.zeros(2, dtype=[(f"f{i}", "<f8") for i in range(5000)])}  # a header over 64 KiB
    write_npz(tmp_path / "a.npz", **arrays)
    buf = io.BytesIO()
    with pytest.warns(UserWarning, match="format 2.0"):  # numpy picks npy 2.0 for the wide one, and says so
        np.savez(buf, **arrays)
    assert (tmp_path / "a.npz").read_bytes() == buf.getvalue()
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        for k, v in arrays.items():
            if k != "wide":  # np.load refuses headers over 10,000 bytes unless max_header_size is raised
                assert z[k].dtype == np.asarray(v).dtype and np.array_equal(z[k], v), k
    with pytest.raises(ValueError, match="objects"):
        write_npz(tmp_path / "objects.npz", o=np.array([{}], dtype=object))
    assert not (tmp_path / "objects.npz").exists()

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic, "_write_member", full)
    with pytest.raises(OSError) as err:
        write_npz(tmp_path / "out" / "b.npz", **arrays)
    assert err.value.filename == str(tmp_path / "out" / "b.npz")
    assert list((tmp_path / "out").iterdir()) == []
