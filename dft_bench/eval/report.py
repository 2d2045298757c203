"""Reports of an :class:`EvalResult`: a rich table, the SPEC JSON, CSV tables, PNG plots over alpha and a
markdown report. Every file is written atomically (``dft_data.atomic``)."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from rich.console import Console
from rich.measure import Measurement
from rich.table import Table

from dft_bench.eval.runner import EvalResult
from dft_data.atomic import write_bytes, write_json, write_text

PLOT_FIELDS = ("HOTA", "DetA", "AssA")


def metric_columns(result: EvalResult) -> list[str]:
    """The summary fields present, in SPEC order."""
    first = next((c for t in result.summary.values() for c in t.values()), {})
    return list(first)


def _fmt(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:.3f}"


def summary_table(result: EvalResult) -> Table:
    """Trackers x classes (rows) x metrics (columns)."""
    cols = metric_columns(result)
    table = Table(title=f"dft eval --sim {result.config.sim} ({len(result.sequences)} sequences)")
    table.add_column("tracker", style="bold")
    table.add_column("class")
    for c in cols:
        table.add_column(c, justify="right")
    for tracker, classes in result.summary.items():
        for cls, fields in classes.items():
            table.add_row(tracker, cls, *(_fmt(fields[c]) for c in cols))
    return table


def print_warnings(result: EvalResult, console: Console) -> None:
    """One line per warning (missing tracker files)."""
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)


def print_summary(result: EvalResult, console: Console | None = None) -> None:
    """The summary table on ``console`` (stdout by default)."""
    console = console or Console()
    table = summary_table(result)
    width = Measurement.get(console, console.options.update(width=10_000), table).maximum
    if width > console.width:  # a console too narrow for the table gets it unwrapped rather than cut
        console = Console(file=console.file, width=width, force_terminal=console.is_terminal)
    console.print(table)


def write_summary_json(result: EvalResult, path: str | Path) -> None:
    """``{tracker: {class: {metric: value}}}`` (SPEC ``dft eval --json``)."""
    write_json(path, result.summary)


def per_class_frame(result: EvalResult) -> pd.DataFrame:
    rows = [{"tracker": t, "class": c, **f} for t, cl in result.summary.items() for c, f in cl.items()]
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
    """HOTA, DetA and AssA (percent) against the localisation threshold alpha, a line per tracker."""
    fig = Figure(figsize=(12, 3.8), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(PLOT_FIELDS), sharey=True)
    for ax, field in zip(axes, PLOT_FIELDS, strict=True):
        for tracker, classes in result.curves.items():
            curve = classes[cls]
            mean = 100.0 * sum(curve[field]) / len(curve[field])
            label = f"{tracker} ({mean:.2f})"
            ax.plot(curve["alpha"], [100.0 * v for v in curve[field]], marker=".", label=label)
        ax.set_title(f"{field} - {cls}")
        ax.set_xlabel("alpha (localisation threshold)")
        ax.set_xlim(0.0, 1.0)
        ax.set_ylim(0.0, 100.0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower left", fontsize="small")
    axes[0].set_ylabel(f"score (%), sim {result.config.sim}")
    fig.tight_layout()
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def markdown_report(result: EvalResult, plots: dict[str, str]) -> str:
    """The report: settings, the summary table, warnings and the plots."""
    cfg = result.config
    cols = metric_columns(result)
    lines = [
        f"# Tracking evaluation (sim {cfg.sim})",
        "",
        f"- sequences ({len(result.sequences)}): {' '.join(result.sequences)}",
        f"- classes: {', '.join(cfg.classes)}; metrics: {', '.join(cfg.metrics)}",
        f"- distractor match threshold {cfg.distractor_threshold}, CLEAR / Identity threshold {cfg.clear_iou}"
        + (f", sAMOTA 3D IoU {cfg.samota_iou} over {cfg.samota_points} recall points"
           if "samota" in cfg.metrics else ""),
        "",
        "| tracker | class | " + " | ".join(cols) + " |",
        "|---|---|" + "---:|" * len(cols),
    ]
    for tracker, classes in result.summary.items():
        for cls, fields in classes.items():
            lines.append(f"| {tracker} | {cls} | " + " | ".join(_fmt(fields[c]) for c in cols) + " |")
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in result.warnings]
    if plots:
        lines += ["", "## HOTA, DetA and AssA against alpha", ""]
        lines += [f"![{cls}]({name})" for cls, name in plots.items()]
    return "\n".join(lines) + "\n"


def write_reports(result: EvalResult, out_dir: str | Path) -> list[Path]:
    """``per_class.csv``, ``per_sequence.csv``, ``curves_<class>.png`` (with HOTA) and ``report.md``
    under ``out_dir``; returns the paths written."""
    out = Path(out_dir)
    written = [out / "per_class.csv", out / "per_sequence.csv"]
    write_text(written[0], per_class_frame(result).to_csv(index=False, float_format="%.6f"))
    write_text(written[1], per_sequence_frame(result).to_csv(index=False, float_format="%.6f"))
    plots: dict[str, str] = {}
    if "hota" in result.config.metrics:
        for cls in result.config.classes:
            name = f"curves_{cls}.png"
            write_bytes(out / name, _png(curve_figure(result, cls)))
            plots[cls] = name
            written.append(out / name)
    write_text(out / "report.md", markdown_report(result, plots))
    written.append(out / "report.md")
    return written
