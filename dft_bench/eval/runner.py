"""``evaluate()``: score trackers against a KITTI tracking ground truth with TrackEval's metrics.

The files are read here (:mod:`dft_bench.eval.data`), boxed and compared (:mod:`dft_bench.eval.kitti3d`),
preprocessed (:mod:`dft_bench.eval.preprocess`), and only then handed to ``trackeval.metrics.HOTA /
CLEAR / Count``'s ``eval_sequence`` and ``combine_sequences``, and to our
:class:`dft_bench.eval.identity.SparseIdentity` (TrackEval's Identity result in linear memory). Which
sequences are scored follows TrackEval (:func:`choose_sequences`), and result files are found in any layout
of :mod:`dft_bench.eval.layouts`. TrackEval's Evaluator and datasets are not used, which avoids their
pitfalls: no config dicts mutated or printed, nothing written into site-packages, no class-filter crash on
unknown types, no pickling, no plotting side effects.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np
import trackeval

from dft_bench.eval.ab3dmot_protocol import samota_json
from dft_bench.eval.bootstrap import frame_windows, window_data
from dft_bench.eval.config import CLASS_RULES, EvalConfig
from dft_bench.eval.data import TrackRows, empty_rows, read_tracking_file, sequence_lengths
from dft_bench.eval.identity import SparseIdentity
from dft_bench.eval.kitti3d import ScoredSequence, scored_sequence
from dft_bench.eval.layouts import resolve_tracker_files
from dft_bench.eval.preprocess import preprocess_sequence
from dft_bench.eval.samota import SAMOTA_FIELDS, samota_scores
from dft_data.errors import DftInputError
from dft_data.kitti.calib import Calib
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import normalise_sequence, read_seqmap, root_seqmaps

#: HOTA's summary fields (means over alpha, percent), then CLEAR's and Identity's.
HOTA_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
CLEAR_FIELDS = ("MOTA", "MOTP", "IDSW")
#: CLEAR's counts, ``{our name: TrackEval's field}``: trajectories mostly / partly tracked / mostly lost,
#: fragmentations, and CLR_TP / CLR_FN / CLR_FP.
CLEAR_COUNTS = MappingProxyType(
    {"MT": "MT", "PT": "PT", "ML": "ML", "Frag": "Frag", "TP": "CLR_TP", "FN": "CLR_FN", "FP": "CLR_FP"}
)
IDENTITY_FIELDS = ("IDF1", "IDR", "IDP")
IDENTITY_COUNTS = ("IDTP", "IDFN", "IDFP")
#: TrackEval's Count metric: tracker and ground-truth boxes and ids after preprocessing.
COUNT_FIELDS = ("Dets", "GT_Dets", "IDs", "GT_IDs")
#: The seqmap TrackEval's Kitti2DBox reads by default (SPLIT_TO_EVAL "training"), beside label_02.
DEFAULT_SEQMAP = "training"
#: The arrays over alpha kept for the plots.
CURVE_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
COMBINED = "COMBINED_SEQ"


class PhaseProgress(Protocol):
    """Progress of a run in phases, each with its own total: ``progress(phase, done, total)`` is called
    with ``done == 0`` when a phase starts and after each of its steps; phases are named by a short label
    (``"evaluating"``, then ``"sAMOTA <tracker> <class>"``) and a new label starts a new phase. A phase
    may stop short of its total (sAMOTA scores only the recall points the tracker reaches)."""

    def __call__(self, phase: str, done: int, total: int) -> None: ...


@dataclass(frozen=True)
class EvalResult:
    """The scores of every tracker and class.

    summary: ``{tracker: {class: {field: value}}}``, the SPEC JSON (scores in percent; IDSW, MT, PT, ML, Frag,
    TP, FN, FP, IDTP, IDFN, IDFP and the counts Dets, GT_Dets, IDs, GT_IDs as integers).
    per_sequence: ``{tracker: {class: {seq: {field: value}}}}`` with the same fields per sequence.
    curves: ``{tracker: {class: {"alpha": [...], "HOTA": [...], ...}}}``, fractions over alpha 0.05..0.95.
    details: ``{tracker: {class: {seq or "COMBINED_SEQ": {metric: TrackEval result dict}}}}``, TrackEval's
    own per-sequence and combined results (arrays over alpha for HOTA); with sAMOTA, the combined entry's
    ``"sAMOTA"`` is the class's :class:`dft_bench.eval.ab3dmot_protocol.SamotaResult`.
    scope: one line saying which sequences were scored and why (:func:`choose_sequences`).
    """

    config: EvalConfig
    sequences: tuple[str, ...]
    trackers: tuple[str, ...]
    summary: dict[str, dict[str, dict[str, float]]]
    per_sequence: dict[str, dict[str, dict[str, dict[str, float]]]]
    curves: dict[str, dict[str, dict[str, list[float]]]]
    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]]
    warnings: tuple[str, ...]
    scope: str = ""


def _metric_objects(cfg: EvalConfig) -> dict[str, Any]:
    out: dict[str, Any] = {"Count": trackeval.metrics.Count()}
    if "hota" in cfg.metrics:
        out["HOTA"] = trackeval.metrics.HOTA()
    if "clear" in cfg.metrics:
        out["CLEAR"] = trackeval.metrics.CLEAR({"THRESHOLD": cfg.clear_iou, "PRINT_CONFIG": False})
    if "identity" in cfg.metrics:
        out["Identity"] = SparseIdentity(cfg.clear_iou)
    return out


def _eval_sequence(metric: Any, data: dict[str, Any]) -> dict[str, Any]:
    """``metric.eval_sequence(data)`` without TrackEval's timing wrapper, which prints whenever any
    Evaluator in the process turned its global timing flag on."""
    method = type(metric).eval_sequence
    return getattr(method, "__wrapped__", method)(metric, data)


def summarise(res: dict[str, Any]) -> dict[str, Any]:
    """SPEC fields (percent) of one sequence's or the combined TrackEval results ``{metric: fields}``; with
    sAMOTA also its full ``samota`` entry (:func:`dft_bench.eval.ab3dmot_protocol.samota_json`)."""
    out: dict[str, Any] = {}
    if "HOTA" in res:
        out.update({f: 100.0 * float(np.mean(res["HOTA"][f])) for f in HOTA_FIELDS})
    if "CLEAR" in res:
        out["MOTA"] = 100.0 * float(res["CLEAR"]["MOTA"])
        out["MOTP"] = 100.0 * float(res["CLEAR"]["MOTP"])
        out["IDSW"] = int(res["CLEAR"]["IDSW"])
        out.update({k: int(res["CLEAR"][f]) for k, f in CLEAR_COUNTS.items()})
    if "Identity" in res:
        out.update({f: 100.0 * float(res["Identity"][f]) for f in IDENTITY_FIELDS})
        out.update({f: int(res["Identity"][f]) for f in IDENTITY_COUNTS})
    if "sAMOTA" in res:
        out.update({f: 100.0 * float(getattr(res["sAMOTA"], f)) for f in SAMOTA_FIELDS})
        out["samota"] = samota_json(res["sAMOTA"])
    return out


def list_trackers(trackers_dir: Path, trackers: list[str] | None) -> dict[str, Path]:
    """``{tracker: folder of its SSSS.txt files}`` for every tracker in ``trackers_dir`` (any layout of
    :func:`dft_bench.eval.layouts.resolve_tracker_files`, sorted by name), or for the given ones."""
    found = resolve_tracker_files(trackers_dir)
    if trackers is None:
        return found
    missing = [t for t in trackers if t not in found]
    if missing:
        known = ", ".join(found)
        raise DftInputError(trackers_dir, f"no such tracker: {', '.join(missing)} (found: {known})")
    return {t: found[t] for t in trackers}


def sequence_text(seqs: list[str]) -> str:
    """Sorted sequence names with runs of three or more shortened: ``0000-0015 0018 0020``."""
    ints = sorted(int(s) for s in seqs)
    parts: list[str] = []
    i = 0
    while i < len(ints):
        j = i
        while j + 1 < len(ints) and ints[j + 1] == ints[j] + 1:
            j += 1
        run = [f"{v:04d}" for v in ints[i:j + 1]]
        parts += [f"{run[0]}-{run[-1]}"] if len(run) >= 3 else run
        i = j + 1
    return " ".join(parts)


def _count(items: list[str], noun: str) -> str:
    """``"1 sequence"``, ``"5 sequences"``."""
    return f"{len(items)} {noun}{'' if len(items) == 1 else 's'}"


def choose_sequences(
    root: TrackingRoot, sequences: list[str] | None, folders: Mapping[str, Path]
) -> tuple[list[str], str]:
    """The sequences to score, sorted, and one line saying why. TrackEval's scope: the given ``sequences``
    (from ``--seqs`` / ``--seqmap`` / ``--split``); else the root's ``evaluate_tracking.seqmap.training``
    (what TrackEval's Kitti2DBox reads by default); else, without that seqmap, the labelled sequences
    with a result file in one of the trackers' ``folders``. Each needs a label file."""
    seqmaps = root_seqmaps(root)
    if sequences is not None:
        chosen = sorted({normalise_sequence(s) for s in sequences})
        line = f"scoring {_count(chosen, 'sequence')}: {sequence_text(chosen)}"
    elif DEFAULT_SEQMAP in seqmaps:
        chosen = sorted(read_seqmap(seqmaps[DEFAULT_SEQMAP]))
        line = f"scoring the {_count(chosen, 'sequence')} of {seqmaps[DEFAULT_SEQMAP]} (TrackEval's default)"
    else:
        labelled = [s for s in root.sequences() if root.has_labels(s)]
        if not labelled:
            raise DftInputError(root.path, "no label_02 files in the ground-truth root")
        chosen = [s for s in labelled if any((f / f"{s}.txt").is_file() for f in folders.values())]
        if not chosen:
            where = ", ".join(str(f) for f in folders.values())
            raise DftInputError(root.path, f"no result file SSSS.txt of a labelled sequence in {where}")
        why = (f"no seqmap in {root.path}" if not seqmaps else
               f"no evaluate_tracking.seqmap.{DEFAULT_SEQMAP} in {root.path}, only {', '.join(seqmaps)}")
        line = f"scoring {_count(chosen, 'sequence')} with result files: {sequence_text(chosen)} ({why})"
    for s in chosen:
        if not root.has_labels(s):
            raise DftInputError(root.label_path(s), "ground-truth label file missing")
    return chosen, line


def missing_results(
    root: TrackingRoot,
    trackers_dir: Path,
    folders: Mapping[str, Path],
    seqs: list[str],
    allow: bool,
    scope: str,
) -> list[str]:
    """Warnings for the scored sequences without a result file: none when every tracker has every file;
    one line when ``allow`` (they count as empty results); else :class:`DftInputError` naming them all,
    the ``scope`` line and the root's seqmaps whose sequences all have results."""
    missing = {n: [s for s in seqs if not (f / f"{s}.txt").is_file()] for n, f in folders.items()}
    missing = {n: m for n, m in missing.items() if m}
    if not missing:
        return []
    files = _count([s for m in missing.values() for s in m], "result file")
    listing = "; ".join(f"{folders[n]}: {' '.join(f'{s}.txt' for s in m)}" for n, m in missing.items())
    if allow:
        return [f"{files} missing, counted as empty results: {listing}"]
    covered = [name for name, path in root_seqmaps(root).items() if _all_present(path, folders)]
    hint = f"; seqmaps of the root with every result present: {', '.join(covered)}" if covered else ""
    raise DftInputError(
        trackers_dir,
        f"{files} missing ({scope}): {listing} (--allow-missing counts them as empty; "
        f"--split / --seqs / --seqmap choose the sequences{hint})",
    )


def _all_present(seqmap: Path, folders: Mapping[str, Path]) -> bool:
    """True when every tracker folder has a result file for every sequence of the seqmap (False for a
    seqmap that does not parse: it is only a hint)."""
    try:
        seqs = read_seqmap(seqmap)
    except DftInputError:
        return False
    return all((f / f"{s}.txt").is_file() for f in folders.values() for s in seqs)


def evaluate(
    gt_root: TrackingRoot | Path,
    trackers_dir: Path,
    sequences: list[str] | None = None,
    config: EvalConfig = EvalConfig(),
    trackers: list[str] | None = None,
    *,
    progress: PhaseProgress | None = None,
    allow_missing: bool = False,
) -> EvalResult:
    """Score every tracker in ``trackers_dir`` (any layout of :mod:`dft_bench.eval.layouts`) on the
    sequences of the KITTI tracking root ``gt_root`` (a :class:`TrackingRoot`, or its path: then
    its training subset) that :func:`choose_sequences` picks, with the similarity, classes, metrics and
    preprocessing rules of ``config``. A scored sequence without a result file is an input error
    unless ``allow_missing`` (then an empty result, with one warning); bad input raises
    :class:`DftInputError` naming the file and line. ``progress`` (a :class:`PhaseProgress`) hears of
    every scored sequence and sAMOTA point."""
    need_calib = config.sim != "2d" or ("samota" in config.metrics and config.samota_protocol == "dft")
    inp = _read_inputs(gt_root, trackers_dir, sequences, trackers, allow_missing, need_calib)
    names, seqs, calibs = list(inp.folders), inp.seqs, inp.calibs
    metric_objs = _metric_objects(config)

    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]] = {}
    advance = _ticker(progress, "evaluating", len(names) * len(seqs))
    for name in names:
        per_cls: dict[str, dict[str, dict[str, dict[str, Any]]]] = {c: {} for c in config.classes}
        scored: dict[str, ScoredSequence] = {}
        for s in seqs:
            scored[s] = inp.scored(name, s, config.sim)
            datas = preprocess_sequence(scored[s], [CLASS_RULES[c] for c in config.classes], config)
            for c, data in zip(config.classes, datas, strict=True):
                per_cls[c][s] = {m: _eval_sequence(obj, data) for m, obj in metric_objs.items()}
            advance()
        for c in config.classes:
            by_seq = per_cls[c]
            per_cls[c][COMBINED] = {
                m: obj.combine_sequences({s: by_seq[s][m] for s in seqs})
                for m, obj in metric_objs.items()
            }
            if "samota" in config.metrics:
                on_point = _ticker(progress, f"sAMOTA {name} {c}", config.samota_points)
                own = config.samota_protocol == "ab3dmot"  # its own overlaps from the rows
                sam_in = {s: scored[s] if own else _as_3d(scored[s], calibs[s]) for s in seqs}
                per_cls[c][COMBINED]["sAMOTA"] = samota_scores(sam_in, CLASS_RULES[c], config, on_point)
        details[name] = per_cls

    return _result(config, seqs, names, details, inp.warnings, inp.scope)


@dataclass(frozen=True)
class _Inputs:
    """What :func:`evaluate` and :func:`evaluate_units` read before scoring: the trackers' result folders,
    the sequences chosen (with the scope line and missing-file warnings), their lengths, ground truth and
    calibrations (empty unless needed)."""

    folders: dict[str, Path]
    seqs: list[str]
    scope: str
    warnings: list[str]
    lengths: dict[str, int]
    gt_rows: dict[str, TrackRows]
    calibs: dict[str, Calib]

    def scored(self, name: str, seq: str, sim: str) -> ScoredSequence:
        """Tracker ``name``'s result file of ``seq`` boxed and compared with the ground truth."""
        trk = _tracker_rows(self.folders[name] / f"{seq}.txt", self.lengths[seq])
        return scored_sequence(seq, self.lengths[seq], sim, self.gt_rows[seq], trk, self.calibs.get(seq))


def _read_inputs(
    gt_root: TrackingRoot | Path,
    trackers_dir: Path,
    sequences: list[str] | None,
    trackers: list[str] | None,
    allow_missing: bool,
    need_calib: bool,
) -> _Inputs:
    root = gt_root if isinstance(gt_root, TrackingRoot) else TrackingRoot(gt_root)
    folders = list_trackers(Path(trackers_dir), trackers)
    seqs, scope = choose_sequences(root, sequences, folders)
    warnings = missing_results(root, Path(trackers_dir), folders, seqs, allow_missing, scope)
    lengths = sequence_lengths(root, seqs)
    gt_rows = {s: read_tracking_file(root.label_path(s), lengths[s]) for s in seqs}
    calibs = {s: root.calib(s) for s in seqs} if need_calib else {}
    return _Inputs(folders, seqs, scope, warnings, lengths, gt_rows, calibs)


def _as_3d(scored: ScoredSequence, calib: Calib) -> ScoredSequence:
    """The sequence with 3D IoU similarity (what sAMOTA is defined on)."""
    if scored.sim == "3d":
        return scored
    return scored_sequence(scored.seq, scored.num_frames, "3d", scored.gt, scored.trk, calib)


def _tracker_rows(path: Path, num_frames: int) -> TrackRows:
    """A result file's rows; none for a missing file (allowed by :func:`missing_results`)."""
    return read_tracking_file(path, num_frames) if path.is_file() else empty_rows(path)


def _result(
    cfg: EvalConfig,
    seqs: list[str],
    names: list[str],
    details: dict[str, dict[str, dict[str, dict[str, dict[str, Any]]]]],
    warnings: list[str],
    scope: str,
) -> EvalResult:
    summary: dict[str, dict[str, dict[str, float]]] = {}
    per_sequence: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    curves: dict[str, dict[str, dict[str, list[float]]]] = {}
    for name in names:
        summary[name], per_sequence[name], curves[name] = {}, {}, {}
        for c in cfg.classes:
            d = details[name][c]
            summary[name][c] = summarise(d[COMBINED]) | _counts(d[COMBINED])
            per_sequence[name][c] = {s: summarise(d[s]) | _counts(d[s]) for s in seqs}
            if "HOTA" in d[COMBINED]:
                hota = d[COMBINED]["HOTA"]
                curves[name][c] = {"alpha": [float(a) for a in trackeval.metrics.HOTA().array_labels]}
                curves[name][c].update({f: [float(v) for v in hota[f]] for f in CURVE_FIELDS})
    return EvalResult(
        cfg, tuple(seqs), tuple(names), summary, per_sequence, curves, details, tuple(warnings), scope
    )


def _counts(res: dict[str, dict[str, Any]]) -> dict[str, int]:
    """TrackEval's Count fields: tracker and ground-truth boxes and ids after preprocessing."""
    return {f: int(res["Count"][f]) for f in COUNT_FIELDS}


def _ticker(progress: PhaseProgress | None, phase: str, total: int) -> Callable[[], None]:
    """Start ``phase`` on ``progress`` and return the function that counts one step of it (a no-op
    without ``progress``)."""
    if progress is None:
        return lambda: None
    progress(phase, 0, total)
    done = 0

    def step() -> None:
        nonlocal done
        done += 1
        progress(phase, done, total)

    return step


def evaluate_units(
    gt_root: TrackingRoot | Path,
    trackers_dir: Path,
    sequences: list[str],
    window: int,
    config: EvalConfig = EvalConfig(),
    trackers: list[str] | None = None,
    allow_missing: bool = False,
) -> tuple[list[str], dict[str, dict[str, list[dict[str, Any]]]]]:
    """TrackEval's HOTA results of frame windows, the bootstrap's units when sequences are few.

    Each sequence is preprocessed as :func:`evaluate` does with ``config`` (whose ``metrics`` are not
    used: HOTA only), then cut into windows of about ``window`` frames
    (:func:`dft_bench.eval.bootstrap.frame_windows`), each window scored as a sequence of its own.
    Returns the unit names (``SSSS[start:stop]``, sequence then window order) and
    ``{tracker: {class: [HOTA result dict per unit]}}`` in that order. Result files are found and checked
    as in :func:`evaluate`."""
    inp = _read_inputs(gt_root, trackers_dir, sequences, trackers, allow_missing, config.sim != "2d")
    seqs = inp.seqs
    hota = trackeval.metrics.HOTA()
    windows = {s: frame_windows(inp.lengths[s], window) for s in seqs}
    units = [f"{s}[{a}:{b}]" for s in seqs for a, b in windows[s]]
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for name in inp.folders:
        out[name] = {c: [] for c in config.classes}
        for s in seqs:
            rules = [CLASS_RULES[c] for c in config.classes]
            datas = preprocess_sequence(inp.scored(name, s, config.sim), rules, config)
            for c, data in zip(config.classes, datas, strict=True):
                out[name][c] += [_eval_sequence(hota, window_data(data, a, b)) for a, b in windows[s]]
    return units, out
