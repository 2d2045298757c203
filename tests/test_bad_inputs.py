"""Inputs that are refused, not carried along: each gets one line ``error: path[:line]: what`` on stderr and
exit code 2 through the command line, a :class:`DftInputError` at the reader, and no output for it."""

from __future__ import annotations

import errno
import importlib
import json
import os
import pickle
import shutil
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from dft_cli import flow_cmd, gtdb_cmd, hardset_cmd, info_cmd
from dft_cli.common import input_errors
from helpers import REAL_CALIB, make_root
from typer.testing import CliRunner, Result

from dft_data.atomic import write_json, write_text
from dft_data.errors import DftInputError
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import read_object_labels, read_tracking_labels, write_tracking_labels
from dft_data.kitti.velodyne import read_velodyne, write_velodyne

runner = CliRunner()


def _app(*modules: object) -> typer.Typer:
    """The commands of ``modules`` as cli/main.py registers them, on an app of their own."""
    app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
    app.callback()(lambda: None)
    for m in modules:
        m.register(app)  # type: ignore[attr-defined]
    return app


APP = _app(info_cmd, flow_cmd, hardset_cmd, gtdb_cmd)


def _invoke(app: typer.Typer, *args: str) -> Result:
    return runner.invoke(app, [*args], env={"COLUMNS": "200"})


def _refused(result: Result, where: str, words: str) -> None:
    """Exit code 2 and exactly one stderr line ``error: <where>: ...<words>...``; no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"error: {where}: "), lines[0]
    assert words in lines[0], lines[0]
    assert "Traceback" not in result.output


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    """A small nested tracking root (sequences 0000: 12 frames, 0001: 10) with scans, labels, calib, oxts."""
    return make_root(tmp_path / "root")


def _label_path(root: Path, seq: str = "0000") -> Path:
    return root / "training" / "label_02" / f"{seq}.txt"


def _scan_path(root: Path, seq: str, frame: int) -> Path:
    return root / "training" / "velodyne" / seq / f"{frame:06d}.bin"


def _all_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# --- NaN or inf in a scan --------------------------------------------------------------------------------


@pytest.mark.parametrize(("row", "col", "value"), [(0, 0, np.nan), (7, 2, np.inf), (59, 3, -np.inf)])
def test_read_velodyne_refuses_non_finite(tmp_path: Path, row: int, col: int, value: float) -> None:
    pts = np.arange(240, dtype=np.float32).reshape(60, 4)
    path = tmp_path / "000000.bin"
    write_velodyne(path, pts)
    np.testing.assert_array_equal(read_velodyne(path), pts)  # finite: read as written
    pts[row, col] = value
    write_velodyne(path, pts)
    with pytest.raises(DftInputError) as e:
        read_velodyne(path)
    assert e.value.path == path and e.value.line is None
    assert e.value.message.startswith(f"point {row} of 60 is not finite (x y z r = ")
    assert f"{value:g}" in e.value.message


def _poison_scan(root: Path, seq: str, frame: int) -> Path:
    path = _scan_path(root, seq, frame)
    pts = np.array(read_velodyne(path))
    pts[3, 1] = np.nan
    write_velodyne(path, pts)
    return path


def test_flow_refuses_a_nan_scan(root: Path, tmp_path: Path) -> None:
    scan = _poison_scan(root, "0000", 4)
    out = tmp_path / "flow"
    result = _invoke(APP, "flow", str(root), str(out), "--seqs", "0", "--no-progress")
    _refused(result, str(scan), "point 3 of 60 is not finite")
    assert not (out / "0000" / "000004.npz").exists()  # no flow written for it


def test_hardset_refuses_a_nan_scan(root: Path, tmp_path: Path) -> None:
    scan = _poison_scan(root, "0000", 4)
    out = tmp_path / "hard"
    result = _invoke(APP, "hardset", str(root), str(out), "--seqs", "0", "--no-progress")
    _refused(result, str(scan), "is not finite")
    assert not (out / "training" / "velodyne" / "0000" / "000004.bin").exists()  # the NaNs not copied


def test_gtdb_refuses_a_nan_scan_of_an_object_root(kitti_object: Path, tmp_path: Path) -> None:
    base = tmp_path / "object" / "training"
    for part in ("velodyne", "label_2", "calib"):
        shutil.copytree(kitti_object / "training" / part, base / part)
    (base / "velodyne").chmod(0o755)  # the shared copy is read-only
    scan = base / "velodyne" / "000001.bin"
    pts = np.array(read_velodyne(scan))
    pts[1000, 0] = np.inf
    write_velodyne(scan, pts)
    out = tmp_path / "gtdb"
    result = _invoke(APP, "gtdb", str(tmp_path / "object"), str(out), "--no-progress")
    _refused(result, str(scan), f"point 1000 of {len(pts)} is not finite (x y z r = inf ")
    assert not (out / "objects.npz").exists() and not (out / "points.npy").exists()  # no database written


def test_info_reports_a_nan_scan_as_an_error_of_that_file(root: Path) -> None:
    scan = _poison_scan(root, "0001", 8)
    result = _invoke(APP, "info", str(root), "--no-progress", "--box-check-frames", "0")
    assert result.exit_code == 2, result.output
    assert f"error: {scan}: point 3 of 60 is not finite" in result.stderr  # errors on stderr
    assert "error:" not in result.stdout and "1 error, 0 mismatches" in result.stdout


# --- box dimensions <= 0 ---------------------------------------------------------------------------------

GOOD = "0 1 Car 0 1 -1.5 100.0 120.5 200.25 180.0 1.5 1.6 3.9 2.0 1.7 15.0 -1.4\n"
DONTCARE = "0 -1 DontCare -1 -1 -10 100 120 200 180 -1000 -1000 -1000 -10 -1 -1 -1\n"


@pytest.mark.parametrize(("dims", "got"), [("0 1.6 3.9", "0 1.6 3.9"), ("1.5 -1 3.9", "1.5 -1 3.9"),
                                           ("1.5 1.6 0.0", "1.5 1.6 0")])
def test_tracking_labels_refuse_non_positive_dimensions(tmp_path: Path, dims: str, got: str) -> None:
    p = tmp_path / "0003.txt"
    p.write_text(DONTCARE + GOOD + "\n" + GOOD.replace("0 1 Car", "1 1 Car").replace("1.5 1.6 3.9", dims))
    with pytest.raises(DftInputError) as e:
        read_tracking_labels(p)
    assert (e.value.path, e.value.line) == (p, 4)
    assert e.value.message == f"box dimensions h w l must be > 0 for a Car row, got {got}"


def test_object_labels_refuse_non_positive_dimensions_but_not_dontcare(tmp_path: Path) -> None:
    p = tmp_path / "000004.txt"
    dontcare = "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n"  # KITTI's
    car = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n"
    p.write_text(car + dontcare + dontcare)
    assert read_object_labels(p)["type"].tolist() == ["Car", "DontCare", "DontCare"]
    p.write_text(dontcare + car.replace("1.87 3.69", "1.87 -3.69"))
    with pytest.raises(DftInputError, match="must be > 0 for a Car row, got 1.67 1.87 -3.69") as e:
        read_object_labels(p)
    assert e.value.line == 2


def _edit_label(root: Path, row: int, **values: object) -> tuple[Path, int]:
    """Change one row of sequence 0000's labels; returns the file and the row's line."""
    path = _label_path(root)
    df = read_tracking_labels(path)
    for k, v in values.items():
        df.loc[row, k] = v
    write_tracking_labels(path, df)
    return path, row + 1


@pytest.mark.parametrize("command", ["info", "flow", "hardset"])
def test_commands_refuse_a_zero_box(root: Path, tmp_path: Path, command: str) -> None:
    path, line = _edit_label(root, 3, w=0.0)  # row 3: frame 1, track 0 (a Car)
    args = [command, str(root)] + ([] if command == "info" else [str(tmp_path / "out"), "--seqs", "0"])
    result = _invoke(APP, *args, "--no-progress")
    assert result.exit_code == 2
    assert f"error: {path}:{line}: box dimensions h w l must be > 0 for a Car row" in result.stderr
    if command != "info":
        _refused(result, f"{path}:{line}", "box dimensions")
        assert _all_files(tmp_path / "out") == []


# --- a track id twice in one frame -----------------------------------------------------------------------


def test_tracking_labels_refuse_a_track_twice_in_a_frame(tmp_path: Path) -> None:
    p = tmp_path / "0002.txt"
    other = GOOD.replace("0 1 Car", "0 2 Car")
    p.write_text(DONTCARE + DONTCARE + GOOD + other + GOOD.replace("0 1 Car", "1 1 Car") + "\n" + GOOD)
    with pytest.raises(DftInputError) as e:
        read_tracking_labels(p)
    assert (e.value.path, e.value.line) == (p, 7)
    assert e.value.message == "track id 1 appears twice in frame 0 (first on line 3)"
    # DontCare rows (id -1) and untracked rows (detections: id -1) may repeat
    det = GOOD.replace("0 1 Car", "0 -1 Car").replace("\n", " 0.9\n")
    p.write_text(det + det + det.replace("Car", "Pedestrian"))
    assert read_tracking_labels(p)["track_id"].tolist() == [-1, -1, -1]


def test_results_number_tracks_per_type(tmp_path: Path) -> None:
    """Per-class trackers (AB3DMOT) may give a Car and a Pedestrian the same id; ground truth may not."""
    p = tmp_path / "0003.txt"
    car = GOOD
    ped = GOOD.replace("Car", "Pedestrian")
    p.write_text(car.replace("\n", " 0.9\n") + ped.replace("\n", " 0.8\n"))
    assert read_tracking_labels(p)["type"].tolist() == ["Car", "Pedestrian"]
    p.write_text(car.replace("\n", " 0.9\n") * 2)
    with pytest.raises(DftInputError, match="appears twice"):
        read_tracking_labels(p)
    p.write_text(car + ped)
    with pytest.raises(DftInputError, match="appears twice"):
        read_tracking_labels(p)


@pytest.mark.parametrize("command", ["flow", "hardset", "gtdb"])
def test_commands_refuse_a_track_twice_in_a_frame(root: Path, tmp_path: Path, command: str) -> None:
    path = _label_path(root)
    df = read_tracking_labels(path)
    write_tracking_labels(path, pd.concat([df, df.iloc[[3]]], ignore_index=True))  # frame 1, track 0
    out = tmp_path / "out"
    args = {"flow": ["--seqs", "0"], "hardset": ["--seqs", "0"], "gtdb": ["--source", "tracking"]}[command]
    result = _invoke(APP, command, str(root), str(out), *args, "--no-progress")
    _refused(result, f"{path}:{len(df) + 1}", "track id 0 appears twice in frame 1 (first on line 4)")
    assert _all_files(out) == []


def test_info_reports_a_track_twice_as_an_error(root: Path) -> None:
    path = _label_path(root)
    df = read_tracking_labels(path)
    write_tracking_labels(path, pd.concat([df, df.iloc[[3]]], ignore_index=True))
    result = _invoke(APP, "info", str(root), "--no-progress")
    assert result.exit_code == 2
    assert f"error: {path}:{len(df) + 1}: track id 0 appears twice in frame 1" in result.stderr


def test_flow_refuses_an_untracked_object(root: Path, tmp_path: Path) -> None:
    path, _ = _edit_label(root, 3, track_id=-1)
    result = _invoke(APP, "flow", str(root), str(tmp_path / "out"), "--seqs", "0", "--no-progress")
    _refused(result, str(path), "Car in frame 1 has no track id (-1)")


# --- a calibration matrix given twice --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("R_rect 1 0 0 0 1 0 0 0 1\n",
         "R_rect given twice: first as R0_rect on line 5, again as R_rect here"),
        ("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n", "P2 given twice: first as P2 on line 3, again here"),
        ("Tr_velo_cam 1 0 0 0 0 1 0 0 0 0 1 0\n",
         "Tr_velo_to_cam given twice: first as Tr_velo_to_cam on line 6, again as Tr_velo_cam here"),
    ],
)
def test_calib_refuses_a_matrix_given_twice(tmp_path: Path, extra: str, message: str) -> None:
    text = REAL_CALIB.read_text()
    assert text.splitlines()[4].startswith("R0_rect:")  # the real file's layout the lines above rely on
    p = tmp_path / "0000.txt"
    p.write_text(text.rstrip("\n") + "\n" + extra)
    with pytest.raises(DftInputError) as e:
        read_calib(p)
    assert (e.value.path, e.value.line, e.value.message) == (p, len(text.splitlines()) + 1, message)


def test_flow_and_info_refuse_a_calib_given_twice(root: Path, tmp_path: Path) -> None:
    calib = root / "training" / "calib" / "0000.txt"
    lines = calib.read_text().splitlines()
    assert lines[2].startswith("P2:")
    calib.write_text("\n".join([*lines, lines[2]]) + "\n")
    result = _invoke(APP, "flow", str(root), str(tmp_path / "out"), "--seqs", "0", "--no-progress")
    _refused(result, f"{calib}:{len(lines) + 1}", "P2 given twice")
    result = _invoke(APP, "info", str(root), "--no-progress")
    assert result.exit_code == 2 and f"error: {calib}:{len(lines) + 1}: P2 given twice" in result.stderr


# --- real data still reads cleanly -----------------------------------------------------------------------


def test_real_kitti_files_pass_the_new_rules(kitti_tracking: Path, kitti_object: Path) -> None:
    rows = sum(len(read_tracking_labels(p)) for p in sorted((kitti_tracking / "label_02").glob("*.txt")))
    assert rows == 65301
    for p in sorted((kitti_tracking / "calib").glob("*.txt")):
        read_calib(p)
    base = kitti_object / "training"
    for f in range(3):
        assert len(read_object_labels(base / "label_2" / f"{f:06d}.txt"))
        read_calib(base / "calib" / f"{f:06d}.txt")
        assert len(read_velodyne(base / "velodyne" / f"{f:06d}.bin")) > 100_000


# --- a root with no scans --------------------------------------------------------------------------------


def test_flow_on_a_root_without_scans_is_one_line(kitti_tracking: Path, tmp_path: Path) -> None:
    out = tmp_path / "flow"
    result = _invoke(APP, "flow", str(kitti_tracking), str(out), "--seqs", "0,1", "--no-progress")
    _refused(result, str(kitti_tracking / "velodyne"),
             "no frame pair with both scans in sequences 0000, 0001: nothing to label (599 pair(s) skipped)")
    assert not out.exists()
    assert result.stdout == ""  # not hundreds of "skipped" lines


# --- OSError on output -----------------------------------------------------------------------------------


def test_output_under_a_regular_file_is_one_line(root: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    result = _invoke(APP, "info", str(root), "--no-progress", "--json", str(blocker / "info.json"))
    _refused(result, str(blocker), "Not a directory")
    result = _invoke(APP, "flow", str(root), str(blocker / "flow"), "--seqs", "0", "--no-progress")
    _refused(result, str(blocker / "flow"), "Not a directory")
    assert blocker.read_text() == "not a folder"


def test_json_naming_a_folder_is_one_line(root: Path, tmp_path: Path) -> None:
    folder = tmp_path / "a_folder"
    folder.mkdir()
    result = _invoke(APP, "info", str(root), "--no-progress", "--json", str(folder))
    _refused(result, str(folder), "Is a directory")
    assert list(folder.iterdir()) == []  # no temporary file left behind


@pytest.mark.skipif(os.geteuid() == 0, reason="permission bits do not stop root from writing")
def test_read_only_folder_is_one_line(root: Path, tmp_path: Path) -> None:
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        result = _invoke(APP, "info", str(root), "--no-progress", "--json", str(folder / "info.json"))
        _refused(result, str(folder / "info.json"), "Permission denied")
    finally:
        folder.chmod(0o755)


def test_full_disk_names_the_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def full(self: Path, data: bytes) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a failing write(): no file name

    monkeypatch.setattr(Path, "write_bytes", full)
    target = tmp_path / "out" / "report.json"
    with pytest.raises(OSError) as e:
        write_json(target, {"a": 1})
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
    assert list((tmp_path / "out").iterdir()) == []  # the temporary file is removed

    app = typer.Typer()

    @app.command()
    def write() -> None:
        with input_errors():
            write_text(target, "x")

    result = runner.invoke(app, [])
    _refused(result, str(target), "No space left on device")


def test_error_text_is_not_read_as_markup(tmp_path: Path) -> None:
    app = typer.Typer()

    @app.command()
    def fail() -> None:
        with input_errors():
            raise DftInputError(tmp_path / "[bold]x[/bold].txt", "[nan] is not a [red]colour[/red]", line=3)

    result = runner.invoke(app, [])
    _refused(result, f"{tmp_path}/[bold]x[/bold].txt:3", "[nan] is not a [red]colour[/red]")


# --- untrusted checkpoints -------------------------------------------------------------------------------


class _Payload:
    """Unpickling this would create a folder: proof that the file was unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.mkdir, (str(self.marker),))


def _untrusted(tmp_path: Path, name: str) -> tuple[Path, Path]:
    torch = pytest.importorskip("torch")
    marker = tmp_path / "unpickled"
    path = tmp_path / name
    torch.save({"model": {"w": torch.zeros(2)}, "payload": _Payload(marker)}, path)
    return path, marker


def test_read_state_refuses_untrusted_and_damaged_files(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from dft_bench.model.checkpoint import read_state

    path, marker = _untrusted(tmp_path, "evil.pt")
    with pytest.raises(DftInputError) as e:
        read_state(path)
    assert e.value.path == path and "refused, it holds pickled Python objects" in e.value.message
    assert "weights_only" not in e.value.message and "\n" not in e.value.message
    assert not marker.exists()
    good = tmp_path / "good.pt"
    torch.save({"w": torch.arange(3.0)}, good)
    assert torch.equal(read_state(good)["w"], torch.arange(3.0))
    cases = {
        "truncated.pt": good.read_bytes()[:200],
        "garbage.pt": b"hello, not a checkpoint" * 4,
        "empty.pt": b"",
        "plain_pickle.pt": pickle.dumps({"a": 1}, protocol=4),
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DftInputError, match=r"^.*: cannot read checkpoint: ") as e:
            read_state(tmp_path / name)
        assert e.value.path == tmp_path / name and "\n" not in e.value.message, name
    with pytest.raises(DftInputError, match="No such file or directory"):
        read_state(tmp_path / "missing.pt")


def test_model_eval_refuses_untrusted_weights(root: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from dft_cli import model_cmd

    from dft_bench.model.api import bundled_paths

    path, marker = _untrusted(tmp_path, "weights.pt")
    result = _invoke(_app(model_cmd), "model-eval", str(root), "--weights", str(path),
                     "--config", str(bundled_paths()[1]), "--seqs", "0")
    _refused(result, str(path), "cannot read weights: refused, it holds pickled Python objects")
    assert "weights_only" not in result.output and not marker.exists()


def test_train_refuses_an_untrusted_checkpoint_on_resume(root: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from dft_cli import model_cmd

    from dft_bench.model.train import CHECKPOINT

    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps({"train": {"root": str(root), "augment": False, "seqs": ["0000"], "steps": 2}}))
    out = tmp_path / "run"
    out.mkdir()
    path, marker = _untrusted(out, CHECKPOINT)
    result = _invoke(_app(model_cmd), "train", "--config", str(cfg), "--out", str(out), "--no-progress")
    _refused(result, str(path), "cannot read checkpoint: refused, it holds pickled Python objects")
    assert "weights_only" not in result.output and not marker.exists()


# --- dft --version ---------------------------------------------------------------------------------------


def test_version() -> None:
    app = importlib.import_module("dft_cli.main").app
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout == f"dft {metadata.version('detflowtrack')}\n"



def test_is_within_is_the_one_inside_rule(tmp_path: Path) -> None:
    from dft_data.atomic import is_within

    (tmp_path / "root" / "a").mkdir(parents=True)
    (tmp_path / "link").symlink_to(tmp_path / "root")
    assert is_within(tmp_path / "root", tmp_path / "root")
    assert is_within(tmp_path / "root" / "a" / "new", tmp_path / "root")
    assert is_within(tmp_path / "link" / "a", tmp_path / "root")  # resolved, so a link does not hide it
    assert not is_within(tmp_path / "rootx", tmp_path / "root")  # a name prefix is not a parent
    assert not is_within(tmp_path, tmp_path / "root")
