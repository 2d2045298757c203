"""sAMOTA reports of an :class:`EvalResult`: the markdown tables (averages, best single threshold, the CLEAR
table at each recall point, figures as AB3DMOT's script prints them), its recall curves (sMOTA, MOTA,
MOTP, precision, F1, FP, FN against recall) as PNG and PDF, one figure per class, a line per tracker, and
(``ab3dmot`` protocol) the script's own printout per tracker."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dft_bench.eval.ab3dmot_printout import script_printout
from dft_bench.eval.ab3dmot_protocol import ClearResult, SamotaResult
from dft_bench.eval.runner import COMBINED, EvalResult

#: The recall-point table's columns, as the script prints them: (header, field).
POINT_COLUMNS = (
    ("threshold", "threshold"), ("recall point", "recall_point"), ("sMOTA", "sMOTA"), ("MOTA", "MOTA"),
    ("MOTP", "MOTP"), ("MT", "MT"), ("ML", "ML"), ("IDS", "IDS"), ("FRAG", "FRAG"), ("F1", "F1"),
    ("Prec", "precision"), ("Recall", "recall"), ("FAR", "FAR"), ("TP", "TP"), ("FP", "FP"), ("FN", "FN"),
)
#: The best single threshold's rows: (label, field).
BEST_ROWS = (
    ("threshold", "threshold"), ("MOTA", "MOTA"), ("MOTP", "MOTP"), ("MOTAL", "MOTAL"), ("MODA", "MODA"),
    ("MODP", "MODP"), ("recall", "recall"), ("precision", "precision"), ("F1", "F1"),
    ("false alarm rate", "FAR"), ("mostly tracked", "MT"), ("partly tracked", "PT"), ("mostly lost", "ML"),
    ("true positives", "TP"), ("ignored true positives", "ignored_TP"), ("false positives", "FP"),
    ("false negatives", "FN"), ("ignored false negatives", "ignored_FN"), ("ID switches", "IDS"),
    ("fragmentations", "FRAG"), ("ground-truth objects (total)", "gt_objects"),
    ("ignored ground-truth objects", "ignored_gt_objects"), ("ground-truth trajectories", "gt_trajectories"),
    ("tracker objects (total)", "tracker_objects"), ("ignored tracker objects", "ignored_tracker_objects"),
    ("tracker trajectories", "tracker_trajectories"),
)
#: The curves: (field, y label, bounded to [0, 1]).
CURVES = (
    ("sMOTA", "sMOTA", True), ("MOTA", "MOTA", True), ("MOTP", "MOTP", True),
    ("precision", "Precision", True), ("F1", "F1", True), ("FP", "False positives", False),
    ("FN", "False negatives", False),
)


def samota_results(result: EvalResult, cls: str) -> dict[str, SamotaResult]:
    """``{tracker: SamotaResult}`` of one class (trackers with sAMOTA only)."""
    out = {}
    for tracker in result.trackers:
        sam = result.details[tracker][cls][COMBINED].get("sAMOTA")
        if sam is not None:
            out[tracker] = sam
    return out


def _cell(value: float | int | None, field: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:f}" if field in ("threshold", "recall_point") else f"{value:.4f}"


def samota_markdown(result: EvalResult) -> str:
    """``samota.md``: per class the averages, the best single threshold and the recall-point tables."""
    cfg = result.config
    lines = [
        f"# sAMOTA ({cfg.samota_protocol} protocol, {cfg.samota_sim} overlap >= {cfg.samota_threshold}, "
        f"{cfg.samota_points} recall points)",
        "",
        f"- sequences ({len(result.sequences)}): {' '.join(result.sequences)}",
        "- fractions as AB3DMOT's script prints them (the eval JSON has them in percent); FAR: false"
        " positives per frame",
    ]
    for cls in cfg.classes:
        res = samota_results(result, cls)
        if not res:
            continue
        lines += ["", f"## {cls}", "", "| tracker | sAMOTA | AMOTA | AMOTP | recall points reached |",
                  "|---|---:|---:|---:|---:|"]
        lines += [f"| {t} | {r.sAMOTA:.4f} | {r.AMOTA:.4f} | {r.AMOTP:.4f} | {len(r.curve)} |"
                  for t, r in res.items()]
        lines += ["", "Best single threshold (highest MOTA over the recall points):", "",
                  "| | " + " | ".join(res) + " |", "|---|" + "---:|" * len(res)]
        for label, field in BEST_ROWS:
            cells = [_cell(getattr(r.best, field), field) if r.best else "-" for r in res.values()]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        for tracker, r in res.items():
            header = "| " + " | ".join(h for h, _ in POINT_COLUMNS) + " |"
            lines += ["", f"CLEAR at each recall point, {tracker}:", "", header,
                      "|" + "---:|" * len(POINT_COLUMNS)]
            lines += ["| " + " | ".join(_cell(getattr(p, f), f) for _, f in POINT_COLUMNS) + " |"
                      for p in r.curve]
    return "\n".join(lines) + "\n"


def _curve(points: tuple[ClearResult, ...], field: str) -> tuple[list[float], list[float]]:
    """The script's curve: value against the recall reached, then 0 from the largest recall on to 1."""
    recall = [p.recall for p in points]
    value = [float(getattr(p, field)) for p in points]
    extra = np.arange(recall[-1], 1.0, 0.01).tolist()
    return recall + extra, value + [0.0] * len(extra)


def curve_figure(result: EvalResult, cls: str) -> Figure:
    """The seven recall curves of one class, a line per tracker; the eighth panel holds the legend."""
    res = {t: r for t, r in samota_results(result, cls).items() if r.curve}
    fig = Figure(figsize=(16, 7.5), dpi=200)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 4).ravel()
    cfg = result.config
    for ax, (field, label, bounded) in zip(axes, CURVES, strict=False):
        top, bottom = 0.0, 0.0
        for tracker, r in res.items():
            x, y = _curve(r.curve, field)
            ax.plot(x, y, label=tracker, linewidth=1.6)
            top, bottom = max(top, max(y)), min(bottom, min(y))
            if field in ("MOTA", "F1"):
                best = int(np.argmax([getattr(p, field) for p in r.curve]))
                xb, yb = r.curve[best].recall, float(getattr(r.curve[best], field))
                ax.plot([xb], [yb], "o", color=ax.lines[-1].get_color(), markersize=6)
                ax.annotate(f"{100 * yb:.2f}", (xb, yb), textcoords="offset points", xytext=(-12, 6),
                            fontsize="small")
        ax.set_xlim(0.0, 1.0)
        # The script's ranges ([0, 1], or up to the largest count), widened to show negative MOTA and a
        # curve lying on 0.
        ax.set_ylim(min(-0.02, 1.05 * bottom), 1.02 if bounded else max(1.0, 1.05 * top))
        ax.set_xlabel("Recall")
        ax.set_ylabel(label)
        ax.set_title(f"{label} - {cls}")
        ax.grid(True, alpha=0.3)
    legend = axes[-1]
    legend.axis("off")
    handles = axes[0].get_lines()
    labels = [f"{t}: sAMOTA {100 * r.sAMOTA:.2f}, AMOTA {100 * r.AMOTA:.2f}, AMOTP {100 * r.AMOTP:.2f}"
              for t, r in res.items()]
    legend.legend(handles[: len(labels)], labels, loc="center", fontsize="medium", frameon=False,
                  title=f"{cfg.samota_protocol} protocol, {cfg.samota_sim} >= {cfg.samota_threshold}")
    fig.tight_layout()
    return fig


def printouts(result: EvalResult) -> dict[str, str]:
    """``{tracker: text}``: what AB3DMOT's script prints for each tracker (``ab3dmot`` protocol only)."""
    cfg = result.config
    if "samota" not in cfg.metrics or cfg.samota_protocol != "ab3dmot":
        return {}
    by_tracker: dict[str, dict[str, SamotaResult]] = {t: {} for t in result.trackers}
    for cls in cfg.classes:
        for tracker, res in samota_results(result, cls).items():
            by_tracker[tracker][cls] = res
    return {t: script_printout(r, cfg.samota_sim, len(result.sequences)) for t, r in by_tracker.items()}


def has_curves(result: EvalResult, cls: str) -> bool:
    """Whether any tracker reached a recall point for the class (else there is nothing to plot)."""
    return any(r.curve for r in samota_results(result, cls).values())
