"""Every command chooses its sequences through dft_cli.options and never writes into its inputs:
`dft hardset`'s default (every sequence of ROOT) on a synthetic world, and the OUT refusals of hardset,
gtdb and augment."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
from dft_cli import augment_cmd, gtdb_cmd, hardset_cmd, track_cmd
from typer.testing import CliRunner, Result

from dft_data.synth import SynthConfig, synthesize

runner = CliRunner()
SYNTH_SEQS = ["0000", "0001"]  # outside the paper's validation split (0016-0020), hardset's old default


def _app() -> typer.Typer:
    app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
    app.callback()(lambda: None)
    for m in (augment_cmd, gtdb_cmd, hardset_cmd, track_cmd):
        m.register(app)
    return app


def _invoke(*args: str | Path) -> Result:
    return runner.invoke(_app(), [str(a) for a in args], env={"COLUMNS": "200"})


def _refused(result: Result, where: str, words: str) -> None:
    """Exit code 2 and one stderr line ``error: <where>: ...<words>...``."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {where}: "), result.stderr
    assert words in lines[0], lines[0]


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("synthroot")
    return synthesize(base / "root", SynthConfig(n_seqs=2, n_frames=2, first_seq=0, azimuth_step_deg=0.4), 2)


def test_hardset_defaults_to_every_sequence_of_a_synthetic_root(synth_root: Path, tmp_path: Path) -> None:
    result = _invoke("hardset", synth_root, tmp_path / "hard", "--no-progress")
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "hard" / "manifest.json").read_text())
    assert sorted(manifest["sequences"]) == SYNTH_SEQS
    one = _invoke("hardset", synth_root, tmp_path / "hard1", "--seqs", "1", "--no-progress")
    assert one.exit_code == 0, one.output
    assert sorted(json.loads((tmp_path / "hard1" / "manifest.json").read_text())["sequences"]) == ["0001"]
    paper = _invoke("hardset", synth_root, tmp_path / "hard_paper", "--split", "paper", "--no-progress")
    _refused(paper, "--split", "none of split 'paper''s sequences is in the root")  # the old default


@pytest.mark.parametrize("inside", [".", "training", "training/velodyne/new"])
def test_hardset_and_gtdb_refuse_an_output_inside_the_root(synth_root: Path, inside: str) -> None:
    out = synth_root / inside
    before = sorted(p for p in synth_root.rglob("*"))
    _refused(_invoke("hardset", synth_root, out, "--no-progress"), "OUT", "inside the input ROOT")
    _refused(_invoke("gtdb", synth_root, out, "--source", "tracking", "--no-progress"), "OUT",
             "inside the input ROOT")
    assert sorted(p for p in synth_root.rglob("*")) == before


def test_augment_refuses_out_and_preview_inside_its_inputs(synth_root: Path, tmp_path: Path) -> None:
    db = tmp_path / "db"
    db.mkdir()
    for out in (synth_root / "aug", db / "aug", db):
        _refused(_invoke("augment", synth_root, db, out), "OUT", "inside the input")
    for preview in (synth_root / "png", db / "png"):
        _refused(_invoke("augment", synth_root, db, tmp_path / "aug", "--preview", preview), "--preview",
                 "inside the input")
    assert not (tmp_path / "aug").exists() and list(db.iterdir()) == []


def test_track_takes_a_seqmap(synth_root: Path, tmp_path: Path) -> None:
    seqmap = tmp_path / "one.seqmap"
    seqmap.write_text("0001 empty 000000 000002\n")
    dets = tmp_path / "dets"
    dets.mkdir()  # no detection file: the chosen sequence is named in the error
    result = _invoke("track", synth_root, dets, tmp_path / "out", "--seqmap", seqmap, "--no-progress")
    assert result.exit_code == 2 and "0001" in result.stderr and "0000" not in result.stderr, result.stderr
    bad = tmp_path / "bad.seqmap"
    bad.write_text("0001 empty 000000 000009\n")
    result = _invoke("track", synth_root, dets, tmp_path / "out", "--seqmap", bad, "--no-progress")
    _refused(result, f"{bad}:1", "sequence 0001 has 9 frames here but 2 in the root")
