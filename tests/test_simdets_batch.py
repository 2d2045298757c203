"""`dft simdets ROOT OUT` on the job layer: the files are simulate_sequence's rows whatever runs them,
one rerun rule (same options resume, others refused unless --overwrite), the CLI's options."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from dft_cli.main import app
from typer.testing import CliRunner

from dft_bench.detections import bundled_model, simulate_sequence, write_simulated_detections
from dft_bench.detections.sources import DETECTED_CLASSES
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, write_ab3dmot_detections, write_tracking_labels

SEQS = ["0001", "0006"]


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_files_are_the_simulated_rows_on_one_or_two_workers(
    kitti_tracking: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Serial and a forced pool of two write the same bytes (manifest included), and the files are what
    simulate_sequence gives, written one sequence after another by hand."""
    root = TrackingRoot(kitti_tracking)
    model = bundled_model()
    for seq in SEQS:
        df = simulate_sequence(root, seq, model, 3)
        write_tracking_labels(tmp_path / "hand" / f"{seq}.txt", df)
        detected = df[df["type"].isin(DETECTED_CLASSES)]
        write_ab3dmot_detections(tmp_path / "hand" / "ab3dmot" / f"{seq}.txt", detected)
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    paths = write_simulated_detections(root, tmp_path / "one", SEQS, model, 3)
    write_simulated_detections(TrackingRoot(kitti_tracking), tmp_path / "two", SEQS, model, 3, workers=2)
    assert paths == [tmp_path / "one" / f"{s}.txt" for s in SEQS]
    one = _files(tmp_path / "one")
    assert one == _files(tmp_path / "two")
    manifest = json.loads(one.pop("manifest.json"))
    assert one == _files(tmp_path / "hand")
    assert manifest["complete"] and manifest["counts"]["sequences"] == 2
    rows = sum(len(simulate_sequence(root, s, model, 3)) for s in SEQS)
    assert sum(manifest["counts"]["detections"].values()) == rows
    assert manifest["counts"]["frames"] == sum(root.num_frames(s) for s in SEQS)


def test_dask_cluster_gives_the_bytes_of_one_and_two_workers(
    kitti_tracking: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two sequences serially, on a forced pool of two and on a Dask cluster (through the API and the
    command line's --scheduler): the same bytes in every file, manifest included."""
    from dask.distributed import LocalCluster

    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    write_simulated_detections(TrackingRoot(kitti_tracking), tmp_path / "one", SEQS, seed=7)
    write_simulated_detections(TrackingRoot(kitti_tracking), tmp_path / "two", SEQS, seed=7, workers=2)
    one = _files(tmp_path / "one")
    assert len(one) == 5 and _files(tmp_path / "two") == one
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        write_simulated_detections(TrackingRoot(kitti_tracking), tmp_path / "dask", SEQS, seed=7,
                                   scheduler=address)
        seen = len(cluster.scheduler.transition_log)
        assert seen > 0  # a fresh cluster: these are the API run's sequences
        args = ["simdets", str(kitti_tracking), str(tmp_path / "dask_cli"), "--seqs", "1,6", "--seed", "7",
                "--scheduler", address, "--no-progress"]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        assert len(cluster.scheduler.transition_log) > seen  # the sequences ran on the cluster
    assert _files(tmp_path / "dask") == one
    assert _files(tmp_path / "dask_cli") == one


def test_rerun_resumes_other_options_refused_overwrite_replaces(kitti_tracking: Path, tmp_path: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    out = tmp_path / "sim"
    write_simulated_detections(root, out, SEQS, seed=1, ab3dmot=False)
    stamp = (out / "0001.txt").stat().st_mtime_ns
    write_simulated_detections(root, out, SEQS, seed=1, ab3dmot=False)
    assert (out / "0001.txt").stat().st_mtime_ns == stamp
    with pytest.raises(DftInputError, match=r"manifest.json: written with other options \(seed 1 -> 2\)"):
        write_simulated_detections(root, out, SEQS, seed=2, ab3dmot=False)
    with pytest.raises(DftInputError, match="sequences"):
        write_simulated_detections(root, out, ["0001"], seed=1, ab3dmot=False)
    assert (out / "0001.txt").stat().st_mtime_ns == stamp
    write_simulated_detections(root, out, ["0006"], seed=2, ab3dmot=False, overwrite=True)
    write_simulated_detections(root, tmp_path / "fresh", ["0006"], seed=2, ab3dmot=False)
    assert _files(out) == _files(tmp_path / "fresh")


def test_cli_rerun_rule(kitti_tracking: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "sim"
    args = ["simdets", str(kitti_tracking), str(out), "--seqs", "1", "--no-progress"]
    first = runner.invoke(app, [*args, "--seed", "4", "--workers", "2"])
    assert first.exit_code == 0, first.output
    assert sorted(_files(out)) == ["0001.txt", "ab3dmot/0001.txt", "manifest.json"]
    refused = runner.invoke(app, [*args, "--seed", "5"], env={"COLUMNS": "300"})
    assert refused.exit_code == 2
    assert "manifest.json" in refused.output and "--overwrite" in refused.output
    assert len(refused.output.strip().splitlines()) == 1
    again = runner.invoke(app, [*args, "--seed", "5", "--overwrite"])
    assert again.exit_code == 0, again.output
    assert json.loads((out / "manifest.json").read_text())["options"]["seed"] == 5


def test_batch_modules_do_not_import_rich() -> None:
    """The progress bar lives in cli/: synth, augment, gtdb and simdets report through a callback."""
    code = ("import sys, dft_data.synth.writer, dft_data.augment.run, dft_data.gtdb.build, "
            "dft_bench.detections.batch; print(sorted(m for m in sys.modules if m.split('.')[0] == 'rich'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
