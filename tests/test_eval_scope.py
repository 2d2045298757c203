"""Which sequences `dft eval` scores (TrackEval's scope), missing result files, the result layouts, the
testing-root refusal and the curve figures, on the real KITTI labels."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import pytest
import trackeval
from dft_cli.main import app
from PIL import Image
from typer.testing import CliRunner

from dft_bench.eval import EvalConfig, evaluate
from dft_bench.eval.report import curve_figure, write_reports
from dft_bench.eval.runner import sequence_text
from dft_data.errors import DftInputError

VAL = [f"{i:04d}" for i in range(16, 21)]


def _results(kitti_tracking: Path, folder: Path, seqs: list[str]) -> Path:
    """``folder`` holding the label files of ``seqs`` as results (a perfect tracker)."""
    folder.mkdir(parents=True, exist_ok=True)
    for s in seqs:
        shutil.copy(kitti_tracking / "label_02" / f"{s}.txt", folder / f"{s}.txt")
    return folder


def _bare_root(kitti_tracking: Path, tmp: Path) -> Path:
    """A root with the real label_02 and no seqmap."""
    root = tmp / "bare"
    root.mkdir()
    (root / "label_02").symlink_to(kitti_tracking / "label_02", target_is_directory=True)
    return root


def _cli(*args: str | Path) -> tuple[int, str]:
    run = CliRunner().invoke(app, ["eval", *map(str, args), "--no-progress"])
    return run.exit_code, run.output


def test_sequence_text() -> None:
    assert sequence_text(["0016", "0017", "0018", "0019", "0020"]) == "0016-0020"
    assert sequence_text(["0001", "0006", "0007", "0010", "0011", "0012"]) == "0001 0006 0007 0010-0012"


def test_default_scope_is_the_training_seqmap(kitti_tracking: Path, tmp_path: Path) -> None:
    """TrackEval's Kitti2DBox reads evaluate_tracking.seqmap.training: results for 0016-0020 only are an
    error there, and here, naming all 16 missing files in one line and the seqmap they do cover."""
    trackers = tmp_path / "trackers"
    _results(kitti_tracking, trackers / "trk" / "data", VAL)
    with pytest.raises(DftInputError) as err:
        evaluate(kitti_tracking, trackers)
    msg = str(err.value)
    assert "\n" not in msg and "16 result files missing" in msg and "seqmap.training" in msg
    assert all(f"{i:04d}.txt" in msg for i in range(16)) and "0016.txt" not in msg
    assert "every result present: paper_val" in msg
    gt = tmp_path / "gt"
    gt.mkdir()
    (gt / "label_02").symlink_to(kitti_tracking / "label_02", target_is_directory=True)
    shutil.copy(kitti_tracking / "evaluate_tracking.seqmap.training", gt)
    cfg = {"USE_PARALLEL": False, "PRINT_RESULTS": False, "PRINT_CONFIG": False, "TIME_PROGRESS": False,
           "OUTPUT_SUMMARY": False, "OUTPUT_DETAILED": False, "PLOT_CURVES": False, "LOG_ON_ERROR": None}
    data_cfg = {"GT_FOLDER": str(gt), "TRACKERS_FOLDER": str(trackers), "PRINT_CONFIG": False,
                "OUTPUT_FOLDER": str(tmp_path / "te")}
    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(trackeval.utils.TrackEvalException):
        trackeval.Evaluator(cfg).evaluate([trackeval.datasets.Kitti2DBox(data_cfg)],
                                          [trackeval.metrics.CLEAR({"PRINT_CONFIG": False})])
    code, out = _cli(kitti_tracking, trackers)
    assert code == 2 and "16 result files missing" in out


def test_allow_missing_counts_them_empty(kitti_tracking: Path, tmp_path: Path) -> None:
    trackers = tmp_path / "trackers"
    _results(kitti_tracking, trackers / "trk" / "data", ["0012"])
    res = evaluate(kitti_tracking, trackers, config=EvalConfig(classes=("car",), metrics=("clear",)),
                   allow_missing=True)
    assert len(res.sequences) == 21 and "seqmap.training" in res.scope
    assert len(res.warnings) == 1 and res.warnings[0].startswith("20 result files missing, counted as empty")
    per_seq = res.per_sequence["trk"]["car"]
    assert per_seq["0000"]["Dets"] == 0 and per_seq["0000"]["FN"] == per_seq["0000"]["GT_Dets"] > 0
    assert per_seq["0012"]["FN"] == 0 and per_seq["0012"]["TP"] == per_seq["0012"]["GT_Dets"] > 0


def test_without_a_seqmap_the_sequences_with_results(kitti_tracking: Path, tmp_path: Path) -> None:
    root = _bare_root(kitti_tracking, tmp_path)
    trackers = tmp_path / "trackers"
    _results(kitti_tracking, trackers / "a" / "data", ["0012", "0014"])
    _results(kitti_tracking, trackers / "b" / "data", ["0014"])
    with pytest.raises(DftInputError, match=r"1 result file missing .*b/data: 0012.txt \("):
        evaluate(root, trackers, config=EvalConfig(classes=("car",), metrics=("clear",)))
    res = evaluate(root, trackers, config=EvalConfig(classes=("car",), metrics=("clear",)),
                   allow_missing=True)
    assert res.sequences == ("0012", "0014")
    assert res.scope == f"scoring 2 sequences with result files: 0012 0014 (no seqmap in {root})"
    assert res.summary["a"]["car"]["MOTA"] == 100.0
    (root / "evaluate_tracking.seqmap.one").write_text("0014 empty 000000 000106\n")
    res = evaluate(root, trackers, config=EvalConfig(classes=("car",), metrics=("clear",)),
                   allow_missing=True)
    assert res.scope.endswith(f"(no evaluate_tracking.seqmap.training in {root}, only one)")
    assert res.sequences == ("0012", "0014")


def test_split_seqmap_and_seqs_choose_the_scope(kitti_tracking: Path, tmp_path: Path) -> None:
    trackers = tmp_path / "trackers"
    _results(kitti_tracking, trackers / "trk" / "data", VAL)
    js = tmp_path / "r.json"
    code, out = _cli(kitti_tracking, trackers, "--split", "paper_val", "--classes", "car", "--json", js)
    assert code == 0, out
    assert "scoring 5 sequences: 0016-0020" in out
    summary = json.loads(js.read_text())["trk"]["car"]
    assert summary["MOTA"] == 100.0 and summary["FP"] == summary["FN"] == summary["IDSW"] == 0
    seqmap = tmp_path / "two.seqmap"
    seqmap.write_text("0016 empty 000000 000209\n0018 empty 000000 000339\n")
    code, out = _cli(kitti_tracking, trackers, "--seqmap", seqmap, "--classes", "car", "--metrics", "clear")
    assert code == 0 and "scoring 2 sequences: 0016 0018" in out
    code, out = _cli(kitti_tracking, trackers, "--seqs", "17", "--classes", "car", "--metrics", "clear")
    assert code == 0 and "scoring 1 sequence: 0017" in out
    code, out = _cli(kitti_tracking, trackers, "--split", "val", "--metrics", "clear")  # AB3DMOT-like val
    assert code == 2 and "8 result files missing" in out.replace("\n", "")  # 11 of which 3 present


@pytest.mark.parametrize("layout", ["trackeval", "single", "flat", "data_0", "named_data_0"])
def test_result_layouts(kitti_tracking: Path, tmp_path: Path, layout: str) -> None:
    folder = {"trackeval": "trk/data", "single": "trk/data", "flat": "trk", "data_0": "trk/data_0",
              "named_data_0": "trk/data_0"}[layout]
    base = tmp_path / "results"
    _results(kitti_tracking, base / folder, ["0012"])
    trackers = base if layout in ("trackeval", "named_data_0") else base / "trk"
    res = evaluate(kitti_tracking, trackers, ["0012"],
                   config=EvalConfig(classes=("car",), metrics=("clear",)))
    assert res.trackers == ("trk",)
    assert res.summary["trk"]["car"]["TP"] == res.summary["trk"]["car"]["GT_Dets"] > 0


def test_testing_root_is_refused(kitti_tracking: Path, tmp_path: Path) -> None:
    trackers = _results(kitti_tracking, tmp_path / "trk" / "data", ["0012"]).parent
    code, out = _cli(kitti_tracking, trackers, "--subset", "testing")
    assert code == 2 and "no ground truth in a testing root; use dft export-kitti" in out.replace("\n", "")
    (tmp_path / "kitti" / "testing" / "calib").mkdir(parents=True)
    (tmp_path / "kitti" / "testing" / "calib" / "0000.txt").write_text("")
    for root in (tmp_path / "kitti", tmp_path / "kitti" / "testing"):
        code, out = _cli(root, trackers)
        assert code == 2 and "no ground truth in a testing root" in out.replace("\n", ""), root


def test_curves_one_legend_and_no_empty_class(kitti_tracking: Path, tmp_path: Path) -> None:
    """0018 has no cyclist: its panel would be empty (LocA 100 on 0 TP), so it is left out and said so."""
    trackers = tmp_path / "trackers"
    _results(kitti_tracking, trackers / "trk" / "data", ["0018"])
    _results(kitti_tracking, trackers / "other" / "data", ["0018"])
    res = evaluate(kitti_tracking, trackers, ["0018"], config=EvalConfig(classes=("car", "cyclist")))
    fig = curve_figure(res, "car")
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    assert [t.get_text() for t in fig.legends[0].get_texts()][0].startswith("other: HOTA 100.00")
    out = tmp_path / "out"
    names = {p.name for p in write_reports(res, out)}
    assert {"curves_car.png", "curves_car.pdf"} <= names and not any("cyclist" in n for n in names)
    report = (out / "report.md").read_text()
    assert "- cyclist: no ground truth and no tracker boxes, not plotted" in report
    with Image.open(out / "curves_car.png") as img:
        assert img.info["dpi"][0] == pytest.approx(200, abs=1)
