"""``evaluate()``: score trackers against a KITTI tracking ground truth with TrackEval's metrics.

The files are read here (:mod:`dft_bench.eval.data`), boxed and compared (:mod:`dft_bench.eval.kitti3d`),
preprocessed (:mod:`dft_bench.eval.preprocess`), and only then handed to ``trackeval.metrics.HOTA /
CLEAR / Identity``'s ``eval_sequence`` and ``combine_sequences``. TrackEval's Evaluator and datasets are
not used, which avoids their pitfalls: no config dicts mutated or printed, nothing written into
site-packages, no class-filter crash on unknown types, no pickling, no plotting side effects.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trackeval
from rich.progress import Progress

from dft_bench.eval.config import CLASS_RULES, DEFAULT_METRICS, EvalConfig
from dft_bench.eval.data import TrackRows, empty_rows, read_tracking_file, sequence_lengths
from dft_bench.eval.kitti3d import ScoredSequence, scored_sequence
from dft_bench.eval.preprocess import preprocess_sequence
from dft_bench.eval.samota import SAMOTA_FIELDS, samota_scores
from dft_data.errors import DftInputError
from dft_data.kitti.calib import Calib
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import normalise_sequence

#: HOTA's summary fields (means over alpha, percent), then CLEAR's and Identity's.
HOTA_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
CLEAR_FIELDS = ("MOTA", "MOTP", "IDSW")
IDENTITY_FIELDS = ("IDF1",)
#: The arrays over alpha kept for the plots.
CURVE_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
COMBINED = "COMBINED_SEQ"


@dataclass(frozen=True)
class EvalResult:
    """The scores of every tracker and class.

    summary: ``{tracker: {class: {field: value}}}``, the SPEC JSON (percent; IDSW a count).
    per_sequence: ``{tracker: {class: {seq: {field: value}}}}`` with the same fields plus ``GT_Dets`` and
    ``Dets`` (ground-truth and tracker boxes after preprocessing).
    curves: ``{tracker: {class: {"alpha": [...], "HOTA": [...], ...}}}``, fractions over alpha 0.05..0.95.
    details: ``{tracker: {class: {seq or "COMBINED_SEQ": {metric: TrackEval result dict}}}}``, TrackEval's
    own per-sequence and combined results (arrays over alpha for HOTA).
    """

    config: EvalConfig
    sequences: tuple[str, ...]
    trackers: tuple[str, ...]
    summary: dict[str, dict[str, dict[str, float]]]
    per_sequence: dict[str, dict[str, dict[str, dict[str, float]]]]
    curves: dict[str, dict[str, dict[str, list[float]]]]
    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]]
    warnings: tuple[str, ...]


def _metric_objects(cfg: EvalConfig) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if "hota" in cfg.metrics:
        out["HOTA"] = trackeval.metrics.HOTA()
    if "clear" in cfg.metrics:
        out["CLEAR"] = trackeval.metrics.CLEAR({"THRESHOLD": cfg.clear_iou, "PRINT_CONFIG": False})
    if "identity" in cfg.metrics:
        out["Identity"] = trackeval.metrics.Identity({"THRESHOLD": cfg.clear_iou, "PRINT_CONFIG": False})
    return out


def _eval_sequence(metric: Any, data: dict[str, Any]) -> dict[str, Any]:
    """``metric.eval_sequence(data)`` without TrackEval's timing wrapper, which prints whenever any
    Evaluator in the process turned its global timing flag on."""
    return type(metric).eval_sequence.__wrapped__(metric, data)


def summarise(res: dict[str, dict[str, Any]]) -> dict[str, float]:
    """SPEC fields (percent) of one sequence's or the combined TrackEval results ``{metric: fields}``."""
    out: dict[str, float] = {}
    if "HOTA" in res:
        out.update({f: 100.0 * float(np.mean(res["HOTA"][f])) for f in HOTA_FIELDS})
    if "CLEAR" in res:
        out["MOTA"] = 100.0 * float(res["CLEAR"]["MOTA"])
        out["MOTP"] = 100.0 * float(res["CLEAR"]["MOTP"])
        out["IDSW"] = int(res["CLEAR"]["IDSW"])
    if "Identity" in res:
        out["IDF1"] = 100.0 * float(res["Identity"]["IDF1"])
    if "sAMOTA" in res:
        out.update({f: 100.0 * float(res["sAMOTA"][f]) for f in SAMOTA_FIELDS})
    return out


def list_trackers(trackers_dir: Path, trackers: list[str] | None) -> list[str]:
    """Tracker names: folders of ``trackers_dir`` with a ``data`` folder (all, sorted) or the given ones."""
    if not trackers_dir.is_dir():
        raise DftInputError(trackers_dir, "trackers folder is not a directory")
    found = sorted(p.name for p in trackers_dir.iterdir() if (p / "data").is_dir())
    if trackers is None:
        if not found:
            raise DftInputError(trackers_dir, "no tracker folders (TRACKERS_DIR/<tracker>/data/SSSS.txt)")
        return found
    missing = [t for t in trackers if t not in found]
    if missing:
        raise DftInputError(trackers_dir, f"no such tracker (with a data/ folder): {', '.join(missing)}")
    return list(trackers)


def choose_sequences(root: TrackingRoot, sequences: list[str] | None) -> list[str]:
    """The requested sequences (every labelled one by default); each needs a label file."""
    labelled = [s for s in root.sequences() if root.has_labels(s)]
    if sequences is None:
        if not labelled:
            raise DftInputError(root.path, "no label_02 files in the ground-truth root")
        return labelled
    chosen = sorted({normalise_sequence(s) for s in sequences})
    for s in chosen:
        if not root.has_labels(s):
            raise DftInputError(root.label_path(s), "ground-truth label file missing")
    return chosen


def evaluate(
    gt_root: Path,
    trackers_dir: Path,
    sequences: list[str] | None = None,
    sim: str = "2d",
    classes: tuple[str, ...] = ("car", "pedestrian"),
    trackers: list[str] | None = None,
    *,
    metrics: tuple[str, ...] = DEFAULT_METRICS,
    config: EvalConfig | None = None,
    progress: bool = False,
) -> EvalResult:
    """Score every tracker in ``trackers_dir`` (TrackEval layout ``<tracker>/data/SSSS.txt``) on the
    sequences of the KITTI tracking root ``gt_root``. ``config`` (if given) replaces sim / classes /
    metrics. A missing tracker file counts as an empty result, with a warning; bad input raises
    :class:`DftInputError` naming the file and line."""
    cfg = config or EvalConfig(sim=sim, classes=tuple(classes), metrics=tuple(metrics))
    root = TrackingRoot(gt_root)
    seqs = choose_sequences(root, sequences)
    names = list_trackers(Path(trackers_dir), trackers)
    lengths = sequence_lengths(root, seqs)
    need_calib = cfg.sim != "2d" or "samota" in cfg.metrics
    gt_rows = {s: read_tracking_file(root.label_path(s), lengths[s]) for s in seqs}
    calibs = {s: root.calib(s) for s in seqs} if need_calib else {}
    metric_objs = _metric_objects(cfg)
    warnings: list[str] = []

    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]] = {}
    with _progress(progress) as bar:
        advance = _ticker(bar, "evaluating", len(names) * len(seqs))
        for name in names:
            per_cls: dict[str, dict[str, dict[str, dict[str, Any]]]] = {c: {} for c in cfg.classes}
            scored: dict[str, ScoredSequence] = {}
            for s in seqs:
                trk_path = Path(trackers_dir) / name / "data" / f"{s}.txt"
                trk = _tracker_rows(trk_path, lengths[s], warnings, name)
                scored[s] = scored_sequence(s, lengths[s], cfg.sim, gt_rows[s], trk, calibs.get(s))
                datas = preprocess_sequence(scored[s], [CLASS_RULES[c] for c in cfg.classes], cfg)
                for c, data in zip(cfg.classes, datas, strict=True):
                    per_cls[c][s] = {m: _eval_sequence(obj, data) for m, obj in metric_objs.items()}
                advance()
            for c in cfg.classes:
                by_seq = per_cls[c]
                per_cls[c][COMBINED] = {
                    m: obj.combine_sequences({s: by_seq[s][m] for s in seqs})
                    for m, obj in metric_objs.items()
                }
                if "samota" in cfg.metrics:
                    on_point = _ticker(bar, f"sAMOTA {name} {c}", cfg.samota_points)
                    sam = samota_scores(
                        {s: _as_3d(scored[s], calibs[s]) for s in seqs}, CLASS_RULES[c], cfg, on_point
                    )
                    for key, value in sam.items():
                        per_cls[c][key]["sAMOTA"] = value
            details[name] = per_cls

    return _result(cfg, seqs, names, details, warnings)


def _as_3d(scored: ScoredSequence, calib: Calib) -> ScoredSequence:
    """The sequence with 3D IoU similarity (what sAMOTA is defined on)."""
    if scored.sim == "3d":
        return scored
    return scored_sequence(scored.seq, scored.num_frames, "3d", scored.gt, scored.trk, calib)


def _tracker_rows(path: Path, num_frames: int, warnings: list[str], name: str) -> TrackRows:
    if path.is_file():
        return read_tracking_file(path, num_frames)
    warnings.append(f"tracker {name}: no {path.name} in {path.parent}; counted as an empty result")
    return empty_rows(path)


def _result(
    cfg: EvalConfig,
    seqs: list[str],
    names: list[str],
    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]],
    warnings: list[str],
) -> EvalResult:
    summary: dict[str, dict[str, dict[str, float]]] = {}
    per_sequence: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    curves: dict[str, dict[str, dict[str, list[float]]]] = {}
    for name in names:
        summary[name], per_sequence[name], curves[name] = {}, {}, {}
        for c in cfg.classes:
            d = details[name][c]
            summary[name][c] = summarise(d[COMBINED])
            per_sequence[name][c] = {s: summarise(d[s]) | _counts(d[s]) for s in seqs}
            if "HOTA" in d[COMBINED]:
                hota = d[COMBINED]["HOTA"]
                curves[name][c] = {"alpha": [float(a) for a in trackeval.metrics.HOTA().array_labels]}
                curves[name][c].update({f: [float(v) for v in hota[f]] for f in CURVE_FIELDS})
    return EvalResult(cfg, tuple(seqs), tuple(names), summary, per_sequence, curves, details, tuple(warnings))


def _counts(res: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Boxes scored after preprocessing, from whichever metric ran."""
    if "CLEAR" in res:
        c = res["CLEAR"]
        return {"GT_Dets": int(c["CLR_TP"] + c["CLR_FN"]), "Dets": int(c["CLR_TP"] + c["CLR_FP"])}
    if "HOTA" in res:
        h = res["HOTA"]
        tp = h["HOTA_TP"][0]
        return {"GT_Dets": int(tp + h["HOTA_FN"][0]), "Dets": int(tp + h["HOTA_FP"][0])}
    if "Identity" in res:
        i = res["Identity"]
        return {"GT_Dets": int(i["IDTP"] + i["IDFN"]), "Dets": int(i["IDTP"] + i["IDFP"])}
    return {}


@contextlib.contextmanager
def _progress(show: bool) -> Iterator[Progress | None]:
    """A transient rich progress display when ``show``, else None."""
    if not show:
        yield None
        return
    with Progress(transient=True) as bar:
        yield bar


def _ticker(bar: Progress | None, label: str, total: int) -> Callable[[], None]:
    """A new task on ``bar`` and the function that advances it (a no-op without a bar)."""
    if bar is None:
        return lambda: None
    task = bar.add_task(label, total=total)
    return lambda: bar.advance(task)
