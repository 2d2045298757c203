"""The `dft` command line: each command module registers its commands on this app."""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import Annotated

import typer

from dft_data.memory import retain_freed_memory

app = typer.Typer(
    name="dft",
    help="DetFlowTrack toolkit: scene-flow labels, augmentation, hard sets and tracking evaluation on KITTI.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain click help: rendering it through rich costs a tenth of a second at every --help.
    rich_markup_mode=None,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"dft {metadata.version('detflowtrack')}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[bool, typer.Option(
        "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
    )] = False,
) -> None:
    # the batch commands allocate scan-sized arrays per unit: keep freed memory instead of faulting in
    # fresh pages each time (dft_data/memory.py)
    retain_freed_memory()

# Command modules, each with `register(app)`; each imports its machinery inside its commands, so that
# `dft --help` starts fast (tests/test_cli_startup.py).
_COMMAND_MODULES = (
    "dft_cli.synth_cmd",
    "dft_cli.info_cmd",
    "dft_cli.flow_cmd",
    "dft_cli.hardset_cmd",
    "dft_cli.gtdb_cmd",
    "dft_cli.augment_cmd",
    "dft_cli.eval_cmd",
    "dft_cli.track_cmd",
    "dft_cli.simdets_cmd",
    "dft_cli.bench_cmd",
    "dft_cli.model_cmd",
    "dft_cli.viz_cmd",
    "dft_cli.export_cmd",
)

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)
