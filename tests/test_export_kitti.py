"""`dft export-kitti`: the submission folder and zip, re-projected 2D boxes, and every check on bad input."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from dft_cli import export_cmd
from helpers import KITTI_TRACKING, SHARED_DATA, build_world
from typer.testing import CliRunner

from dft_bench.export_kitti import SUBSETS, export_kitti
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, read_tracking_labels, write_tracking_labels

AB3DMOT = SHARED_DATA / "ab3dmot_output" / "pointrcnn_val"
GOOD = "0 1 Car 0 0 -1.5 100.0 150.0 200.0 250.0 1.5 1.6 3.9 1.0 1.7 20.0 -1.57 0.9"


def _fields(line: str = GOOD, **change: str) -> str:
    names = "frame id type tr occ alpha x1 y1 x2 y2 h w l x y z ry score".split()
    values = dict(zip(names, line.split(), strict=True))
    values.update(change)
    return " ".join(values.values())


def _read(path: Path) -> pd.DataFrame:
    """A written submission file (ids may repeat across classes, so not through read_tracking_labels)."""
    cols = ["frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
            "h", "w", "l", "x", "y", "z", "ry", "score"]
    return pd.read_csv(path, sep=" ", header=None, names=cols)


def _tracker(tmp_path: Path, files: dict[str, str]) -> Path:
    d = tmp_path / "trk" / "data"
    d.mkdir(parents=True)
    for seq, text in files.items():
        (d / f"{seq}.txt").write_text(text)
    return tmp_path / "trk"


def test_real_ab3dmot_results_become_a_training_submission(tmp_path: Path) -> None:
    s = export_kitti(AB3DMOT, tmp_path / "sub", root=KITTI_TRACKING, subset="training", make_zip=True)
    assert s.tracker == "pointrcnn_val" and s.sequences == SUBSETS["training"] and s.reprojected
    have = ("0001", "0006", "0008", "0010", "0012")
    assert set(s.empty) == set(SUBSETS["training"]) - set(have)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == [f"{i:04d}.txt" for i in range(21)]
    written = 0
    for seq in have:
        out = read_tracking_labels(tmp_path / "sub" / f"{seq}.txt")
        src = read_tracking_labels(AB3DMOT / f"{seq}.txt")
        assert list(out.columns)[-1] == "score" and len(out.columns) == 18
        assert (out[["x2", "y2"]].to_numpy() > out[["x1", "y1"]].to_numpy()).all()
        assert (out["x2"] <= 1241).all() and (out["y2"] <= 374).all() and (out[["x1", "y1"]] >= 0).all().all()
        # the re-projected boxes are AB3DMOT's own projections of the same 3D boxes, up to rounding
        merged = out.merge(src, on=["frame", "track_id", "type"], suffixes=("", "_src"))
        assert len(merged) == len(out)
        box, box_src = ["x1", "y1", "x2", "y2"], ["x1_src", "y1_src", "x2_src", "y2_src"]
        diff = np.abs(merged[box].to_numpy() - merged[box_src].to_numpy())
        assert np.median(diff) < 0.5
        written += len(out)
    total = sum(len(read_tracking_labels(AB3DMOT / f"{q}.txt")) for q in have)
    assert written == s.rows and s.dropped == total - s.rows > 0
    with zipfile.ZipFile(tmp_path / "sub.zip") as z:
        assert z.namelist() == [f"{i:04d}.txt" for i in range(21)]
        assert z.read("0006.txt") == (tmp_path / "sub" / "0006.txt").read_bytes()
    first = (tmp_path / "sub.zip").read_bytes()
    export_kitti(AB3DMOT, tmp_path / "sub", root=KITTI_TRACKING, subset="training", make_zip=True)  # a rerun
    assert (tmp_path / "sub.zip").read_bytes() == first


def test_testing_submission_has_29_files_and_keeps_clipped_file_boxes(tmp_path: Path) -> None:
    text = "\n".join([
        _fields(type="car", x2="1300.5"),  # type spelt as KITTI does, box clipped at the image border
        _fields(frame="2", id="1", type="Pedestrian"),  # the same id in another frame
        _fields(frame="2", id="1", type="Car"),  # and for another class in the same frame
        " ".join(_fields(frame="3", id="4").split()[:17]),  # 17 columns: score 1
        _fields(frame="3", id="5", x1="1250", x2="1300"),  # wholly outside the image: dropped
    ]) + "\n"
    s = export_kitti(_tracker(tmp_path, {"0004": text}), tmp_path / "sub")
    assert s.sequences == SUBSETS["testing"] and len(s.empty) == 28 and s.rows == 4 and s.dropped == 1
    assert not s.reprojected and s.zip is None and not (tmp_path / "sub.zip").exists()
    assert len(list((tmp_path / "sub").iterdir())) == 29 and (tmp_path / "sub" / "0028.txt").read_text() == ""
    out = _read(tmp_path / "sub" / "0004.txt")
    assert out["type"].tolist() == ["Car", "Pedestrian", "Car", "Car"]
    assert out["x2"].tolist()[0] == 1241.0 and out["score"].tolist() == [0.9, 0.9, 0.9, 1.0]
    assert out[["frame", "track_id"]].values.tolist() == [[0, 1], [2, 1], [2, 1], [3, 4]]


def test_reprojection_reproduces_the_label_boxes_of_the_synthetic_world(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=4)
    lab = TrackingRoot(root).labels("0000")
    results = lab.assign(score=1.0, x1=0.0, y1=0.0, x2=0.0, y2=0.0)  # a lidar tracker writes no 2D boxes
    write_tracking_labels(tmp_path / "trk" / "data" / "0000.txt", results)
    s = export_kitti(tmp_path / "trk", tmp_path / "sub", root=root, subset="training")
    out = read_tracking_labels(tmp_path / "sub" / "0000.txt")
    visible = lab[(lab.x2 > lab.x1) & (lab.y2 > lab.y1)]
    assert s.dropped == len(lab) - len(visible) and len(out) == len(visible)
    # the labels' boxes were projected before the 3D boxes were rounded to 1 cm
    diff = np.abs(out[["x1", "y1", "x2", "y2"]].to_numpy() - visible[["x1", "y1", "x2", "y2"]].to_numpy())
    assert diff.max() < 1.0 and np.median(diff) < 0.2


@pytest.mark.parametrize(
    ("line", "message"),
    [
        (" ".join(GOOD.split()[:16]), "expected 18 columns"),
        (_fields(x="nan"), "non-finite"),
        (_fields(x="abc"), "non-numeric"),
        (_fields(frame="-1"), "frame -1 outside"),
        (_fields(frame="1.5"), "frame must be an integer"),
        (_fields(id="-1"), "track id -1 is negative"),
        (_fields(id="2.5"), "track id must be an integer"),
        (_fields(type="DontCare"), "DontCare is a ground-truth type"),
        (_fields(type="Bus"), "unknown type 'Bus'"),
        (_fields(frame="1", x1="300"), "x1 < x2 and y1 < y2"),
        (_fields(frame="1", y2="150"), "x1 < x2 and y1 < y2"),
    ],
)
def test_bad_lines_are_refused_with_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    trk = _tracker(tmp_path, {"0000": f"{GOOD}\n\n{line}\n"})
    with pytest.raises(DftInputError, match=message) as e:
        export_kitti(trk, tmp_path / "sub")
    assert e.value.path == trk / "data" / "0000.txt" and e.value.line == 3
    assert not (tmp_path / "sub").exists()  # nothing written


def test_ids_must_be_unique_per_frame_within_the_classes_evaluated_together(tmp_path: Path) -> None:
    for other in ("Car", "Van"):
        trk = _tracker(tmp_path / other, {"0000": f"{GOOD}\n{_fields(type=other)}\n"})
        with pytest.raises(DftInputError, match="track id 1 appears twice in frame 0 \\(first on line 1\\)"):
            export_kitti(trk, tmp_path / other / "sub")
    lines = [GOOD, _fields(type="Pedestrian"), _fields(type="Cyclist"), _fields(type="Person_sitting")]
    trk = _tracker(tmp_path / "ok", {"0000": "\n".join(lines) + "\n"})
    assert export_kitti(trk, tmp_path / "ok" / "sub").rows == 4
    # written in KITTI tracking's spelling, the only one TrackEval's KITTI reader takes
    written = _read(tmp_path / "ok" / "sub" / "0000.txt")
    assert written["type"].tolist() == ["Car", "Pedestrian", "Cyclist", "Person"]


def test_root_checks(tmp_path: Path) -> None:
    root = build_world(tmp_path / "root", frames=3)
    too_late = _tracker(tmp_path / "a", {"0000": _fields(frame="3") + "\n"})
    with pytest.raises(DftInputError, match="frame 3 outside the sequence \\(frames 0..2\\)"):
        export_kitti(too_late, tmp_path / "a" / "sub", root=root, subset="training")
    flat = _tracker(tmp_path / "b", {"0000": _fields(h="0") + "\n"})
    with pytest.raises(DftInputError, match="non-positive 3D box dimension"):
        export_kitti(flat, tmp_path / "b" / "sub", root=root, subset="training")
    assert export_kitti(flat, tmp_path / "b" / "sub", root=root, subset="training", reproject=False).rows == 1
    no_calib = _tracker(tmp_path / "c", {"0001": GOOD + "\n"})
    with pytest.raises(DftInputError, match="calibration missing"):
        export_kitti(no_calib, tmp_path / "c" / "sub", root=root, subset="training")


def test_folder_checks(tmp_path: Path) -> None:
    trk = _tracker(tmp_path, {"0000": GOOD + "\n"})
    with pytest.raises(DftInputError, match="inside the tracker folder"):
        export_kitti(trk, trk / "submission")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.md").write_text("mine")
    with pytest.raises(DftInputError, match="holds other files"):
        export_kitti(trk, tmp_path / "busy")
    (trk / "data" / "0021.txt").write_text("")
    with pytest.raises(DftInputError, match="sequence 0021 is not a training sequence"):
        export_kitti(trk, tmp_path / "sub", subset="training")
    assert export_kitti(trk, tmp_path / "sub", subset="testing").rows == 1
    with pytest.raises(DftInputError, match="--subset"):
        export_kitti(trk, tmp_path / "sub", subset="val")


def _app() -> typer.Typer:
    app = typer.Typer()
    app.callback()(lambda: None)
    export_cmd.register(app)
    return app


def test_cli(tmp_path: Path) -> None:
    runner = CliRunner()
    trk = _tracker(tmp_path, {"0003": GOOD + "\n"})
    res = runner.invoke(_app(), ["export-kitti", str(trk), str(tmp_path / "sub"), "--zip"])
    assert res.exit_code == 0, res.output
    assert "29 testing files (1 with results, 28 empty)" in res.output and (tmp_path / "sub.zip").is_file()
    (trk / "data" / "0003.txt").write_text(_fields(id="-3") + "\n")
    bad = runner.invoke(_app(), ["export-kitti", str(trk), str(tmp_path / "sub2")])
    assert bad.exit_code == 2 and "0003.txt:1: track id -3 is negative" in bad.output
    assert len(bad.output.strip().splitlines()) == 1
    assert pd.read_csv(tmp_path / "sub" / "0003.txt", sep=" ", header=None).shape == (1, 18)
