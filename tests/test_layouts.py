"""Tracker result layouts: TrackEval trackers folder, single tracker folders, AB3DMOT's data_0."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import SHARED_DATA

from dft_bench.eval.layouts import check_output_folder, resolve_tracker_files, select_tracker
from dft_data.errors import DftInputError


def _touch(path: Path, text: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_trackeval_folder_lists_every_tracker_with_data_or_data_0(tmp_path: Path) -> None:
    _touch(tmp_path / "b" / "data" / "0001.txt")
    _touch(tmp_path / "a" / "data" / "0000.txt")
    (tmp_path / "empty" / "data").mkdir(parents=True)  # wrote nothing: still a tracker
    _touch(tmp_path / "ab3dmot_exp" / "data_0" / "0000.txt")
    _touch(tmp_path / "notes" / "readme.txt")  # no data folder: not a tracker
    found = resolve_tracker_files(tmp_path)
    assert list(found) == ["a", "ab3dmot_exp", "b", "empty"]
    assert found["a"] == tmp_path / "a" / "data"
    assert found["ab3dmot_exp"] == tmp_path / "ab3dmot_exp" / "data_0"


def test_data_is_preferred_to_data_0(tmp_path: Path) -> None:
    _touch(tmp_path / "t" / "data" / "0000.txt")
    _touch(tmp_path / "t" / "data_0" / "0000.txt")
    assert resolve_tracker_files(tmp_path) == {"t": tmp_path / "t" / "data"}
    assert resolve_tracker_files(tmp_path / "t") == {"t": tmp_path / "t" / "data"}


@pytest.mark.parametrize("sub", ["data", "data_0", "."])
def test_single_tracker_folders_are_named_after_the_folder(tmp_path: Path, sub: str) -> None:
    d = tmp_path / "mytracker"
    _touch(d / sub / "0003.txt")
    _touch(d / "other" / "data" / "0000.txt")  # a sub-folder does not turn it into a trackers folder
    assert resolve_tracker_files(d) == {"mytracker": (d / sub) if sub != "." else d}


def test_real_ab3dmot_output_is_a_single_tracker() -> None:
    d = SHARED_DATA / "ab3dmot_output" / "pointrcnn_val"
    assert resolve_tracker_files(d) == {"pointrcnn_val": d}


def test_bad_folders_are_refused(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="not a directory"):
        resolve_tracker_files(tmp_path / "missing")
    _touch(tmp_path / "x" / "results.txt")  # not SSSS.txt
    with pytest.raises(DftInputError, match="no tracker results"):
        resolve_tracker_files(tmp_path / "x")


def test_select_tracker(tmp_path: Path) -> None:
    found = {"a": tmp_path / "a", "b": tmp_path / "b"}
    assert select_tracker(found, "b", tmp_path) == ("b", tmp_path / "b")
    assert select_tracker({"a": tmp_path}, None, tmp_path) == ("a", tmp_path)
    with pytest.raises(DftInputError, match="several trackers"):
        select_tracker(found, None, tmp_path)
    with pytest.raises(DftInputError, match="no tracker 'c'"):
        select_tracker(found, "c", tmp_path)


def test_output_inside_an_input_is_refused(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    for out in (tmp_path / "in", tmp_path / "in" / "pictures", tmp_path / "in" / ".." / "in" / "x"):
        with pytest.raises(DftInputError, match="inside the trackers folder"):
            check_output_folder(out, {"trackers folder": tmp_path / "in"})
    check_output_folder(tmp_path / "out", {"trackers folder": tmp_path / "in"})
    check_output_folder(tmp_path / "in_out", {"trackers folder": tmp_path / "in"})  # a prefix is no parent
