"""Hand-computed evaluation cases on small synthetic roots, in 2d, bev and 3d; IoU against shapely;
sAMOTA by hand; bad input; the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trackeval
from dft_cli.main import app
from shapely.geometry import Polygon
from typer.testing import CliRunner

from dft_bench.eval import EvalConfig, evaluate
from dft_bench.eval.samota import recall_thresholds
from dft_data.errors import DftInputError
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import lidar_boxes_to_labels
from dft_data.kitti.root import TrackingRoot

# A real sequence calibration (../shared/data beside the repository, as in conftest.py).
CALIB = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_tracking" / "calib" / "0000.txt"
SIMS = ("2d", "bev", "3d")
CAR = (3.9, 1.6, 1.5)  # l w h


def _obj(frame: int, tid: int, typ: str, x: float, y: float, **kw: float) -> dict:
    """An object in the lidar frame: centre (x, y, -0.9), car-sized unless l/w/h given."""
    return {"frame": frame, "id": tid, "type": typ, "x": x, "y": y, "z": kw.get("z", -0.9),
            "l": kw.get("l", CAR[0]), "w": kw.get("w", CAR[1]), "h": kw.get("h", CAR[2]),
            "yaw": kw.get("yaw", 0.0), "occ": int(kw.get("occ", 0)), "trunc": int(kw.get("trunc", 0)),
            "score": kw.get("score", 1.0), "no2d": bool(kw.get("no2d", False))}


def _track(tid: int, typ: str, x: float, y: float, frames: int = 2, **kw: float) -> list[dict]:
    """The same object in frames 0 .. frames - 1."""
    return [_obj(f, tid, typ, x, y, **kw) for f in range(frames)]


def _lines(objs: list[dict], with_score: bool) -> list[str]:
    if not objs:
        return []
    calib = read_calib(CALIB)
    boxes = np.array([[o["x"], o["y"], o["z"], o["l"], o["w"], o["h"], o["yaw"]] for o in objs])
    df = lidar_boxes_to_labels(boxes, calib, [o["type"] for o in objs], [o["id"] for o in objs],
                               [o["frame"] for o in objs], occluded=[o["occ"] for o in objs],
                               truncated=[o["trunc"] for o in objs], scores=[o["score"] for o in objs])
    df.loc[[o["no2d"] for o in objs], ["x1", "y1", "x2", "y2"]] = 0.0  # a lidar-only tracker's row
    cols = ["frame", "track_id", "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
            "h", "w", "l", "x", "y", "z", "ry"] + (["score"] if with_score else [])
    return [" ".join(str(v) if isinstance(v, (str, int, np.integer)) else f"{v:.9f}" for v in row)
            for row in df[cols].itertuples(index=False)]


def _dontcare(frame: int, box: tuple[float, float, float, float]) -> str:
    return f"{frame} -1 DontCare -1 -1 -10 {box[0]} {box[1]} {box[2]} {box[3]} -1 -1 -1 -1000 -1000 -1000 -10"


def make_case(tmp: Path, gt: list[dict], trk: list[dict], frames: int, dontcare: list[str] = (),
              name: str = "trk") -> tuple[Path, Path]:
    """A one-sequence ground-truth root (label_02, calib, seqmap) and a trackers folder."""
    root, trackers = tmp / "gt", tmp / "trackers"
    (root / "label_02").mkdir(parents=True, exist_ok=True)
    (root / "calib").mkdir(exist_ok=True)
    shutil.copy(CALIB, root / "calib" / "0000.txt")
    (root / "evaluate_tracking.seqmap.training").write_text(f"0000 empty 000000 {frames:06d}\n")
    (root / "label_02" / "0000.txt").write_text("\n".join([*_lines(gt, False), *dontcare]) + "\n")
    (trackers / name / "data").mkdir(parents=True, exist_ok=True)
    (trackers / name / "data" / "0000.txt").write_text("\n".join(_lines(trk, True)) + "\n")
    return root, trackers


def _image_box(o: dict) -> tuple[float, float, float, float]:
    df = lidar_boxes_to_labels(np.array([[o["x"], o["y"], o["z"], o["l"], o["w"], o["h"], o["yaw"]]]),
                               read_calib(CALIB), "Car")
    return tuple(float(df[c].iloc[0]) for c in ("x1", "y1", "x2", "y2"))


def _check(summary: dict, expected: dict) -> None:
    for k, v in expected.items():
        assert summary[k] == pytest.approx(v, abs=1e-6), k


@pytest.mark.parametrize("sim", SIMS)
def test_one_id_switch(tmp_path: Path, sim: str) -> None:
    gt = [_obj(f, 0, "Car", 15.0 + f, 2.0) for f in range(4)]
    trk = [_obj(f, 1 if f < 2 else 2, "Car", 15.0 + f, 2.0) for f in range(4)]
    root, trackers = make_case(tmp_path, gt, trk, 4)
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    # TP 4, FN 0, FP 0; each tracker id overlaps the gt track on 2 of its 4 frames: A = 2 / (4 + 2 - 2).
    _check(s, {"DetA": 100, "AssA": 50, "AssRe": 50, "AssPr": 100, "HOTA": 100 * np.sqrt(0.5), "LocA": 100,
               "MOTA": 75, "MOTP": 100, "IDSW": 1, "IDF1": 50})


@pytest.mark.parametrize("sim", SIMS)
def test_one_false_positive(tmp_path: Path, sim: str) -> None:
    gt = [_obj(f, 0, "Car", 15.0, 2.0) for f in range(2)]
    trk = [*(_obj(f, 0, "Car", 15.0, 2.0) for f in range(2)), _obj(0, 7, "Car", 20.0, -6.0)]
    root, trackers = make_case(tmp_path, gt, trk, 2)
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    # TP 2, FP 1: DetA = 2 / 3, AssA = 1; MOTA = (2 - 1) / 2; IDF1 = 2 IDTP / (2 IDTP + IDFP) = 4 / 5.
    _check(s, {"DetA": 200 / 3, "DetRe": 100, "DetPr": 200 / 3, "AssA": 100, "HOTA": 100 * np.sqrt(2 / 3),
               "MOTA": 50, "IDSW": 0, "IDF1": 80})


@pytest.mark.parametrize("sim", SIMS)
def test_false_positive_in_dontcare_is_removed(tmp_path: Path, sim: str) -> None:
    fp = _obj(0, 7, "Car", 20.0, -6.0)
    x1, y1, x2, y2 = _image_box(fp)
    gt = [_obj(f, 0, "Car", 15.0, 2.0) for f in range(2)]
    trk = [*(_obj(f, 0, "Car", 15.0, 2.0) for f in range(2)), fp]
    region = _dontcare(0, (x1 - 5, y1 - 5, x2 + 5, y2 + 5))
    root, trackers = make_case(tmp_path, gt, trk, 2, dontcare=[region])
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    _check(s, {"DetA": 100, "AssA": 100, "HOTA": 100, "MOTA": 100, "IDF1": 100})


@pytest.mark.parametrize("sim", SIMS)
def test_van_matched_as_car_is_removed(tmp_path: Path, sim: str) -> None:
    gt = _track(0, "Car", 15.0, 2.0) + _track(1, "Van", 20.0, -6.0)
    trk = _track(0, "Car", 15.0, 2.0) + _track(5, "Car", 20.0, -6.0)
    root, trackers = make_case(tmp_path, gt, trk, 2)
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    _check(s, {"DetA": 100, "AssA": 100, "HOTA": 100, "MOTA": 100, "IDF1": 100})
    # The same car box on a Car ground truth is a false positive once the tracker misses the real car.
    gt2 = _track(0, "Car", 15.0, 2.0) + _track(1, "Car", 20.0, -6.0)
    root, trackers = make_case(tmp_path / "b", gt2, trk[:2] + [trk[2]], 2)
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    _check(s, {"DetRe": 75, "DetPr": 100})


@pytest.mark.parametrize("sim", SIMS)
def test_ignored_rows(tmp_path: Path, sim: str) -> None:
    """Occluded / truncated ground truth and its match vanish; a small unmatched box and unknown or
    other-class tracker types (Bus, Van) are dropped without error; cyclist has no distractor."""
    bike = {"l": 1.8, "w": 0.6, "h": 1.7}
    gt = [_obj(0, 0, "Car", 15.0, 2.0), _obj(0, 1, "Car", 20.0, -6.0, occ=3),
          _obj(0, 2, "Car", 12.0, -4.0, trunc=1), _obj(0, 3, "Cyclist", 10.0, 4.0, **bike)]
    trk = [_obj(0, 0, "Car", 15.0, 2.0), _obj(0, 1, "Car", 20.0, -6.0), _obj(0, 2, "Car", 12.0, -4.0),
           _obj(0, 9, "Car", 70.0, 20.0, h=0.4), _obj(0, 4, "Bus", 30.0, 0.0), _obj(0, 5, "Van", 40.0, 3.0),
           _obj(0, 3, "Cyclist", 10.0, 4.0, **bike), _obj(0, 6, "Cyclist", 20.0, -6.0, **bike)]
    root, trackers = make_case(tmp_path, gt, trk, 1)
    res = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car", "cyclist")))
    _check(res.summary["trk"]["car"], {"HOTA": 100, "MOTA": 100})
    assert res.per_sequence["trk"]["car"]["0000"]["GT_Dets"] == 1
    assert res.per_sequence["trk"]["car"]["0000"]["Dets"] == 1
    _check(res.summary["trk"]["cyclist"], {"DetPr": 50, "DetRe": 100, "MOTA": 0})


@pytest.mark.parametrize("sim", ["bev", "3d"])
def test_rows_without_image_box_are_projected(tmp_path: Path, sim: str) -> None:
    """bev / 3d: a tracker row with an empty image box gets its 3D box's projection for the height and
    DontCare rules: the false positive counts in the open and is removed inside a DontCare region."""
    fp = _obj(0, 7, "Car", 20.0, -6.0, no2d=True)
    gt = _track(0, "Car", 15.0, 2.0)
    trk = [*_track(0, "Car", 15.0, 2.0, no2d=True), fp]
    root, trackers = make_case(tmp_path, gt, trk, 2)
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    _check(s, {"DetPr": 200 / 3})
    x1, y1, x2, y2 = _image_box(fp)
    region = _dontcare(0, (x1 - 5, y1 - 5, x2 + 5, y2 + 5))
    root, trackers = make_case(tmp_path / "dc", gt, trk, 2, dontcare=[region])
    s = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",))).summary["trk"]["car"]
    _check(s, {"DetPr": 100, "HOTA": 100})


def _corners(b: np.ndarray) -> np.ndarray:
    c, s = np.cos(b[6]), np.sin(b[6])
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [b[3] / 2, b[4] / 2]
    return local @ np.array([[c, s], [-s, c]]) + b[:2]


def _shapely_iou(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    pa, pb = Polygon(_corners(a)), Polygon(_corners(b))
    inter = pa.intersection(pb).area
    bev = inter / (pa.area + pb.area - inter)
    dz = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    vol = inter * dz
    return bev, vol / (pa.area * a[5] + pb.area * b[5] - vol)


@pytest.mark.parametrize(
    "offset",
    [(0.4, 0.2, 0.1, 0.2, 0.0), (0.9, -0.3, 0.25, -0.5, 0.3), (0.2, 0.1, -0.2, 1.2, -0.2), (0, 0, 0.4, 0, 0)],
)
def test_bev_and_3d_iou_match_shapely(tmp_path: Path, offset: tuple[float, ...]) -> None:
    dx, dy, dz, dyaw, dl = offset
    g = _obj(0, 0, "Car", 15.0, 2.0, yaw=0.3)
    t = _obj(0, 0, "Car", 15.0 + dx, 2.0 + dy, z=-0.9 + dz, yaw=0.3 + dyaw, l=CAR[0] + dl)
    root, trackers = make_case(tmp_path, [g], [t], 1)
    key = lambda o: np.array([o[k] for k in ("x", "y", "z", "l", "w", "h", "yaw")])  # noqa: E731
    expected = dict(zip(("bev", "3d"), _shapely_iou(key(g), key(t)), strict=True))
    for sim in ("bev", "3d"):
        res = evaluate(root, trackers, config=EvalConfig(sim=sim, classes=("car",)))
        hota = res.details["trk"]["car"]["COMBINED_SEQ"]["HOTA"]
        alphas = np.array(res.curves["trk"]["car"]["alpha"])
        iou = expected[sim]
        assert hota["LocA"][0] == pytest.approx(iou, abs=1e-9)
        np.testing.assert_array_equal(hota["HOTA_TP"], (alphas <= iou + 1e-9).astype(float))


@pytest.mark.parametrize("sim", SIMS)
def test_samota_by_hand(tmp_path: Path, sim: str) -> None:
    gt = _track(0, "Car", 15.0, 2.0) + _track(1, "Car", 15.0, -3.0)
    trk = [*_track(0, "Car", 15.0, 2.0, score=0.9), *_track(1, "Car", 15.0, -3.0, score=0.3),
           *(_obj(f, 2, "Car", 22.0, -7.0, score=s) for f, s in ((0, 0.4), (1, 0.6)))]
    root, trackers = make_case(tmp_path, gt, trk, 2)
    cfg = EvalConfig(sim=sim, classes=("car",), metrics=("samota",), samota_points=4, samota_protocol="dft")
    s = evaluate(root, trackers, config=cfg).summary["trk"]["car"]
    # Matched scores 0.9 0.9 0.3 0.3 of 4 gt -> thresholds 0.9 (r 1/4), 0.3 (r 2/4), 0.3 (r 3/4).
    # 0.9: TP 2 FN 2 -> MOTA 0.5, sMOTA 1; 0.3: TP 4 FP 2 -> MOTA 0.5, sMOTA 1 then 1 - 1/3; r 4/4 unreached.
    _check(s, {"sAMOTA": 100 * (1 + 1 + 2 / 3) / 4, "AMOTA": 100 * 1.5 / 4, "AMOTP": 75})


def test_progress_reports_each_phase_from_zero_to_its_total(tmp_path: Path) -> None:
    gt = _track(0, "Car", 15.0, 2.0)
    root, trackers = make_case(tmp_path, gt, _track(0, "Car", 15.0, 2.0, score=0.9), 2)
    cfg = EvalConfig(sim="2d", classes=("car", "pedestrian"), metrics=("hota", "samota"), samota_points=4,
                     samota_protocol="dft")
    calls: list[tuple[str, int, int]] = []
    evaluate(root, trackers, config=cfg, progress=lambda *c: calls.append(c))
    phases = list(dict.fromkeys(c[0] for c in calls))
    assert phases == ["evaluating", "sAMOTA trk car", "sAMOTA trk pedestrian"]
    assert [c for c in calls if c[0] == "evaluating"] == [("evaluating", 0, 1), ("evaluating", 1, 1)]
    for phase in phases[1:]:  # one step a recall point scored, at most samota_points of them
        steps = [c[1:] for c in calls if c[0] == phase]
        assert steps == [(d, 4) for d in range(len(steps))] and len(steps) <= 5


def test_recall_thresholds() -> None:
    assert recall_thresholds([0.3, 0.9, 0.3, 0.9], 4, 4) == ([0.9, 0.3, 0.3], [0.25, 0.5, 0.75])
    thr, rec = recall_thresholds([1.0] * 80, 80, 40)
    assert thr == [1.0] * 40 and rec == pytest.approx([k / 40 for k in range(1, 41)])


def _bad(tmp_path: Path, trk_text: str, frames: int = 2) -> DftInputError:
    root, trackers = make_case(tmp_path, [_obj(0, 0, "Car", 15.0, 2.0)], [], frames)
    path = trackers / "trk" / "data" / "0000.txt"
    path.write_text(trk_text)
    with pytest.raises(DftInputError) as e:
        evaluate(root, trackers)
    assert e.value.path == path
    return e.value


GOOD = "0 1 Car 0 0 -1.5 600 170 700 230 1.5 1.6 3.9 2 1.6 15 0 0.9"


def test_bad_input_names_file_and_line(tmp_path: Path) -> None:
    e = _bad(tmp_path, f"{GOOD}\n\n2 1 Car 0 0 -1.5 600 170 700 230 1.5 1.6 3.9 2 1.6 15 0 0.9\n")
    assert e.line == 3 and "frame 2 outside" in e.message
    e = _bad(tmp_path, f"{GOOD}\n{GOOD}\n")
    assert e.line == 2 and "twice in frame 0" in e.message
    e = _bad(tmp_path, f"{GOOD}\n0 2 Car 0 0 -1.5 600 170 700 230 1.5 1.6 3.9 2 1.6 15\n")
    assert e.line == 2 and "columns" in e.message
    e = _bad(tmp_path, f"{GOOD}\n0 2 Car 0 0 -1.5 600 170 700 230 1.5 1.6 3.9 nan 1.6 15 0 0.9\n")
    assert e.line == 2 and "non-finite" in e.message
    e = _bad(tmp_path, f"{GOOD}\n0 2 Car 0 0 -1.5 600 170 700 abc 1.5 1.6 3.9 2 1.6 15 0 0.9\n")
    assert e.line == 2 and "abc" in e.message
    e = _bad(tmp_path, "0.5 2 Car 0 0 -1.5 600 170 700 230 1.5 1.6 3.9 2 1.6 15 0 0.9\n")
    assert e.line == 1 and "integer" in e.message


def test_same_id_for_two_types_is_allowed(tmp_path: Path) -> None:
    ped = _obj(0, 0, "Pedestrian", 9.0, -2.0, l=0.8, w=0.6, h=1.7)
    car = _obj(0, 0, "Car", 15.0, 2.0)
    root, trackers = make_case(tmp_path, [car], [car, ped], 1)
    assert evaluate(root, trackers).summary["trk"]["car"]["HOTA"] == pytest.approx(100)


def test_missing_tracker_sequence_counts_as_empty(tmp_path: Path) -> None:
    root, trackers = make_case(tmp_path, [_obj(0, 0, "Car", 15.0, 2.0)], [_obj(0, 0, "Car", 15.0, 2.0)], 1)
    (trackers / "trk" / "data" / "0000.txt").unlink()
    with pytest.raises(DftInputError, match="0000.txt"):
        evaluate(root, trackers, config=EvalConfig(classes=("car",)))
    res = evaluate(root, trackers, config=EvalConfig(classes=("car",)), allow_missing=True)
    assert len(res.warnings) == 1 and "0000.txt" in res.warnings[0]
    _check(res.summary["trk"]["car"], {"HOTA": 0, "MOTA": 0, "DetRe": 0})
    with pytest.raises(DftInputError):
        evaluate(root, trackers, trackers=["nope"])


def test_several_trackers_side_by_side(tmp_path: Path) -> None:
    gt = [_obj(f, 0, "Car", 15.0, 2.0) for f in range(2)]
    root, trackers = make_case(tmp_path, gt, gt, 2, name="perfect")
    make_case(tmp_path, gt, gt[:1], 2, name="half")
    res = evaluate(root, trackers, config=EvalConfig(classes=("car",)))
    assert res.trackers == ("half", "perfect")
    assert res.summary["perfect"]["car"]["MOTA"] == pytest.approx(100)
    assert res.summary["half"]["car"]["MOTA"] == pytest.approx(50)
    only = evaluate(root, trackers, config=EvalConfig(classes=("car",)), trackers=["half"])
    assert list(only.summary) == ["half"]


def test_root_object_or_path_and_default_config(tmp_path: Path) -> None:
    """A TrackingRoot scores as its path does, and the default config is 2d, car + pedestrian, HOTA /
    CLEAR / Identity."""
    gt = [_obj(f, 0, "Car", 15.0 + f, 2.0) for f in range(3)]
    root, trackers = make_case(tmp_path, gt, gt[:2], 3)
    by_path = evaluate(root, trackers)
    by_root = evaluate(TrackingRoot(root), trackers)
    assert by_root.summary == by_path.summary and by_root.sequences == by_path.sequences
    cfg = by_path.config
    assert (cfg.sim, cfg.classes, cfg.metrics) == ("2d", ("car", "pedestrian"), ("hota", "clear", "identity"))
    assert set(by_path.summary["trk"]) == {"car", "pedestrian"}
    _check(by_path.summary["trk"]["car"], {"MOTA": 200 / 3, "IDF1": 80})


def test_cli_writes_json_csv_plots_report(tmp_path: Path) -> None:
    gt = [_obj(f, 0, "Car", 15.0 + f, 2.0) for f in range(4)]
    trk = [_obj(f, 1 if f < 2 else 2, "Car", 15.0 + f, 2.0) for f in range(4)]
    root, trackers = make_case(tmp_path, gt, trk, 4)
    out, js = tmp_path / "out", tmp_path / "r.json"
    run = CliRunner().invoke(app, ["eval", str(root), str(trackers), "--sim", "3d", "--classes", "car",
                                   "--json", str(js), "--out", str(out), "--no-progress"])
    assert run.exit_code == 0, run.output
    data = json.loads(js.read_text())
    assert set(data["trk"]["car"]) == {"HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr",
                                       "MOTA", "MOTP", "IDF1", "IDSW", "MT", "PT", "ML", "Frag", "TP", "FN",
                                       "FP", "IDR", "IDP", "IDTP", "IDFN", "IDFP", "Dets", "GT_Dets", "IDs",
                                       "GT_IDs"}
    assert data["trk"]["car"]["IDSW"] == 1
    for name in ("per_class.csv", "per_sequence.csv", "curves_car.png", "curves_car.pdf", "report.md"):
        assert (out / name).stat().st_size > 0
    assert "| trk | car |" in (out / "report.md").read_text()
    bad = trackers / "trk" / "data" / "0000.txt"
    bad.write_text(bad.read_text() + "0 2 Car 0 0\n")
    run = CliRunner().invoke(app, ["eval", str(root), str(trackers), "--no-progress"])
    assert run.exit_code == 2
    assert f"{bad}:5" in run.output.replace("\n", "")


def test_trackeval_timing_flag_prints_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """TrackEval's timing decorator prints once any Evaluator switched it on; we bypass it."""
    monkeypatch.setattr(trackeval._timing, "DO_TIMING", True)
    root, trackers = make_case(tmp_path, _track(0, "Car", 15.0, 2.0), _track(0, "Car", 15.0, 2.0), 2)
    cfg = EvalConfig(sim="3d", metrics=("hota", "clear", "identity", "samota"))
    evaluate(root, trackers, config=cfg)
    assert capsys.readouterr().out == ""
