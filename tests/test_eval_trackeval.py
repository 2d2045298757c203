"""On the 21 real KITTI label sequences: ``--sim 2d`` equals TrackEval's own Kitti2DBox run exactly (every
HOTA / CLEAR / Identity / Count field, and the JSON's counts MT, PT, ML, Frag, TP, FN, FP, IDTP, IDFN, IDFP,
Dets, GT_Dets, IDs, GT_IDs); ground truth against itself scores 100 in every mode; the batched 3D similarity
equals per-frame IoU calls."""

from __future__ import annotations

import contextlib
import io
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trackeval
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from perturb_tracks import perturbed_result

from dft_bench.eval import EvalConfig, evaluate
from dft_bench.eval.config import CLASS_RULES
from dft_bench.eval.data import read_tracking_file, sequence_lengths
from dft_bench.eval.kitti3d import scored_sequence
from dft_bench.eval.preprocess import frame_similarities, preprocess_sequence
from dft_bench.eval.runner import CLEAR_COUNTS, COMBINED, COUNT_FIELDS, IDENTITY_COUNTS, IDENTITY_FIELDS
from dft_data.geometry import bev_iou, iou_3d
from dft_data.kitti.root import TrackingRoot

SEED = 5


@pytest.fixture(scope="module")
def perturbed(kitti_tracking: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """TRACKERS_DIR with tracker ``pert``: a perturbed copy of all 21 label sequences."""
    out = tmp_path_factory.mktemp("trackers")
    root = TrackingRoot(kitti_tracking)
    seqs = root.sequences()
    lengths = sequence_lengths(root, seqs)
    (out / "pert" / "data").mkdir(parents=True)
    for i, s in enumerate(seqs):
        rows = read_tracking_file(root.label_path(s), lengths[s])
        text = perturbed_result(rows, np.random.default_rng([SEED, i]))
        (out / "pert" / "data" / f"{s}.txt").write_text(text)
    return out


def _trackeval_kitti2dbox(gt_folder: Path, trackers: Path, split: str, out: Path) -> dict:
    """TrackEval's official KITTI 2D box evaluation, every output and print switched off."""
    off = ("USE_PARALLEL", "PRINT_RESULTS", "PRINT_CONFIG", "TIME_PROGRESS", "OUTPUT_SUMMARY",
           "OUTPUT_DETAILED", "PLOT_CURVES")
    eval_config = {**dict.fromkeys(off, False), "LOG_ON_ERROR": None}
    dataset_config = {"GT_FOLDER": str(gt_folder), "TRACKERS_FOLDER": str(trackers), "SPLIT_TO_EVAL": split,
                      "PRINT_CONFIG": False, "OUTPUT_FOLDER": str(out)}
    metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
               trackeval.metrics.Identity({"PRINT_CONFIG": False})]  # the Evaluator adds Count itself
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        evaluator = trackeval.Evaluator(eval_config)
        res, _ = evaluator.evaluate([trackeval.datasets.Kitti2DBox(dataset_config)], metrics)
    return res["Kitti2DBox"]


def _trackeval_gt_folder(kitti_tracking: Path, tmp: Path, seqmap: str | None = None) -> Path:
    """TrackEval's expected GT layout: label_02 (a link to the real labels) and a seqmap."""
    gt = tmp / "gt"
    gt.mkdir()
    (gt / "label_02").symlink_to(kitti_tracking / "label_02", target_is_directory=True)
    if seqmap is None:
        shutil.copy(kitti_tracking / "evaluate_tracking.seqmap.training", gt)
    else:
        (gt / "evaluate_tracking.seqmap.one").write_text(seqmap)
    return gt


def test_2d_equals_trackeval_kitti2dbox(kitti_tracking: Path, perturbed: Path, tmp_path: Path) -> None:
    ref = _trackeval_kitti2dbox(_trackeval_gt_folder(kitti_tracking, tmp_path), perturbed, "training",
                                tmp_path / "te_out")["pert"]
    res = evaluate(kitti_tracking, perturbed)
    ours = res.details["pert"]
    assert len(ours["car"]) == 22  # 21 sequences and the combination
    compared = 0
    for cls in ("car", "pedestrian"):
        for seq, by_metric in ours[cls].items():
            assert set(by_metric) == {"HOTA", "CLEAR", "Identity", "Count"}
            for metric, fields in by_metric.items():
                for field, value in fields.items():
                    expected = ref[seq][cls][metric][field]
                    np.testing.assert_array_equal(value, expected, err_msg=f"{cls} {seq} {field}")
                    compared += 1
            _check_json_fields(res, cls, seq, ref[seq][cls])
    assert compared > 1700  # ~48 fields x 22 x 2
    comb = ours["car"]["COMBINED_SEQ"]
    # The perturbation is felt everywhere: misses, false positives, id switches.
    assert comb["CLEAR"]["CLR_FN"] > 1000 and comb["CLEAR"]["CLR_FP"] > 500 and comb["CLEAR"]["IDSW"] > 10
    assert 0.5 < np.mean(comb["HOTA"]["HOTA"]) < 0.9


def _check_json_fields(res, cls: str, seq: str, ref: dict) -> None:
    """The summary / per-sequence JSON fields of one sequence (or the combination) against TrackEval's
    results: counts as the same integers, scores as the same fractions in percent."""
    fields = res.summary["pert"][cls] if seq == COMBINED else res.per_sequence["pert"][cls][seq]
    expected = {k: ref["CLEAR"][f] for k, f in CLEAR_COUNTS.items()}
    expected |= {f: ref["Identity"][f] for f in IDENTITY_COUNTS} | {f: ref["Count"][f] for f in COUNT_FIELDS}
    for name, value in expected.items():
        assert type(fields[name]) is int and fields[name] == value, (cls, seq, name)
    for name in IDENTITY_FIELDS:
        assert fields[name] == 100.0 * float(ref["Identity"][name]), (cls, seq, name)


def test_unknown_type_crashes_trackeval_not_us(kitti_tracking: Path, tmp_path: Path) -> None:
    gt = _trackeval_gt_folder(kitti_tracking, tmp_path, "0016 empty 000000 000209\n")
    trackers = tmp_path / "trackers"
    (trackers / "bus" / "data").mkdir(parents=True)
    text = (kitti_tracking / "label_02" / "0016.txt").read_text()
    bus = "3 999 Bus 0 0 -1.5 600 170 700 230 1.5 2.5 11 2 1.6 15 0\n"
    (trackers / "bus" / "data" / "0016.txt").write_text(text + bus)
    with pytest.raises(trackeval.utils.TrackEvalException):
        _trackeval_kitti2dbox(gt, trackers, "one", tmp_path / "te_out")
    with_bus = evaluate(kitti_tracking, trackers, sequences=["0016"]).summary["bus"]
    (trackers / "bus" / "data" / "0016.txt").write_text(text)
    assert with_bus == evaluate(kitti_tracking, trackers, sequences=["0016"]).summary["bus"]


@pytest.mark.parametrize("sim", ["2d", "bev", "3d"])
def test_ground_truth_against_itself_scores_100(kitti_tracking: Path, tmp_path: Path, sim: str) -> None:
    seqs = ["0012", "0016", "0017"]
    (tmp_path / "gt_copy" / "data").mkdir(parents=True)
    for s in seqs:  # without DontCare rows: AB3DMOT's sAMOTA refuses a result with id -1 twice in a frame
        lines = (kitti_tracking / "label_02" / f"{s}.txt").read_text().splitlines(keepends=True)
        kept = "".join(x for x in lines if " DontCare " not in x)
        (tmp_path / "gt_copy" / "data" / f"{s}.txt").write_text(kept)
    cfg = EvalConfig(sim=sim, classes=("car", "pedestrian", "cyclist"),
                     metrics=("hota", "clear", "identity", "samota"))
    res = evaluate(kitti_tracking, tmp_path, sequences=seqs, config=cfg)
    for cls, fields in res.summary["gt_copy"].items():
        assert fields["samota"]["best"]["FP"] == fields["samota"]["best"]["FN"] == 0
        zero = {"IDSW", "FP", "FN", "PT", "ML", "IDFN", "IDFP"}  # Frag: TrackEval counts label gaps
        same = {"MT": "GT_IDs", "IDs": "GT_IDs", "TP": "GT_Dets", "IDTP": "GT_Dets", "Dets": "GT_Dets"}
        for name, value in fields.items():
            if name in same:
                assert value == fields[same[name]] > 0, (cls, name)
            elif name not in ("samota", "GT_IDs", "GT_Dets", "Frag"):
                assert value == pytest.approx(0 if name in zero else 100, abs=1e-6), (cls, name)
        assert res.per_sequence["gt_copy"][cls]["0016"]["GT_Dets"] > 0


def test_batched_similarity_equals_per_frame_iou(kitti_tracking: Path, perturbed: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    n = sequence_lengths(root, ["0019"])["0019"]
    gt = read_tracking_file(root.label_path("0019"), n)
    trk = read_tracking_file(perturbed / "pert" / "data" / "0019.txt", n)
    for sim, iou in (("bev", bev_iou), ("3d", iou_3d)):
        sc = scored_sequence("0019", n, sim, gt, trk, root.calib("0019"))
        g_groups = [np.flatnonzero((gt.frame == t) & (gt.type != "dontcare")) for t in range(n)]
        k_groups = [np.flatnonzero(trk.frame == t) for t in range(n)]
        batched = sc.frame_similarities(g_groups, k_groups)
        pairs = 0
        for g, k, got in zip(g_groups, k_groups, batched, strict=True):
            assert got.shape == (len(g), len(k))
            if len(g) and len(k):
                np.testing.assert_allclose(got, iou(sc.gt_lidar[g], sc.trk_lidar[k]), rtol=0, atol=1e-9)
                pairs += got.size
        assert pairs > 10_000


def _fmt(box: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(f"{v:.3f}" for v in box)


def _random_scene(rng: np.random.Generator, frames: int) -> tuple[str, str]:
    """Ground truth and tracker text of one random sequence: overlapping, tiny, occluded, truncated,
    distractor and DontCare boxes, tracker copies (jittered) and strays."""
    gt_lines, trk_lines = [], []
    gt_types = ["Car", "Van", "Pedestrian", "Person", "Cyclist", "Truck"]
    for f in range(frames):
        boxes = []
        for i in range(rng.integers(0, 7)):
            x1, y1 = rng.uniform(0, 1100), rng.uniform(0, 300)
            box = (x1, y1, x1 + rng.uniform(5, 150), y1 + rng.uniform(5, 90))
            boxes.append(box)
            typ, occ, trunc = rng.choice(gt_types), rng.integers(0, 4), rng.integers(0, 3)
            gt_lines.append(f"{f} {i} {typ} {trunc} {occ} 0 {_fmt(box)} 1.5 1.6 3.9 0 1 9 0")
        for _ in range(rng.integers(0, 3)):
            x1, y1 = rng.uniform(0, 1100), rng.uniform(0, 300)
            box = (x1, y1, x1 + rng.uniform(20, 200), y1 + rng.uniform(20, 100))
            gt_lines.append(f"{f} -1 DontCare -1 -1 -10 {_fmt(box)} -1 -1 -1 -1000 -1000 -1000 -10")
        ids = rng.permutation(20)
        for j in range(rng.integers(0, 8)):
            if boxes and rng.random() < 0.7:
                box = np.array(boxes[rng.integers(len(boxes))]) + rng.normal(0, 8, 4)
            else:
                x1, y1 = rng.uniform(0, 1100), rng.uniform(0, 300)
                box = np.array([x1, y1, x1 + rng.uniform(5, 150), y1 + rng.uniform(5, 90)])
            typ = rng.choice(["Car", "Pedestrian", "Van", "Cyclist"])
            trk_lines.append(f"{f} {ids[j]} {typ} 0 0 0 {_fmt(box)} 1.5 1.6 3.9 0 1 9 0 {rng.uniform():.3f}")
    return "\n".join(gt_lines) + "\n", "\n".join(trk_lines) + "\n"


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1))
def test_2d_equals_kitti2dbox_on_random_scenes(seed: int) -> None:
    frames = 4
    gt_text, trk_text = _random_scene(np.random.default_rng(seed), frames)
    with tempfile.TemporaryDirectory() as tmp:
        gt, trackers = Path(tmp) / "gt", Path(tmp) / "trackers"
        (gt / "label_02").mkdir(parents=True)
        (gt / "label_02" / "0000.txt").write_text(gt_text)
        (gt / "evaluate_tracking.seqmap.one").write_text(f"0000 empty 000000 {frames:06d}\n")
        (trackers / "rnd" / "data").mkdir(parents=True)
        (trackers / "rnd" / "data" / "0000.txt").write_text(trk_text)
        ref = _trackeval_kitti2dbox(gt, trackers, "one", Path(tmp) / "out")["rnd"]
        ours = evaluate(gt, trackers).details["rnd"]
    for cls in ("car", "pedestrian"):
        for seq, by_metric in ours[cls].items():
            for metric, fields in by_metric.items():
                for field, value in fields.items():
                    expected = ref[seq][cls][metric][field]
                    np.testing.assert_array_equal(value, expected, err_msg=f"{cls} {field}")


def test_threshold_cache_gives_the_same_data(kitti_tracking: Path, perturbed: Path) -> None:
    """sAMOTA's per-frame cache across score thresholds changes nothing in the preprocessed data."""
    root = TrackingRoot(kitti_tracking)
    n = sequence_lengths(root, ["0016"])["0016"]
    gt = read_tracking_file(root.label_path("0016"), n)
    trk = read_tracking_file(perturbed / "pert" / "data" / "0016.txt", n)
    sc = scored_sequence("0016", n, "3d", gt, trk, root.calib("0016"))
    rules, cfg = [CLASS_RULES["car"]], EvalConfig(sim="3d")
    frames, cache = frame_similarities(sc, rules), {}
    for thr in (0.9, 0.75, 0.6, 0.0):
        cached = preprocess_sequence(sc, rules, cfg, frames, keep=trk.score >= thr, cache=cache)[0]
        fresh = preprocess_sequence(sc, rules, cfg, keep=trk.score >= thr)[0]
        assert cached.keys() == fresh.keys()
        for k, v in fresh.items():
            if isinstance(v, list):
                assert all(np.array_equal(a, b) for a, b in zip(v, cached[k], strict=True))
            else:
                assert v == cached[k], k
    assert len(cache) < 4 * n
