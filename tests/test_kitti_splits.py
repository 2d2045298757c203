"""Named splits, sequence resolution and TrackEval seqmaps."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.errors import DftInputError
from dft_data.kitti.splits import (
    SPLITS,
    normalise_sequence,
    read_seqmap,
    resolve_sequences,
    split_names,
    split_sequences,
    write_seqmap,
)

FRAMES = [154, 447, 233, 144, 314, 297, 270, 800, 390, 803, 294, 373, 78, 340, 106, 376, 209, 145, 339,
          1059, 837]
AB3DMOT_VAL = ["0001", "0006", "0008", "0010", "0012", "0013", "0014", "0015", "0016", "0018", "0019"]


def test_split_contents() -> None:
    assert list(SPLITS["paper"].train) == [f"{i:04d}" for i in range(16)]
    assert list(SPLITS["paper"].val) == ["0016", "0017", "0018", "0019", "0020"]
    assert list(SPLITS["ab3dmot"].val) == AB3DMOT_VAL
    assert sorted(SPLITS["ab3dmot"].train + SPLITS["ab3dmot"].val) == [f"{i:04d}" for i in range(21)]
    assert list(SPLITS["all"].val) == [f"{i:04d}" for i in range(21)]
    assert split_sequences("paper") == split_sequences("paper-val") == SPLITS["paper"].val
    assert split_sequences("PAPER-train") == SPLITS["paper"].train
    assert split_sequences("ab3dmot") == SPLITS["ab3dmot"].val
    assert split_names() == ["paper", "paper-train", "paper-val", "ab3dmot", "ab3dmot-train", "ab3dmot-val",
                             "all"]
    for bad in ("trackeval", "paper-test", "all-val", ""):
        with pytest.raises(DftInputError, match="unknown split"):
            split_sequences(bad)


def test_real_seqmaps_match_splits(kitti_tracking: Path) -> None:
    assert not (kitti_tracking / "evaluate_tracking.seqmap.val").read_bytes().endswith(b"\n")
    val = read_seqmap(kitti_tracking / "evaluate_tracking.seqmap.val")
    assert list(val) == AB3DMOT_VAL
    training = read_seqmap(kitti_tracking / "evaluate_tracking.seqmap.training")
    assert list(training.values()) == FRAMES
    assert all(val[s] == training[s] for s in val)
    seqmap = kitti_tracking / "evaluate_tracking.seqmap"
    assert tuple(read_seqmap(f"{seqmap}.paper_train")) == SPLITS["paper"].train
    assert tuple(read_seqmap(f"{seqmap}.paper_val")) == SPLITS["paper"].val


def test_seqmap_round_trip(kitti_tracking: Path, tmp_path: Path) -> None:
    for name in ("val", "training", "paper_val"):
        src = kitti_tracking / f"evaluate_tracking.seqmap.{name}"
        write_seqmap(tmp_path / name, read_seqmap(src))
        assert read_seqmap(tmp_path / name) == read_seqmap(src)
        assert (tmp_path / name).read_text() == src.read_text().rstrip("\n") + "\n"
    write_seqmap(tmp_path / "s", {"3": 30, "0012": 78})
    assert (tmp_path / "s").read_text() == "0003 empty 000000 000030\n0012 empty 000000 000078\n"


def test_bad_seqmap(tmp_path: Path) -> None:
    p = tmp_path / "seqmap"
    p.write_text("0000 empty 000000 000154\n0001 empty 000000\n")
    with pytest.raises(DftInputError, match="SSSS empty 000000 NNNNNN") as e:
        read_seqmap(p)
    assert e.value.path == p and e.value.line == 2
    p.write_text("0000 empty 000000 000154\n0000 empty 000000 000154\n")
    with pytest.raises(DftInputError, match="twice") as e:
        read_seqmap(p)
    assert e.value.line == 2


def test_resolve_sequences() -> None:
    avail = ["0000", "0001", "0016", "0019"]
    assert resolve_sequences("paper", None, avail) == ["0016", "0019"]
    assert resolve_sequences("paper-train", None, avail) == ["0000", "0001"]
    assert resolve_sequences("ab3dmot", None, avail) == ["0001", "0016", "0019"]
    assert resolve_sequences(None, None, avail) == avail
    assert resolve_sequences("paper", "1, 0016", avail) == ["0001", "0016"]  # explicit wins
    assert resolve_sequences(None, [19, "0"], avail) == ["0000", "0019"]
    assert resolve_sequences("all") == [f"{i:04d}" for i in range(21)]
    assert resolve_sequences(None, "", avail) == avail
    with pytest.raises(DftInputError, match="not in the root: 0002"):
        resolve_sequences(None, "2", avail)
    with pytest.raises(DftInputError, match="none of split"):
        resolve_sequences("paper", None, ["0000"])
    with pytest.raises(DftInputError, match="4 digits"):
        resolve_sequences(None, ["seq1"], avail)
    assert normalise_sequence(" 7 ") == "0007"


@settings(max_examples=40, deadline=None)
@given(st.dictionaries(st.integers(0, 9999).map(lambda i: f"{i:04d}"), st.integers(0, 999_999), max_size=30))
def test_seqmap_round_trip_property(tmp_path_factory: pytest.TempPathFactory, frames: dict[str, int]) -> None:
    p = tmp_path_factory.mktemp("seqmap") / "evaluate_tracking.seqmap"
    write_seqmap(p, frames)
    assert read_seqmap(p) == frames
    p.write_text(p.read_text().rstrip("\n"))  # a last line without its newline reads the same
    assert read_seqmap(p) == frames
