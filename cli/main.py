"""The `dft` command line: each command module registers its commands on this app."""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="dft",
    help="DetFlowTrack toolkit: scene-flow labels, augmentation, hard sets and tracking evaluation on KITTI.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Command modules, each with `register(app)`.
_COMMAND_MODULES = (
    "dft_cli.synth_cmd",
    "dft_cli.info_cmd",
    "dft_cli.flow_cmd",
    "dft_cli.hardset_cmd",
    "dft_cli.gtdb_cmd",
    "dft_cli.eval_cmd",
    "dft_cli.track_cmd",
    "dft_cli.bench_cmd",
    "dft_cli.model_cmd",
)

for _name in _COMMAND_MODULES:
    try:
        _module = importlib.import_module(_name)
    except ModuleNotFoundError as _e:  # a command module not yet written during development
        if _e.name != _name:
            raise
        continue
    _module.register(app)
