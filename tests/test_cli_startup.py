"""`dft --help` stays light: no command module loads the heavy machinery (open3d, TrackEval, matplotlib,
numba, torch, scipy.signal, the synthetic world) until its command runs, and every command's help lists
its options."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

HEAVY = ("open3d", "trackeval", "matplotlib", "numba", "torch", "scipy.signal", "dft_data.synth")
COMMAND_MODULES = (
    "augment_cmd", "bench_cmd", "eval_cmd", "export_cmd", "flow_cmd", "gtdb_cmd", "hardset_cmd", "info_cmd",
    "model_cmd", "simdets_cmd", "synth_cmd", "track_cmd", "viz_cmd",
)


def _modules_after(module: str) -> set[str]:
    """The names in ``sys.modules`` of a fresh interpreter after ``import <module>``."""
    code = f"import sys, {module}; print('\\n'.join(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(done.stdout.split())


def _heavy(modules: set[str]) -> list[str]:
    return sorted(n for n in modules if any(n == h or n.startswith(h + ".") for h in HEAVY))


def test_the_probe_sees_heavy_modules() -> None:
    """The check itself works: importing a heavy module is seen."""
    assert "matplotlib" in _heavy(_modules_after("matplotlib"))


def test_importing_the_app_loads_no_heavy_module() -> None:
    assert _heavy(_modules_after("dft_cli.main")) == []


@pytest.mark.parametrize("name", COMMAND_MODULES)
def test_a_command_module_loads_no_heavy_module(name: str) -> None:
    assert _heavy(_modules_after(f"dft_cli.{name}")) == []


def _app_command() -> Any:
    """The click group of the `dft` app (typer's own click)."""
    from dft_cli.main import app

    return typer.main.get_command(app)


def _commands(group: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """Every (sub)command of the click ``group`` with its path of names, groups included."""
    found = []
    for name, command in sorted(group.commands.items()):
        path = (*prefix, name)
        found.append((path, command))
        if hasattr(command, "commands"):
            found += _commands(command, path)
    return found


def test_every_command_help_runs_and_lists_its_options() -> None:
    from dft_cli.main import app

    commands = _commands(_app_command())
    assert {"eval", "flow", "hardset", "track", "augment", "gtdb", "model-eval", "export-kitti"} <= {
        p[0] for p, _ in commands
    }
    runner = CliRunner()
    for path, command in commands:
        result = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "200", "TERMINAL_WIDTH": "200"})
        assert result.exit_code == 0, (path, result.output)
        for param in command.params:
            if param.param_type_name == "option" and not param.hidden:
                longest = max(param.opts, key=len)
                assert longest in result.output, (path, longest)


@pytest.mark.parametrize(("command", "words"), [
    ("flow", "every sequence of ROOT."),
    ("hardset", "every sequence of ROOT."),
    ("augment", "every sequence of ROOT."),
    ("track", "every sequence of ROOT that has a detection file in DETS."),
    ("eval", "the root's evaluate_tracking.seqmap.training, else the labelled sequences with result files."),
    ("model-eval", "the val sequences of the weights' run config."),
])
def test_split_help_states_the_command_default(command: str, words: str) -> None:
    split = next(p for p in _app_command().commands[command].params if p.name == "split")
    assert split.help.endswith(f"Without --split / --seqs / --seqmap: {words}")
