"""Choosing sequences: a root's TrackEval seqmaps as split names, `--seqmap FILE` with its frame counts
checked against the root, one precedence rule, and the shared typer options of the commands."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from dft_cli.common import console, input_errors
from dft_cli.options import SeqmapOption, SeqsOption, SplitOption, choose_sequences, refuse_inside_inputs
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dft_data.errors import DftInputError
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import (
    SPLITS,
    resolve_sequences,
    root_seqmaps,
    seqmap_sequences,
    split_names,
    split_sequences,
    write_seqmap,
)

AB3DMOT_VAL = ["0001", "0006", "0008", "0010", "0012", "0013", "0014", "0015", "0016", "0018", "0019"]
FRAMES = {"0000": 5, "0001": 6, "0002": 7, "0016": 8}  # the tiny root's sequences and frame counts


def _label_line(frame: int) -> str:
    return f"{frame} 1 Car 0 0 -1.5 100 120 200 180 1.5 1.6 3.9 2.0 1.7 15.0 -1.4\n"


def tiny_root(path: Path, nested: bool = False) -> Path:
    """A label-only root: one Car in every frame of each sequence of FRAMES; returns the root folder."""
    labels = (path / "training" if nested else path) / "label_02"
    labels.mkdir(parents=True)
    for seq, n in FRAMES.items():
        (labels / f"{seq}.txt").write_text("".join(_label_line(f) for f in range(n)))
    return path


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tiny_root(tmp_path / "root")


def test_root_seqmap_is_a_split_name(root: Path) -> None:
    write_seqmap(root / "evaluate_tracking.seqmap.val", {"0016": 8, "0001": 6})
    tr = TrackingRoot(root)
    assert root_seqmaps(tr) == {"val": root / "evaluate_tracking.seqmap.val"}
    assert resolve_sequences("val", root=tr) == ["0001", "0016"]
    assert resolve_sequences("val", root=root) == ["0001", "0016"]  # a path works as well
    assert choose_sequences(root, "val", None, None) == ["0001", "0016"]
    assert split_sequences("val", tr) == ("0016", "0001")  # file order
    # built-in names still work and keep the sequences the root has
    assert resolve_sequences("paper", root=tr) == ["0016"]
    assert resolve_sequences("ab3dmot-train", root=tr) == ["0000", "0002"]
    assert resolve_sequences(None, root=tr) == sorted(FRAMES)  # no option: every sequence of the root
    assert split_names()[-1] == "all"  # the built-in list does not grow with a root's files


def test_root_seqmap_wins_over_a_built_in_name(root: Path) -> None:
    write_seqmap(root / "evaluate_tracking.seqmap.paper", {"0002": 7})
    assert resolve_sequences("paper", root=root) == ["0002"]
    assert resolve_sequences("PAPER", root=root) == ["0016"]  # seqmap names match exactly, built-ins any case
    assert resolve_sequences("paper", available=sorted(FRAMES)) == ["0016"]  # no root: the built-in split


def test_nested_root_prefers_the_seqmap_beside_label_02(tmp_path: Path) -> None:
    root = tiny_root(tmp_path / "nested", nested=True)
    write_seqmap(root / "evaluate_tracking.seqmap.val", {"0000": 5})
    assert resolve_sequences("val", root=root) == ["0000"]
    write_seqmap(root / "training" / "evaluate_tracking.seqmap.val", {"0002": 7})
    write_seqmap(root / "evaluate_tracking.seqmap.mine", {"0001": 6})
    assert resolve_sequences("val", root=root) == ["0002"]
    assert list(root_seqmaps(TrackingRoot(root))) == ["mine", "val"]


def test_seqmap_file_on_the_real_root(kitti_tracking: Path) -> None:
    seqmap = kitti_tracking / "evaluate_tracking.seqmap.val"
    assert not seqmap.read_bytes().endswith(b"\n")
    assert resolve_sequences(seqmap=seqmap, root=kitti_tracking) == AB3DMOT_VAL
    assert choose_sequences(kitti_tracking, None, None, seqmap) == AB3DMOT_VAL
    # the real root's own seqmaps as split names
    assert resolve_sequences("val", root=kitti_tracking) == AB3DMOT_VAL
    assert resolve_sequences("paper_val", root=kitti_tracking) == list(SPLITS["paper"].val)
    assert resolve_sequences("training", root=kitti_tracking) == [f"{i:04d}" for i in range(21)]


def test_seqmap_frame_count_must_match_the_labels(root: Path, tmp_path: Path) -> None:
    seqmap = tmp_path / "evaluate_tracking.seqmap.bad"
    seqmap.write_text("0000 empty 000000 000005\n0002 empty 000000 000099")
    with pytest.raises(DftInputError) as e:
        resolve_sequences(seqmap=seqmap, root=root)
    assert (e.value.path, e.value.line) == (seqmap, 2)
    assert f"sequence 0002 has 99 frames here but 7 in the root {root}" in e.value.message
    assert resolve_sequences(seqmap=seqmap) == ["0000", "0002"]  # no root: nothing to check against
    # the same file as the root's own split name is checked the same way
    (root / "evaluate_tracking.seqmap.bad").write_text(seqmap.read_text())
    with pytest.raises(DftInputError, match="99 frames") as e:
        resolve_sequences("bad", root=root)
    assert e.value.line == 2


def test_seqmap_rows_must_be_in_the_root(root: Path, tmp_path: Path) -> None:
    seqmap = tmp_path / "s"
    seqmap.write_text("0000 empty 000000 000005\n\n0005 empty 000000 000010\n")
    with pytest.raises(DftInputError, match="sequence 0005 is not in the root") as e:
        resolve_sequences(seqmap=seqmap, root=root)
    assert (e.value.path, e.value.line) == (seqmap, 3)
    seqmap.write_text("")
    with pytest.raises(DftInputError, match="lists no sequences"):
        resolve_sequences(seqmap=seqmap, root=root)
    with pytest.raises(DftInputError, match="cannot read"):
        resolve_sequences(seqmap=tmp_path / "absent", root=root)


def test_unknown_names_list_the_known_ones(root: Path) -> None:
    with pytest.raises(DftInputError) as e:
        resolve_sequences("val", root=root)
    assert "unknown split 'val' (known: paper, paper-train, paper-val, ab3dmot" in str(e.value)
    assert "seqmaps of" not in str(e.value)
    write_seqmap(root / "evaluate_tracking.seqmap.val", {"0001": 6})
    write_seqmap(root / "evaluate_tracking.seqmap.paper_val", {"0016": 8})
    with pytest.raises(DftInputError) as e:
        resolve_sequences("vall", root=root)
    assert e.value.message.endswith(f"ab3dmot-val, all; seqmaps of {root}: paper_val, val)")


def test_precedence_seqs_then_seqmap_then_split(root: Path, tmp_path: Path) -> None:
    seqmap = tmp_path / "s"
    write_seqmap(seqmap, {"0002": 7})
    assert resolve_sequences("paper", "0,1", root=root, seqmap=seqmap) == ["0000", "0001"]
    assert resolve_sequences("paper", None, root=root, seqmap=seqmap) == ["0002"]
    assert resolve_sequences("paper", "", root=root, seqmap=seqmap) == ["0002"]  # an empty --seqs is none


@settings(max_examples=30, deadline=None)
@given(st.sets(st.sampled_from(sorted(FRAMES)), min_size=1), st.data())
def test_seqmap_round_trip_against_the_root(tmp_path_factory: pytest.TempPathFactory, chosen: set[str],
                                            data: st.DataObject) -> None:
    base = tmp_path_factory.mktemp("prop")
    root = TrackingRoot(tiny_root(base / "root"))
    order = data.draw(st.permutations(sorted(chosen)))
    write_seqmap(base / "seqmap", {s: FRAMES[s] for s in order})
    assert seqmap_sequences(base / "seqmap", root, root.sequences()) == sorted(chosen)
    wrong, delta = data.draw(st.sampled_from(order)), data.draw(st.sampled_from([-1, 1, 100]))
    bad = {s: FRAMES[s] + delta * (s == wrong) for s in order}
    write_seqmap(base / "seqmap", bad)
    with pytest.raises(DftInputError, match=f"sequence {wrong} has") as e:
        seqmap_sequences(base / "seqmap", root)
    assert e.value.line == order.index(wrong) + 1


def _options_app() -> typer.Typer:
    app = typer.Typer()

    @app.command()
    def pick(root: Path, split: SplitOption = None, seqs: SeqsOption = None, seqmap: SeqmapOption = None,
             out: Path | None = None) -> None:
        with input_errors():
            if out is not None:
                refuse_inside_inputs(out, {"ROOT": root})
            console.print(" ".join(choose_sequences(root, split, seqs, seqmap)))

    return app


def test_cli_options(root: Path, tmp_path: Path) -> None:
    runner, app = CliRunner(), _options_app()
    write_seqmap(root / "evaluate_tracking.seqmap.val", {"0001": 6, "0016": 8})
    for args, want in (([], "0000 0001 0002 0016"), (["--split", "val"], "0001 0016"),
                       (["--split", "paper-train"], "0000 0001 0002"), (["--seqs", "2,16"], "0002 0016"),
                       (["--seqmap", str(root / "evaluate_tracking.seqmap.val")], "0001 0016")):
        r = runner.invoke(app, [str(root), *args])
        assert r.exit_code == 0 and r.stdout.strip() == want, (args, r.output)
    bad = tmp_path / "bad.seqmap"
    bad.write_text("0001 empty 000000 000006\n0016 empty 000000 000009\n")
    r = runner.invoke(app, [str(root), "--seqmap", str(bad)])
    assert r.exit_code == 2
    assert r.stderr.strip() == f"error: {bad}:2: sequence 0016 has 9 frames here but 8 in the root {root} " \
                               "(its labels, scans and oxts)"
    r = runner.invoke(app, [str(root), "--split", "nope"])
    assert r.exit_code == 2 and len(r.stderr.splitlines()) == 1
    assert "unknown split 'nope'" in r.stderr and f"seqmaps of {root}: val)" in r.stderr
    r = runner.invoke(app, [str(root), "--out", str(root / "label_02" / "x")])
    assert r.exit_code == 2 and "is inside the input ROOT" in r.stderr
    assert "--seqmap" in runner.invoke(app, ["--help"]).output


def test_refuse_inside_inputs(tmp_path: Path) -> None:
    (tmp_path / "root" / "a").mkdir(parents=True)
    for inside in (tmp_path / "root", tmp_path / "root" / "a" / "b", tmp_path / "root" / "a" / ".." / "c"):
        with pytest.raises(DftInputError, match="inside the input ROOT"):
            refuse_inside_inputs(inside, {"ROOT": tmp_path / "root"})
    refuse_inside_inputs(tmp_path / "root2", {"ROOT": tmp_path / "root", "FLOW_DIR": None})
    refuse_inside_inputs(tmp_path, {"ROOT": tmp_path / "root"})  # a parent of an input is fine
    (tmp_path / "link").symlink_to(tmp_path / "root")
    with pytest.raises(DftInputError, match="--plots"):
        refuse_inside_inputs(tmp_path / "link" / "p", {"ROOT": tmp_path / "root"}, "--plots")
