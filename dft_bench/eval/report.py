"""Report files of an :class:`EvalResult`: the SPEC JSON, CSV tables, PNG plots over alpha and a markdown
report, each written atomically (``dft_data.atomic``); the terminal table is in ``cli/eval_tables.py``."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from dft_bench.eval.runner import EvalResult
from dft_bench.eval.samota_report import curve_figure as samota_curve_figure
from dft_bench.eval.samota_report import has_curves, printouts, samota_markdown
from dft_data.atomic import write_json, write_text
from dft_data.plotting import SERIES, line_handle, new_figure, save_figure, style

PLOT_FIELDS = ("HOTA", "DetA", "AssA")
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
#: Summary fields in the JSON and CSV but not in the terminal and markdown tables (TrackEval's counts).
TABLE_HIDDEN = frozenset(
    {"TP", "FN", "FP", "IDR", "IDP", "IDTP", "IDFN", "IDFP", "Dets", "GT_Dets", "IDs", "GT_IDs"}
)


def metric_columns(result: EvalResult, table: bool = False) -> list[str]:
    """The summary fields present, in SPEC order (scalars only: not the nested ``samota`` entry); with
    ``table`` without the counts of :data:`TABLE_HIDDEN`."""
    first = next((c for t in result.summary.values() for c in t.values()), {})
    return [k for k, v in first.items() if not isinstance(v, dict) and not (table and k in TABLE_HIDDEN)]


def empty_classes(result: EvalResult) -> list[str]:
    """Classes with no ground truth and no tracker box (after preprocessing) for every tracker."""
    summary = result.summary
    return [c for c in result.config.classes
            if all(summary[t][c]["GT_Dets"] == 0 == summary[t][c]["Dets"] for t in result.trackers)]


def format_value(value: float) -> str:
    """A table cell: integers as they are, other values with three decimals."""
    return str(value) if isinstance(value, int) else f"{value:.3f}"


def write_summary_json(result: EvalResult, path: str | Path) -> None:
    """``{tracker: {class: {metric: value}}}`` (SPEC ``dft eval --json``)."""
    write_json(path, result.summary)


def per_class_frame(result: EvalResult) -> pd.DataFrame:
    rows = [{"tracker": t, "class": c, **{k: v for k, v in f.items() if not isinstance(v, dict)}}
            for t, cl in result.summary.items() for c, f in cl.items()]
    return pd.DataFrame(rows)


def per_sequence_frame(result: EvalResult) -> pd.DataFrame:
    rows = [
        {"tracker": t, "class": c, "sequence": s, **f}
        for t, cl in result.per_sequence.items()
        for c, seqs in cl.items()
        for s, f in seqs.items()
    ]
    return pd.DataFrame(rows)


def curve_figure(result: EvalResult, cls: str) -> Figure:
    """HOTA, DetA and AssA (percent) of one class against the localisation threshold alpha: a panel each,
    a line per tracker, one legend below (each tracker with its three means over alpha)."""
    with style():
        fig = new_figure(11.0, 3.9)
        axes = fig.subplots(1, len(PLOT_FIELDS), sharey=True)
        handles = []
        for i, (tracker, classes) in enumerate(result.curves.items()):
            curve = classes[cls]
            colour, marker = SERIES[i % len(SERIES)], MARKERS[i % len(MARKERS)]
            for ax, field in zip(axes, PLOT_FIELDS, strict=True):
                ax.plot(curve["alpha"], [100.0 * v for v in curve[field]], color=colour, marker=marker,
                        markersize=3.5, linewidth=1.2)
            means = " ".join(f"{f} {100.0 * sum(curve[f]) / len(curve[f]):.2f}" for f in PLOT_FIELDS)
            handles.append(line_handle(colour, "-", marker, f"{tracker}: {means}", markersize=4.0))
        for ax, field in zip(axes, PLOT_FIELDS, strict=True):
            ax.set_title(f"{field} - {cls}")
            ax.set_xlabel("alpha (localisation threshold)")
            ax.set_xlim(0.0, 1.0)
            ax.set_ylim(0.0, 102.0)  # a line at 100 stays visible
            ax.grid(True, alpha=0.3)
        axes[0].set_ylabel(f"score (%), sim {result.config.sim}")
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 2), frameon=False)
    return fig


def markdown_report(
    result: EvalResult, plots: dict[str, str], samota_plots: dict[str, str] | None = None
) -> str:
    """The report: settings, the summary table, warnings and the plots."""
    cfg = result.config
    cols = metric_columns(result, table=True)
    lines = [
        f"# Tracking evaluation (sim {cfg.sim})",
        "",
        f"- sequences ({len(result.sequences)}): {' '.join(result.sequences)}",
        *([f"- {result.scope}"] if result.scope else []),
        f"- classes: {', '.join(cfg.classes)}; metrics: {', '.join(cfg.metrics)}",
        f"- distractor match threshold {cfg.distractor_threshold}, CLEAR / Identity threshold {cfg.clear_iou}"
        + (f", sAMOTA ({cfg.samota_protocol} protocol) {cfg.samota_sim} overlap >= {cfg.samota_threshold} "
           f"over {cfg.samota_points} recall points" if "samota" in cfg.metrics else ""),
        "",
        "| tracker | class | " + " | ".join(cols) + " |",
        "|---|---|" + "---:|" * len(cols),
    ]
    for tracker, classes in result.summary.items():
        for cls, fields in classes.items():
            lines.append(f"| {tracker} | {cls} | " + " | ".join(format_value(fields[c]) for c in cols) + " |")
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in result.warnings]
    if plots or empty_classes(result):
        lines += ["", "## HOTA, DetA and AssA against alpha", ""]
        lines += [f"![{cls}]({name})" for cls, name in plots.items()]
        lines += [f"- {c}: no ground truth and no tracker boxes, not plotted" for c in empty_classes(result)]
    if samota_plots:
        lines += ["", "## sAMOTA recall curves", "", "Tables: [samota.md](samota.md).", ""]
        lines += [f"![{cls}]({name})" for cls, name in samota_plots.items()]
    return "\n".join(lines) + "\n"


def write_reports(result: EvalResult, out_dir: str | Path) -> list[Path]:
    """``per_class.csv``, ``per_sequence.csv``, ``curves_<class>.png`` / ``.pdf`` (with HOTA, 200 dpi; not
    for a class without ground truth and tracker boxes), ``samota.md``,
    ``samota_<class>.png`` / ``.pdf`` and ``samota_<tracker>_ab3dmot.txt`` (with sAMOTA; the text file with
    the ab3dmot protocol: what AB3DMOT's script prints) and ``report.md`` under ``out_dir``; returns the
    paths written."""
    out = Path(out_dir)
    written = [out / "per_class.csv", out / "per_sequence.csv"]
    write_text(written[0], per_class_frame(result).to_csv(index=False, float_format="%.6f"))
    write_text(written[1], per_sequence_frame(result).to_csv(index=False, float_format="%.6f"))
    plots: dict[str, str] = {}
    if "hota" in result.config.metrics:
        for cls in result.config.classes:
            if cls not in empty_classes(result):
                written += save_figure(curve_figure(result, cls), out / f"curves_{cls}")
                plots[cls] = f"curves_{cls}.png"
    samota_plots: dict[str, str] = {}
    if "samota" in result.config.metrics:
        write_text(out / "samota.md", samota_markdown(result))
        written.append(out / "samota.md")
        for cls in result.config.classes:
            if has_curves(result, cls):
                written += save_figure(samota_curve_figure(result, cls), out / f"samota_{cls}")
                samota_plots[cls] = f"samota_{cls}.png"
        for tracker, text in printouts(result).items():
            write_text(out / f"samota_{tracker}_ab3dmot.txt", text)
            written.append(out / f"samota_{tracker}_ab3dmot.txt")
    write_text(out / "report.md", markdown_report(result, plots, samota_plots))
    written.append(out / "report.md")
    return written
