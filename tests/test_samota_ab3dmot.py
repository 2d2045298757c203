"""The AB3DMOT protocol against what AB3DMOT's own ``scripts/KITTI/evaluate.py`` printed for five real val
sequences (../shared/data/ab3dmot_output/evaluate/*.txt): every printed figure, all classes, 3D 0.25,
3D 0.5 and 2D 0.5; plus its parts (Munkres, box overlaps, getThresholds, trajectories) by hand and against
independent implementations."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.image import imread
from scipy.optimize import linear_sum_assignment
from shapely.geometry import Polygon
from typer.testing import CliRunner

from dft_bench.eval import EvalConfig, evaluate
from dft_bench.eval.ab3dmot_boxes import camera_iou_3d_pairs, image_overlap_pairs
from dft_bench.eval.ab3dmot_printout import script_printout
from dft_bench.eval.ab3dmot_protocol import (
    COMPENSATED_SUM,
    Ab3dmotSettings,
    ClearResult,
    _Evaluation,
    _mean_scores,
    evaluate_class,
    get_thresholds,
    prepare_class,
)
from dft_bench.eval.data import read_tracking_file, sequence_lengths
from dft_bench.eval.munkres import munkres
from dft_bench.eval.report import write_reports
from dft_data.errors import DftInputError
from dft_data.kitti.root import TrackingRoot

SEQS = ("0001", "0006", "0008", "0010", "0012")
MODES = {"3D_0.25": ("3d", 0.25), "3D_0.5": ("3d", 0.5), "2D_0.5": ("2d", 0.5)}
CLASSES = ("cyclist", "pedestrian", "car")
TABLE = ("sMOTA", "MOTA", "MOTP", "MT", "ML", "IDS", "FRAG", "F1", "precision", "recall", "FAR",
         "TP", "FP", "FN")
DETAILS = {
    "Multiple Object Tracking Accuracy (MOTA)": "MOTA", "Multiple Object Tracking Precision (MOTP)": "MOTP",
    "Multiple Object Tracking Accuracy (MOTAL)": "MOTAL", "Multiple Object Detection Accuracy (MODA)": "MODA",
    "Multiple Object Detection Precision (MODP)": "MODP", "Recall": "recall", "Precision": "precision",
    "F1": "F1", "False Alarm Rate": "FAR", "Mostly Tracked": "MT", "Partly Tracked": "PT",
    "Mostly Lost": "ML", "True Positives": "TP", "Ignored True Positives": "ignored_TP",
    "False Positives": "FP", "False Negatives": "FN", "Ignored False Negatives": "ignored_FN",
    "ID-switches": "IDS", "Fragmentations": "FRAG", "Ground Truth Objects (Total)": "gt_objects",
    "Ignored Ground Truth Objects": "ignored_gt_objects", "Ground Truth Trajectories": "gt_trajectories",
    "Tracker Objects (Total)": "tracker_objects", "Ignored Tracker Objects": "ignored_tracker_objects",
    "Tracker Trajectories": "tracker_trajectories",
}


def parse_script_output(text: str) -> dict[str, dict]:
    """``{class: {"curve": [(threshold, recall, {field: text})], "best": {field: text}, "avg": [3 texts]}}``
    from the script's printout (figures kept as the printed strings)."""
    out: dict[str, dict] = {}
    lines = text.splitlines()
    cls = None
    for i, line in enumerate(lines):
        m = re.match(r"Evaluate Object Class: (\w+)", line)
        if m:
            cls = m.group(1).lower()
            out[cls] = {"curve": [], "best": {}, "avg": None}
            continue
        m = re.search(r"confidence threshold (\S+), recall ([0-9.]+)=", line)
        if m and cls:
            values = lines[i + 2].split()
            out[cls]["curve"].append((m.group(1), m.group(2), dict(zip(TABLE, values, strict=True))))
            continue
        if line.startswith(" sAMOTA") and cls:
            out[cls]["avg"] = lines[i + 1].split()
            continue
        for label, key in DETAILS.items():
            if cls and line.startswith(label + " ") and len(line) == 80:
                out[cls]["best"][key] = line[70:].strip()
    return out


def _fmt(value: float | int, integer: bool) -> str:
    return f"{value:d}" if integer else f"{value:.4f}"


INTEGER = {"TP", "FP", "FN", "IDS", "FRAG", "ignored_TP", "ignored_FN", "gt_objects", "ignored_gt_objects",
           "gt_trajectories", "tracker_objects", "ignored_tracker_objects", "tracker_trajectories"}


def _printed(res: ClearResult, field: str) -> str:
    return _fmt(getattr(res, field), field in INTEGER)


@pytest.fixture(scope="module")
def pointrcnn_sequences(shared_data: Path) -> list[tuple]:
    root = TrackingRoot(shared_data / "kitti_tracking")
    lengths = sequence_lengths(root, list(SEQS))
    trk_dir = shared_data / "ab3dmot_output" / "pointrcnn_val"
    return [(read_tracking_file(root.label_path(s), lengths[s]),
             read_tracking_file(trk_dir / f"{s}.txt", lengths[s]), lengths[s]) for s in SEQS]


@pytest.mark.parametrize("mode", MODES)
def test_every_printed_figure_matches_the_script(shared_data: Path, pointrcnn_sequences: list,
                                                 mode: str) -> None:
    printed = parse_script_output((shared_data / "ab3dmot_output" / "evaluate" / f"{mode}.txt").read_text())
    sim, iou = MODES[mode]
    assert set(printed) == set(CLASSES)
    for cls in CLASSES:
        res = evaluate_class(pointrcnn_sequences, cls, Ab3dmotSettings(sim=sim, iou=iou))
        ref = printed[cls]
        assert len(res.curve) == len(ref["curve"]), cls
        for point, (thr, rec, table) in zip(res.curve, ref["curve"], strict=True):
            assert (f"{point.threshold:f}", f"{point.recall_point:f}") == (thr, rec), cls
            assert {f: _printed(point, f) for f in TABLE} == table, (cls, thr, rec)
        assert res.best is not None
        assert {f: _printed(res.best, f) for f in DETAILS.values()} == ref["best"], cls
        assert [f"{v:.4f}" for v in (res.sAMOTA, res.AMOTA, res.AMOTP)] == ref["avg"], cls


def test_eval_json_carries_the_protocol(shared_data: Path, tmp_path: Path) -> None:
    trackers = tmp_path / "trackers" / "ab3dmot" / "data"
    trackers.mkdir(parents=True)
    for s in SEQS:
        (trackers / f"{s}.txt").symlink_to(shared_data / "ab3dmot_output" / "pointrcnn_val" / f"{s}.txt")
    cfg = EvalConfig(classes=("car",), metrics=("samota",))
    res = evaluate(shared_data / "kitti_tracking", tmp_path / "trackers", sequences=list(SEQS), config=cfg)
    car = res.summary["ab3dmot"]["car"]
    assert [round(car[f], 2) for f in ("sAMOTA", "AMOTA", "AMOTP")] == [88.03, 42.48, 76.03]
    detail = car["samota"]
    assert detail["protocol"] == "ab3dmot" and detail["sim"] == "3d" and detail["iou"] == 0.25
    assert detail["best"]["TP"] == 4649 and detail["best"]["MOTA"] == pytest.approx(83.37, abs=5e-3)
    assert detail["curve"][0]["recall_point"] == pytest.approx(2.5) and detail["curve"][0]["FP"] == 2
    assert detail["curve"][0]["threshold"] == pytest.approx(12.044427, abs=1e-6)
    assert detail["sAMOTA"] == car["sAMOTA"]


# ---- the parts -------------------------------------------------------------------------------------------


def test_munkres_ties_follow_the_devkit() -> None:
    # All-equal costs: step 2 stars the first zero of each row in row-major order.
    rows, cols = munkres(np.zeros((3, 3)))
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [0, 1, 2]
    # Rectangular: padded with zeros; a 1e9 (gated) pair still comes back as an assignment.
    rows, cols = munkres(np.array([[1e9, 1e9], [0.2, 1e9], [0.1, 0.3]]))
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(1, 0), (2, 1)]
    assert munkres(np.zeros((0, 3)))[0].size == 0 and munkres(np.zeros((2, 0)))[0].size == 0


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_munkres_is_optimal(n: int, m: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    cost = rng.random((n, m))
    cost[rng.random((n, m)) < 0.3] = 1e9
    rows, cols = munkres(cost)
    assert len(rows) == min(n, m)
    assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
    r2, c2 = linear_sum_assignment(cost)
    assert cost[rows, cols].sum() == pytest.approx(cost[r2, c2].sum(), rel=1e-12, abs=1e-6)


def _shapely_camera_iou(a: np.ndarray, b: np.ndarray) -> float:
    def quad(box: np.ndarray) -> Polygon:
        x, _, z, _, w, length, ry = box
        c, s = np.cos(ry), np.sin(ry)
        half = ((length / 2, w / 2), (length / 2, -w / 2), (-length / 2, -w / 2), (-length / 2, w / 2))
        pts = [(c * dx + s * dz + x, -s * dx + c * dz + z) for dx, dz in half]
        return Polygon(pts)
    height = max(0.0, min(a[1], b[1]) - max(a[1] - a[3], b[1] - b[3]))
    inter = quad(a).intersection(quad(b)).area * height
    return inter / (a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=3, max_size=3),
       st.lists(st.floats(0.5, 4), min_size=6, max_size=6), st.floats(-3.2, 3.2), st.floats(-3.2, 3.2))
def test_camera_iou_against_shapely(off: list[float], dims: list[float], ry_a: float, ry_b: float) -> None:
    a = np.array([1.0, 1.6, 15.0, dims[0], dims[1], dims[2], ry_a])
    b = np.array([1.0 + off[0], 1.6 + 0.3 * off[1], 15.0 + off[2], dims[3], dims[4], dims[5], ry_b])
    ours = camera_iou_3d_pairs(a[None], b[None], np.zeros(1, np.int64), np.zeros(1, np.int64))[0]
    assert ours == pytest.approx(_shapely_camera_iou(a, b), abs=1e-9)


def test_camera_iou_by_hand() -> None:
    a = np.array([[0.0, 1.0, 10.0, 2.0, 2.0, 4.0, 0.0]])  # x y z h w l ry: 4 (x) by 2 (z) by 2 (y)
    b = np.array([[1.0, 1.5, 10.0, 2.0, 2.0, 4.0, 0.0],   # shifted 1 m in x, 0.5 m down: 3*2 * 1.5 = 9
                  [0.0, 1.0, 10.0, 2.0, 2.0, 4.0, np.pi / 2],  # rotated 90 deg: 2*2 * 2 = 8
                  [0.0, 1.0, 10.0, 2.0, 2.0, 4.0, 0.0]])
    iou = camera_iou_3d_pairs(a, b, np.zeros(3, np.int64), np.arange(3))
    np.testing.assert_allclose(iou, [9 / (32 - 9), 8 / (32 - 8), 1.0], atol=1e-12)


def test_image_overlap_by_hand() -> None:
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[5.0, 5.0, 15.0, 15.0], [10.0, 0.0, 20.0, 10.0], [2.0, 2.0, 4.0, 4.0]])
    i = np.zeros(3, np.int64)
    np.testing.assert_allclose(image_overlap_pairs(a, b, i, np.arange(3), True), [25 / 175, 0.0, 4 / 100])
    np.testing.assert_allclose(image_overlap_pairs(b, a, np.arange(3), i, False), [0.25, 0.0, 1.0])


def test_get_thresholds_by_hand() -> None:
    # 4 ground truth, 4 matched scores, 4 recall points: r 0.25 .. 1.0 at the 1st .. 4th score.
    assert get_thresholds([0.3, 0.9, 0.5, 0.7], 4, 4) == ([0.7, 0.5, 0.3], [0.25, 0.5, 0.75])
    # 2 matched of 4: recall reaches 0.5; the last score is always kept.
    assert get_thresholds([0.9, 0.8], 4, 4) == ([0.8], [0.25])


def _line(frame: int, tid: int, typ: str, x: float, z: float, score: float | None = None, y2: float = 230.0,
          box: tuple[float, float] = (600.0, 700.0), occ: int = 0) -> str:
    text = f"{frame} {tid} {typ} 0 {occ} -1.5 {box[0]} 170 {box[1]} {y2} 1.5 1.6 3.9 {x} 1.6 {z} 0"
    return text + (f" {score}" if score is not None else "")


def _case(tmp_path: Path, gt: list[str], trk: list[str], frames: int) -> list[tuple]:
    (tmp_path / "gt.txt").write_text("\n".join(gt) + "\n")
    (tmp_path / "trk.txt").write_text("\n".join(trk) + "\n")
    gt_rows = read_tracking_file(tmp_path / "gt.txt", frames)
    return [(gt_rows, read_tracking_file(tmp_path / "trk.txt", frames), frames)]


def test_small_case_by_hand(tmp_path: Path) -> None:
    """Two cars over 4 frames; track 7 follows car 0 but switches to id 8 in frame 2 and misses frame 3;
    a van, a false positive and a box in a DontCare region are ignored or counted as the script does."""
    gt = [_line(f, 0, "Car", 0.0, 15.0) for f in range(4)] + [_line(f, 1, "Car", 5.0, 30.0) for f in range(4)]
    gt += [_line(0, 2, "Van", -5.0, 20.0),
           "1 -1 DontCare -1 -1 -10 100 100 300 300 -1 -1 -1 -1000 -1000 -1000 -10"]
    trk = [_line(0, 7, "Car", 0.0, 15.0, 0.9), _line(1, 7, "Car", 0.0, 15.0, 0.9),
           _line(2, 8, "Car", 0.0, 15.0, 0.7)]
    trk += [_line(f, 9, "Car", 5.0, 30.0, 0.6) for f in range(4)]
    trk += [_line(0, 3, "Car", -5.0, 20.0, 0.8),                       # on the van: an ignored TP
            _line(1, 4, "Car", 20.0, 40.0, 0.95),                       # nothing there: FP
            _line(1, 5, "Car", 30.0, 40.0, 0.95, box=(150.0, 250.0))]   # inside the DontCare region: ignored
    res = evaluate_class(_case(tmp_path, gt, trk, 5), "car", Ab3dmotSettings())
    best = res.best
    assert best is not None
    # Best threshold: the lowest TP score (0.6), which keeps every box. Car 0 found in frames 0-2 (one switch
    # 7 -> 8), car 1 in all 4; TP counts the van match too (ignored TP); the van's trajectory is left out.
    assert (best.TP, best.ignored_TP, best.FN, best.FP, best.IDS) == (8, 1, 1, 1, 1)
    assert (best.gt_objects, best.ignored_gt_objects) == (9, 1)
    assert (best.tracker_objects, best.ignored_tracker_objects) == (10, 1)
    assert (best.gt_trajectories, best.tracker_trajectories) == (3, 6)
    assert best.MOTA == pytest.approx(1 - (1 + 1 + 1) / 8)
    assert best.FAR == pytest.approx(1 / 6)  # the devkit counts 5 + 1 frames
    assert best.threshold == 0.6 and (best.MT, best.PT, best.ML, best.FRAG) == (0.5, 0.5, 0.0, 0)  # 3/4, 4/4


def test_matched_boxes_stay_valid_across_passes(tmp_path: Path) -> None:
    """The script never resets a tracker box's ``valid`` flag: a Van box matched at a high threshold is a
    false positive at a lower one, where a better box takes its car, instead of an ignored neighbour."""
    gt = [_line(0, 0, "Car", 0.0, 15.0), _line(1, 5, "Car", 5.0, 30.0), _line(2, 5, "Car", 5.0, 30.0)]
    trk = [_line(0, 1, "Van", 0.3, 15.0, 0.9), _line(0, 2, "Car", 0.0, 15.0, 0.4),
           _line(1, 3, "Car", 5.0, 30.0, 0.9), _line(2, 3, "Car", 5.0, 30.0, 0.9)]
    seqs = _case(tmp_path, gt, trk, 3)
    st_ = Ab3dmotSettings(points=2)
    res = evaluate_class(seqs, "car", st_)
    # TP scores 0.9 0.9 0.4 of 3 ground truth -> recall points 0.5 (0.9) and 1.0 (0.4).
    assert [(p.threshold, p.recall_point) for p in res.curve] == [(0.9, 0.5), (0.4, 1.0)]
    assert (res.curve[0].TP, res.curve[0].FP, res.curve[0].ignored_tracker_objects) == (3, 0, 0)
    assert (res.curve[1].TP, res.curve[1].FP, res.curve[1].ignored_tracker_objects) == (3, 1, 0)
    fresh, _ = _Evaluation(prepare_class(seqs, "car", st_)).run(0.4, 1.0)
    assert (fresh.TP, fresh.FP, fresh.ignored_tracker_objects) == (3, 0, 1)


def _reference_sum(values: list[float], compensated: bool) -> float:
    """CPython's float ``sum``: sequential before 3.12, Neumaier-compensated from 3.12 on."""
    total = c = 0.0
    for x in values:
        t = total + x
        if compensated:
            c += (total - t) + x if abs(total) >= abs(x) else (x - t) + total
        total = t
    return total + c if compensated and c else total


@settings(max_examples=100, deadline=None)
@given(st.lists(st.lists(st.floats(-5, 15, allow_nan=False), min_size=1, max_size=9), min_size=1, max_size=6),
       st.integers(1, 5), st.booleans())
def test_track_means_repeat_pythons_sum(tracks: list[list[float]], passes: int, compensated: bool) -> None:
    """Each pass re-averages the previous pass's means with Python's ``sum``; an ulp of drift decides
    whether the track at a threshold is kept. Both CPython variants, and the running one is ``sum``."""
    scores = np.array([s for t in tracks for s in t])
    start = np.concatenate([[0], np.cumsum([len(t) for t in tracks])]).astype(np.int64)
    order = np.arange(scores.size, dtype=np.int64)
    expected = [list(t) for t in tracks]
    for _ in range(passes):
        _mean_scores(scores, order, start, compensated)
        for t in expected:
            assert _reference_sum(t, COMPENSATED_SUM) == sum(t)
        expected = [[_reference_sum(t, compensated) / float(len(t))] * len(t) for t in expected]
    assert scores.tolist() == [s for t in expected for s in t]


@pytest.mark.parametrize("mode", MODES)
def test_printout_is_the_scripts_stdout(shared_data: Path, pointrcnn_sequences: list, mode: str) -> None:
    """Our results printed the script's way are its stdout, character for character."""
    sim, iou = MODES[mode]
    res = {c: evaluate_class(pointrcnn_sequences, c, Ab3dmotSettings(sim=sim, iou=iou)) for c in CLASSES}
    ref = (shared_data / "ab3dmot_output" / "evaluate" / f"{mode}.txt").read_text()
    assert script_printout(res, sim, len(SEQS)) == ref[ref.index("Processing Result"):]


@pytest.fixture(scope="module")
def ab3dmot_trackers(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A TrackEval trackers folder with AB3DMOT's val output as tracker ``ab3dmot`` (links, not copies)."""
    trackers = tmp_path_factory.mktemp("trackers")
    (trackers / "ab3dmot" / "data").mkdir(parents=True)
    for s in SEQS:
        (trackers / "ab3dmot" / "data" / f"{s}.txt").symlink_to(
            shared_data / "ab3dmot_output" / "pointrcnn_val" / f"{s}.txt")
    return trackers


def test_reports_carry_tables_curves_and_printout(shared_data: Path, ab3dmot_trackers: Path,
                                                 tmp_path: Path) -> None:
    cfg = EvalConfig(classes=("car", "cyclist"), metrics=("samota",))
    res = evaluate(shared_data / "kitti_tracking", ab3dmot_trackers, sequences=list(SEQS), config=cfg)
    written = {p.name for p in write_reports(res, tmp_path)}
    assert {"samota.md", "samota_car.png", "samota_car.pdf", "samota_cyclist.png",
            "samota_ab3dmot_ab3dmot.txt", "report.md", "per_class.csv"} <= written
    md = (tmp_path / "samota.md").read_text()
    assert "| ab3dmot | 0.8803 | 0.4248 | 0.7603 | 37 |" in md and "| true positives | 4649 |" in md
    assert "(samota.md)" in (tmp_path / "report.md").read_text()
    height, width = imread(tmp_path / "samota_car.png").shape[:2]
    assert width >= 16 * 200 and height >= 7 * 200
    assert (tmp_path / "samota_car.pdf").read_bytes().startswith(b"%PDF")
    printout = (tmp_path / "samota_ab3dmot_ab3dmot.txt").read_text()
    ref = (shared_data / "ab3dmot_output" / "evaluate" / "3D_0.25.txt").read_text()
    car = ref[ref.index("Evaluate Object Class: CAR"):]
    assert car in printout and "Evaluate Object Class: CYCLIST" in printout
    header = (tmp_path / "per_class.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["tracker", "class", "sAMOTA", "AMOTA", "AMOTP"] and "samota" not in header


def test_cli_samota_options(shared_data: Path, ab3dmot_trackers: Path, tmp_path: Path) -> None:
    from dft_cli.main import app
    base = ["eval", str(shared_data / "kitti_tracking"), str(ab3dmot_trackers), "--seqs", ",".join(SEQS),
            "--classes", "cyclist", "--metrics", "samota", "--no-progress"]
    js = tmp_path / "r.json"
    run = CliRunner().invoke(app, [*base, "--samota-sim", "2d", "--json", str(js)])
    assert run.exit_code == 0, run.output
    cyc = json.loads(js.read_text())["ab3dmot"]["cyclist"]
    assert (cyc["samota"]["sim"], cyc["samota"]["iou"], round(cyc["sAMOTA"], 2)) == ("2d", 0.5, 87.23)
    run = CliRunner().invoke(app, [*base, "--samota-protocol", "dft", "--json", str(js)])
    assert run.exit_code == 0, run.output
    dft = json.loads(js.read_text())["ab3dmot"]["cyclist"]["samota"]
    assert dft["protocol"] == "dft" and dft["best"]["ignored_TP"] is None and dft["curve"]
    run = CliRunner().invoke(app, [*base, "--samota-protocol", "dft", "--samota-sim", "2d"])
    assert run.exit_code == 2 and "samota_sim" in run.output
    run = CliRunner().invoke(app, [*base, "--samota-protocol", "kitti"])
    assert run.exit_code == 2 and "samota_protocol" in run.output


def test_duplicate_ids_among_loaded_types_are_refused(tmp_path: Path) -> None:
    gt = [_line(0, 0, "Car", 0.0, 15.0)]
    trk = [_line(0, 4, "Car", 0.0, 15.0, 0.9), _line(0, 4, "Van", 9.0, 25.0, 0.9)]
    with pytest.raises(DftInputError) as e:
        evaluate_class(_case(tmp_path, gt, trk, 1), "car", Ab3dmotSettings())
    assert e.value.line == 2 and "twice in frame 0" in e.value.message
    # Pedestrians load neither type: the same ids are fine there (and KITTI's Person is not loaded either).
    assert evaluate_class(_case(tmp_path, gt, trk, 1), "pedestrian", Ab3dmotSettings()).best is None


@settings(max_examples=300, deadline=None)
@given(st.floats(-20, 20), st.floats(2, 60), st.floats(-3.2, 3.2),
       st.lists(st.floats(0.3, 5), min_size=3, max_size=3))
def test_camera_iou_of_a_box_with_itself_is_one(x: float, z: float, ry: float, dims: list[float]) -> None:
    """Where the script's clip degenerates (edges along edges) we take the endpoint on the edge."""
    box = np.array([[x, 1.6, z, dims[0], dims[1], dims[2], ry]])
    i = np.zeros(1, np.int64)
    assert camera_iou_3d_pairs(box, box, i, i)[0] == pytest.approx(1.0, abs=1e-9)
