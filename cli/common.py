"""Shared CLI plumbing: turning bad input into one clear line and a non-zero exit."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console

from dft_data.errors import DftInputError

console = Console()
err_console = Console(stderr=True)


@contextlib.contextmanager
def input_errors() -> Iterator[None]:
    """Report a :class:`DftInputError` as ``error: path:line: message`` and exit with status 2."""
    try:
        yield
    except DftInputError as e:
        err_console.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
        raise typer.Exit(code=2) from None
