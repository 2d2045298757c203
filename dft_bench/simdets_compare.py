"""The realism report (``dft simdets compare``): simulated against real detections of the same frames.

Detection level, per class, both matched to the ground truth by the fit's rule
(:mod:`dft_bench.detections.matching`): recall by range bin, precision by score bin (the real detections'
score deciles, so both sides share the bins), miss-streak and false-positive-lifetime histograms, the
never-detected-track fraction, median BEV centre error, median yaw error (flips removed) and flip rate by
range. Tracking level: the ab3dmot tracker (no score threshold) on each, scored by TrackEval in 2D (HOTA,
DetA, AssA) for car and pedestrian, and the simulated-minus-real gaps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from dft_bench.detections.fit import FitConfig, bin_index, box_errors, link_false_positives
from dft_bench.detections.matching import FP, NEIGHBOUR, TP, SequenceMatch, match_sequence
from dft_bench.detections.sources import DETECTED_CLASSES
from dft_bench.eval import EvalConfig, evaluate
from dft_bench.trackers.runner import parse_tracker_key, run_tracker
from dft_data.atomic import atomic_path, write_json, write_text
from dft_data.kitti import TrackingRoot

#: Upper ends of the histogram bins of miss streaks and false-positive lifetimes (frames); the last is open.
LENGTH_BINS = (1, 2, 3, 5, 10, 20)
TRACKER = "ab3dmot"
EVAL_CLASSES = ("car", "pedestrian")
METRICS = ("HOTA", "DetA", "AssA")


def length_hist(lengths: Sequence[int]) -> list[int]:
    """Counts per bin of LENGTH_BINS (1, 2, 3, 4-5, 6-10, 11-20, > 20)."""
    idx = np.searchsorted(np.asarray(LENGTH_BINS), np.asarray(lengths, dtype=np.int64), side="left")
    return np.bincount(idx, minlength=len(LENGTH_BINS) + 1).astype(int).tolist()


def length_labels() -> list[str]:
    """Names of the LENGTH_BINS bins."""
    out, lo = [], 1
    for hi in LENGTH_BINS:
        out.append(str(hi) if hi == lo else f"{lo}-{hi}")
        lo = hi + 1
    return [*out, f">{LENGTH_BINS[-1]}"]


def miss_streaks(
    track: NDArray[np.int64], frame: NDArray[np.int64], detected: NDArray[np.bool_]
) -> list[int]:
    """Lengths of the runs of consecutive missed frames of tracks detected at least once (rows (N,))."""
    order = np.lexsort((frame, track))
    t, f, d = track[order], frame[order], detected[order]
    seen = set(t[d].tolist())
    out: list[int] = []
    run = 0
    for i in range(len(t)):
        new = i == 0 or t[i] != t[i - 1] or f[i] != f[i - 1] + 1
        if new and run:
            out.append(run)
            run = 0
        if not d[i] and int(t[i]) in seen:
            run += 1
        elif run:
            out.append(run)
            run = 0
    if run:
        out.append(run)
    return out


def _ratio(a: NDArray | float, b: NDArray | float) -> Any:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    r = np.where(b > 0, a / np.maximum(b, 1), np.nan)
    return [None if np.isnan(v) else round(float(v), 4) for v in np.atleast_1d(r)]


def class_stats(
    sms: list[SequenceMatch], cls: str, score_edges: Sequence[float], range_edges: Sequence[float]
) -> dict[str, Any]:
    """Detection statistics of one class over matched sequences (module docstring)."""
    nr, ns = len(range_edges), len(score_edges)
    gt_n, gt_hit = np.zeros(nr), np.zeros(nr)
    sc_n, sc_tp = np.zeros(ns), np.zeros(ns)
    streaks: list[int] = []
    lifetimes: list[int] = []
    errs, flips, ebins = [], [], []
    n_tracks = never = 0
    counts = {"detections": 0, "true_positives": 0, "false_positives": 0, "neighbour_detections": 0}
    for sm in sms:
        m = sm.classes[cls]
        r = bin_index(np.hypot(m.boxes[:, 0], m.boxes[:, 1]), range_edges)
        hit = m.gt_det >= 0
        gt_n += np.bincount(r, minlength=nr)
        gt_hit += np.bincount(r[hit], minlength=nr)
        scored = m.status != NEIGHBOUR
        sb = bin_index(m.dets["score"].to_numpy(np.float64)[scored], score_edges)
        sc_n += np.bincount(sb, minlength=ns)
        sc_tp += np.bincount(sb[m.status[scored] == TP], minlength=ns)
        tid, fr = m.gt["track_id"].to_numpy(np.int64), m.gt["frame"].to_numpy(np.int64)
        streaks += miss_streaks(tid, fr, hit)
        tracks = np.unique(tid)
        n_tracks += len(tracks)
        never += len(tracks) - len(np.unique(tid[hit]))
        lifetimes += [len(c) for c in link_false_positives(m)]
        e, fl = box_errors(m.boxes[hit], m.det_boxes[m.gt_det[hit]])
        errs.append(e)
        flips.append(fl)
        ebins.append(r[hit])
        counts["detections"] += len(m.dets)
        counts["true_positives"] += int((m.status == TP).sum())
        counts["false_positives"] += int((m.status == FP).sum())
        counts["neighbour_detections"] += int((m.status == NEIGHBOUR).sum())
    e = np.concatenate(errs).reshape(-1, 7) if errs else np.zeros((0, 7))
    fl = np.concatenate(flips) if flips else np.zeros(0, dtype=bool)
    eb = np.concatenate(ebins) if ebins else np.zeros(0, dtype=np.int64)
    centre = np.hypot(e[:, 0], e[:, 1])
    med = [
        [round(float(np.median(v[eb == b])), 4) if (eb == b).any() else None for b in range(nr)]
        for v in (centre, np.degrees(np.abs(e[:, 6])))
    ]
    return {
        "counts": counts,
        "gt_rows": int(gt_n.sum()),
        "recall": round(float(gt_hit.sum() / gt_n.sum()), 4) if gt_n.sum() else None,
        "recall_by_range": _ratio(gt_hit, gt_n),
        "gt_by_range": gt_n.astype(int).tolist(),
        "precision_by_score": _ratio(sc_tp, sc_n),
        "dets_by_score": sc_n.astype(int).tolist(),
        "miss_streaks": length_hist(streaks),
        "fp_lifetimes": length_hist(lifetimes),
        "never_detected_tracks": round(never / n_tracks, 4) if n_tracks else None,
        "tracks": n_tracks,
        "centre_error_m_by_range": med[0],
        "yaw_error_deg_by_range": med[1],
        "flip_rate": round(float(fl.mean()), 4) if len(fl) else None,
    }


def score_edges(sms: list[SequenceMatch], cls: str, n_bins: int = 10) -> list[float]:
    """Lower edges of the score bins: deciles of the class's detection scores (real detections)."""
    s = np.concatenate([sm.classes[cls].dets["score"].to_numpy(np.float64) for sm in sms])
    if len(s) == 0:
        return [0.0]
    return sorted({round(float(v), 4) for v in np.quantile(s, np.linspace(0, 1, n_bins + 1)[:-1])})


def tracking_scores(
    root: TrackingRoot, dets_dir: Path, out: Path, sequences: Sequence[str]
) -> dict[str, dict[str, float]]:
    """ab3dmot (no score threshold) on the detections, TrackEval 2D: {class: {HOTA, DetA, AssA}}."""
    run_tracker(root, dets_dir, out, parse_tracker_key(TRACKER), sequences)
    res = evaluate(root, out, list(sequences), config=EvalConfig(sim="2d", classes=EVAL_CLASSES),
                   trackers=[TRACKER])
    return {c: {k: round(float(res.summary[TRACKER][c][k]), 3) for k in METRICS} for c in EVAL_CLASSES}


def compare(
    root: TrackingRoot,
    real_dets: str | Path,
    sim_dets: str | Path,
    out: str | Path,
    sequences: Sequence[str],
    command: str = "",
    advance: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Write ``OUT/report.json``, ``report.md``, ``report.png`` (and ``.pdf``) and the tracker outputs
    ``OUT/trackers/{real,sim}``; return the report. ``advance(1)`` after each of the four steps."""
    out = Path(out)
    range_edges = FitConfig().range_edges
    real = [match_sequence(root, real_dets, s) for s in sequences]
    sim = [match_sequence(root, sim_dets, s) for s in sequences]
    if advance is not None:
        advance(1)
    detection: dict[str, Any] = {}
    for cls in DETECTED_CLASSES:
        edges = score_edges(real, cls)
        detection[cls] = {
            "score_edges": edges,
            "real": class_stats(real, cls, edges, range_edges),
            "sim": class_stats(sim, cls, edges, range_edges),
        }
    if advance is not None:
        advance(1)
    tracking = {"real": tracking_scores(root, Path(real_dets), out / "trackers" / "real", sequences)}
    if advance is not None:
        advance(1)
    tracking["sim"] = tracking_scores(root, Path(sim_dets), out / "trackers" / "sim", sequences)
    tracking["delta"] = {
        c: {k: round(tracking["sim"][c][k] - tracking["real"][c][k], 3) for k in METRICS}
        for c in EVAL_CLASSES
    }
    report = {
        "inputs": {
            "ground_truth": str(root.path),
            "real": str(real_dets),
            "sim": str(sim_dets),
            "sequences": list(sequences),
            "command": command,
        },
        "range_edges_m": list(range_edges),
        "length_bins": length_labels(),
        "tracker": TRACKER,
        "tracking": tracking,
        "detection": detection,
    }
    write_json(out / "report.json", report)
    write_text(out / "report.md", report_markdown(report))
    plot_report(report, out / "report.png")
    if advance is not None:
        advance(1)
    return report


def _fmt(v: Any) -> str:
    return "-" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v)


def report_markdown(report: dict[str, Any]) -> str:
    """The report as Markdown tables."""
    tr = report["tracking"]
    lines = [
        "# Simulated vs real detections",
        "",
        f"Sequences {', '.join(report['inputs']['sequences'])}; tracker {report['tracker']} (no score "
        "threshold), TrackEval 2D.",
        "",
        "| class | | HOTA | DetA | AssA |",
        "|---|---|---|---|---|",
    ]
    for c in EVAL_CLASSES:
        for side in ("real", "sim", "delta"):
            v = tr[side][c]
            lines.append(f"| {c} | {side} | " + " | ".join(f"{v[k]:.2f}" for k in METRICS) + " |")
    rb = [f"{e:g}-" for e in report["range_edges_m"]]
    for cls, d in report["detection"].items():
        lines += ["", f"## {cls}", "", "| statistic | real | sim |", "|---|---|---|"]
        for k in d["real"]["counts"]:
            lines.append(f"| {k} | {d['real']['counts'][k]} | {d['sim']['counts'][k]} |")
        for key in ("recall", "never_detected_tracks", "flip_rate"):
            lines.append(f"| {key} | {_fmt(d['real'][key])} | {_fmt(d['sim'][key])} |")
        for key, names in (
            ("recall_by_range", rb),
            ("centre_error_m_by_range", rb),
            ("yaw_error_deg_by_range", rb),
            ("miss_streaks", report["length_bins"]),
            ("fp_lifetimes", report["length_bins"]),
            ("precision_by_score", [f">={e:g}" for e in d["score_edges"]]),
        ):
            for name, a, b in zip(names, d["real"][key], d["sim"][key], strict=True):
                lines.append(f"| {key} {name} | {_fmt(a)} | {_fmt(b)} |")
    return "\n".join(lines) + "\n"


def plot_report(report: dict[str, Any], path: Path) -> None:
    """A 3 x 3 figure: tracking gaps, recall by range, precision by score, miss streaks, false-positive
    lifetimes and centre error by range (car and pedestrian); PNG at 200 dpi plus a PDF beside it."""
    fig = Figure(figsize=(13, 11))
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 3)
    tr = report["tracking"]
    ax = axes[0, 0]
    x = np.arange(len(EVAL_CLASSES) * len(METRICS))
    real = [tr["real"][c][k] for c in EVAL_CLASSES for k in METRICS]
    sim = [tr["sim"][c][k] for c in EVAL_CLASSES for k in METRICS]
    ax.bar(x - 0.2, real, 0.4, label="real")
    ax.bar(x + 0.2, sim, 0.4, label="simulated")
    ax.set_xticks(x, [f"{c[:3]} {k}" for c in EVAL_CLASSES for k in METRICS], rotation=45, fontsize=8)
    ax.set_ylabel("%")
    ax.set_title(f"{report['tracker']}, TrackEval 2D")
    ax.legend(fontsize=8)
    centres = np.asarray(report["range_edges_m"], dtype=float) + 5.0
    panels = [
        (axes[0, 1], "recall_by_range", "recall by range", centres, "BEV range (m)"),
        (axes[0, 2], "precision_by_score", "precision by score decile (real's)", None, "score decile"),
        (axes[1, 0], "miss_streaks", "miss streaks (count)", None, "length (frames)"),
        (axes[1, 1], "fp_lifetimes", "false-positive track lifetimes (count)", None, "lifetime (frames)"),
        (axes[1, 2], "centre_error_m_by_range", "median centre error (m)", centres, "BEV range (m)"),
        (axes[2, 0], "yaw_error_deg_by_range", "median yaw error (deg)", centres, "BEV range (m)"),
        (axes[2, 1], "dets_by_score", "detections by score decile", None, "score decile"),
        (axes[2, 2], "gt_by_range", "labelled rows by range", centres, "BEV range (m)"),
    ]
    colours = {"Car": "C0", "Pedestrian": "C3", "Cyclist": "C2"}
    for ax, key, title, xs, xlabel in panels:
        for cls, d in report["detection"].items():
            for side, style in (("real", "-o"), ("sim", "--x")):
                y = np.array([np.nan if v is None else v for v in d[side][key]], dtype=float)
                xx = xs if xs is not None else np.arange(len(y))
                ax.plot(xx[: len(y)], y, style, color=colours.get(cls, "k"), ms=4, label=f"{cls} {side}")
        if key in ("miss_streaks", "fp_lifetimes"):
            ax.set_xticks(np.arange(len(report["length_bins"])), report["length_bins"], fontsize=8)
            ax.set_yscale("symlog", linthresh=1.0)
            ax.set_ylim(bottom=0.0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel, fontsize=9)
    axes[0, 1].legend(fontsize=7, ncol=2)
    fig.suptitle("Simulated (dashed) vs real (solid) detections")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=200)
    with atomic_path(path.with_suffix(".pdf")) as tmp:
        fig.savefig(tmp, format="pdf")
