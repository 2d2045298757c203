"""`dft info ROOT` through typer's CliRunner."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from dft_cli import info_cmd
from helpers import make_root
from typer.testing import CliRunner

# The command as cli/main.py registers it, on an app of its own so that other commands play no part.
app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
app.callback()(lambda: None)
info_cmd.register(app)
runner = CliRunner()


def _info(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, ["info", *args, "--no-progress"], env={"COLUMNS": "200"})
    return result.exit_code, result.output


def test_real_label_only_root_reads_clean(kitti_tracking: Path, tmp_path: Path) -> None:
    code, out = _info(str(kitti_tracking), "--json", str(tmp_path / "info.json"))
    assert code == 0, out
    assert "layout flat" in out and "clean: 0 errors, 0 mismatches, 0 notes" in out
    assert "65,301" in out and "8,008" in out and "27,300" in out and "Person" in out
    report = json.loads((tmp_path / "info.json").read_text())
    assert report["layout"] == "flat" and len(report["sequences"]) == 21
    assert [s["frames"] for s in report["sequences"]][:3] == [154, 447, 233]
    assert sum(s["class_rows"].get("Tram", 0) for s in report["sequences"]) == 595
    assert report["problems"] == [] and report["counts"] == {"error": 0, "mismatch": 0, "note": 0}


def test_synthetic_root_with_missing_scans(tmp_path: Path) -> None:
    make_root(tmp_path, missing={"0001": [2, 3]})
    code, out = _info(str(tmp_path))
    assert code == 0, out
    assert "layout nested (training/)" in out
    assert "note: " in out and "0001: 2 frame(s) without a scan: 2-3" in out
    assert "0 errors, 0 mismatches, 1 note" in out
    assert "20/20" in out and "16/16" in out and "36/36" in out  # boxes holding scan points


def test_malformed_file_exits_2_naming_file_and_line(tmp_path: Path) -> None:
    make_root(tmp_path)
    lpath = tmp_path / "training" / "label_02" / "0001.txt"
    lines = lpath.read_text().splitlines()
    lines[6] = lines[6].replace("Car", "Car nan", 1).rsplit(" ", 1)[0]
    lpath.write_text("\n".join(lines) + "\n")
    code, out = _info(str(tmp_path))
    assert code == 2, out
    assert f"error: {lpath}:7: non-finite label value" in out
    assert "1 error, 0 mismatches" in out


def test_mismatch_exits_1(tmp_path: Path) -> None:
    make_root(tmp_path)
    for f in (9, 10, 11):
        (tmp_path / "training" / "velodyne" / "0000" / f"{f:06d}.bin").unlink()
    (tmp_path / "training" / "oxts" / "0000.txt").unlink()
    code, out = _info(str(tmp_path))
    assert code == 1, out
    lpath = tmp_path / "training" / "label_02" / "0000.txt"
    assert f"mismatch: {lpath}:28: label frame 9 beyond the last scan 8" in out


def test_not_a_root_is_one_line(tmp_path: Path) -> None:
    code, out = _info(str(tmp_path))
    assert code == 2
    assert out.strip().count("\n") == 0 and "not a KITTI tracking root" in out


def test_help() -> None:
    result = runner.invoke(app, ["info", "--help"])
    assert result.exit_code == 0 and "Validate a root" in result.output


def test_object_root(kitti_object: Path, tmp_path: Path) -> None:
    code, out = _info(str(kitti_object), "--json", str(tmp_path / "o.json"))
    assert code == 0, out
    assert "KITTI object root" in out and "6/6" in out and "clean: 0 errors" in out
    report = json.loads((tmp_path / "o.json").read_text())
    assert report["frames"] == 3 and report["label_rows"] == 10 and report["class_rows"]["DontCare"] == 4
    flat = tmp_path / "obj"
    (flat / "label_2").mkdir(parents=True)
    (flat / "calib").mkdir()
    src = kitti_object / "training"
    (flat / "label_2" / "000000.txt").write_text((src / "label_2" / "000000.txt").read_text())
    (flat / "calib" / "000000.txt").write_text((src / "calib" / "000000.txt").read_text())
    (flat / "label_2" / "000001.txt").write_text("Car 0 0 0 1 2 3 4 1 1 1 1 1\n")
    code, out = _info(str(flat))
    assert code == 2, out
    assert f"error: {flat / 'label_2' / '000001.txt'}:1: expected 15 or 16 columns" in out
    assert f"mismatch: {flat / 'velodyne' / '000000.bin'}: scan missing" in out
    assert f"mismatch: {flat / 'calib' / '000001.txt'}: calibration missing" in out


def test_stats_against_a_reference(kitti_tracking: Path, tmp_path: Path) -> None:
    """`--stats` on real labels: the notes' car yaw-change quantiles, and a root against itself has KS 0."""
    code, out = _info(str(kitti_tracking), "--stats", "--json", str(tmp_path / "s.json"))
    assert code == 0, out
    assert "Label statistics" in out
    stats = json.loads((tmp_path / "s.json").read_text())["stats"]
    # KITTI_NOTES.md, all 21 sequences: car yaw change p50 / p90 / p99 0.06 / 0.78 / 2.98 deg
    assert [round(q, 2) for q in stats["classes"]["Car"]["yaw_change_q"]] == [0.06, 0.78, 2.98]
    assert stats["classes"]["Car"]["pairs"] == 26719 and stats["objects_per_frame"]["max"] == 21
    code, out = _info(str(kitti_tracking), "--stats", "--seqs", "1,6", "--against", str(kitti_tracking),
                      "--against-seqs", "0001 0006", "--json", str(tmp_path / "a.json"))
    assert code == 0, out
    assert "reference" in out and "KS objects per frame: 0.000" in out
    both = json.loads((tmp_path / "a.json").read_text())["stats"]
    assert both["root"]["sequences"] == ["0001", "0006"] == both["reference"]["sequences"]
    assert all(v == 0.0 for ks in both["ks"].values() for v in ks.values())


def test_stats_unknown_sequence_is_one_line(kitti_tracking: Path) -> None:
    code, out = _info(str(kitti_tracking), "--stats", "--seqs", "42")
    assert code == 2 and "sequences not in the root: 0042" in out


def test_stats_sequences_from_a_seqmap_of_the_root(kitti_tracking: Path, tmp_path: Path) -> None:
    """`--split val` is the root's evaluate_tracking.seqmap.val (AB3DMOT's 11 val sequences), as elsewhere."""
    code, out = _info(str(kitti_tracking), "--stats", "--split", "val", "--json", str(tmp_path / "v.json"))
    assert code == 0, out
    chosen = json.loads((tmp_path / "v.json").read_text())["stats"]["sequences"]
    assert chosen == ["0001", "0006", "0008", "0010", "0012", "0013", "0014", "0015", "0016", "0018", "0019"]
    seqmap = kitti_tracking / "evaluate_tracking.seqmap.paper_val"
    out_json = tmp_path / "p.json"
    code, out = _info(str(kitti_tracking), "--stats", "--seqmap", str(seqmap), "--json", str(out_json))
    assert code == 0, out
    assert json.loads((tmp_path / "p.json").read_text())["stats"]["sequences"] == [
        "0016", "0017", "0018", "0019", "0020"]


def test_stats_table_is_not_squeezed_into_a_narrow_console(kitti_tracking: Path) -> None:
    """A pipe reads as 80 columns to rich: the table comes out at its own width, one line a class."""
    result = runner.invoke(app, ["info", str(kitti_tracking), "--stats", "--seqs", "1", "--no-progress"],
                           env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any("range p50/p90/p99 (m)" in line and "yaw change p50/p90/p99 (deg)" in line for line in lines)
    car = [line for line in lines if line.startswith("│ Car ") and "│ root " in line]
    assert len(car) == 1 and len(car[0]) > 80
