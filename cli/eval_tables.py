"""`dft eval`'s terminal output: the summary table and the warnings of an :class:`EvalResult`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from dft_cli.common import print_table
from rich.console import Console
from rich.table import Table

from dft_bench.eval.report import format_value, metric_columns

if TYPE_CHECKING:
    from dft_bench.eval.runner import EvalResult


def summary_table(result: EvalResult) -> Table:
    """Trackers x classes (rows) x metrics (columns; the counts are in the JSON and CSV only)."""
    cols = metric_columns(result, table=True)
    table = Table(title=f"dft eval --sim {result.config.sim} ({len(result.sequences)} sequences)")
    table.add_column("tracker", style="bold")
    table.add_column("class")
    for c in cols:
        table.add_column(c, justify="right")
    for tracker, classes in result.summary.items():
        for cls, fields in classes.items():
            table.add_row(tracker, cls, *(format_value(fields[c]) for c in cols))
    return table


def print_warnings(result: EvalResult, console: Console) -> None:
    """One line per warning (missing tracker files)."""
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)


def print_summary(result: EvalResult, console: Console | None = None) -> None:
    """The summary table on ``console`` (stdout by default)."""
    print_table(summary_table(result), console)
