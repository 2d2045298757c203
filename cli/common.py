"""Shared CLI plumbing: turning bad input into one clear line and a non-zero exit."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.measure import Measurement
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from dft_data.errors import DftInputError

#: Lines are not wrapped at the console's width (a pipe reads as 80 columns): a message stays one line.
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


def print_table(table: Table, out: Console | None = None) -> None:
    """``table`` on ``out`` (stdout by default) at its natural width: a console narrower than the table
    (a small terminal, or a pipe, which rich takes for 80 columns) gets it unwrapped rather than squeezed
    into cells one word wide."""
    out = out or console
    width = Measurement.get(out, out.options.update(width=10_000), table).maximum
    if width > out.width:
        out = Console(file=out.file, width=width, force_terminal=out.is_terminal)
    out.print(table, highlight=False)


def progress_bar(enabled: bool = True) -> Progress:
    """The commands' transient progress bar (description, bar, done / total, time left), shown only when
    ``enabled`` and stdout is a terminal."""
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=console, transient=True, disable=not (enabled and console.is_terminal),
    )


def _os_error_text(e: OSError) -> str:
    """``path: strerror`` of an OSError: the destination of a failed rename, else its file."""
    path = e.filename2 if e.filename2 is not None else e.filename
    why = e.strerror or str(e)
    return f"{path}: {why}" if path is not None else why


@contextlib.contextmanager
def input_errors() -> Iterator[None]:
    """Report a :class:`DftInputError` as ``error: path:line: message``, and an OSError (an unreadable
    input, a read-only or full disk, an output path under a file or naming a folder) as
    ``error: path: strerror``; both exit with status 2."""
    try:
        yield
    except DftInputError as e:
        _fail(str(e))
    except OSError as e:
        _fail(_os_error_text(e))


def _fail(text: str) -> NoReturn:
    err_console.print(f"[bold red]error:[/] {escape(text)}", highlight=False)
    raise typer.Exit(code=2) from None
