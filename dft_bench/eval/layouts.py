"""Where tracker result files live: the folder layouts accepted for TRACKERS_DIR.

1. TrackEval's trackers folder: ``DIR/<tracker>/data/SSSS.txt`` (one entry per tracker); a tracker folder
   holding AB3DMOT's ``data_0`` instead of ``data`` is accepted there too.
2. A single tracker folder: ``DIR/data/SSSS.txt``, AB3DMOT's ``DIR/data_0/SSSS.txt`` or ``DIR/SSSS.txt``;
   the tracker is named after ``DIR``.

A folder that is itself a single tracker (its ``data`` / ``data_0`` holds SSSS.txt files, or it holds them
directly) is read as one, whatever its sub-folders; otherwise its sub-folders are the trackers.
"""

from __future__ import annotations

from pathlib import Path

from dft_data.atomic import is_within
from dft_data.errors import DftInputError

#: Result sub-folders of a tracker folder, in order of preference.
RESULT_FOLDERS = ("data", "data_0")


def _has_sequence_files(folder: Path) -> bool:
    """True when ``folder`` holds a result file named SSSS.txt (4 digits)."""
    return folder.is_dir() and any(
        p.is_file() and len(p.stem) == 4 and p.stem.isdigit() for p in folder.glob("*.txt")
    )


def _result_folder(tracker: Path) -> Path | None:
    """The ``data`` (or else ``data_0``) folder of a tracker folder, if it has one."""
    for name in RESULT_FOLDERS:
        if (tracker / name).is_dir():
            return tracker / name
    return None


def resolve_tracker_files(trackers_dir: str | Path) -> dict[str, Path]:
    """``{tracker name: folder holding its SSSS.txt files}``, sorted by name, for any accepted layout.

    A tracker folder whose ``data`` folder is empty is listed (a tracker that wrote no results); a folder
    matching no layout raises :class:`DftInputError`."""
    d = Path(trackers_dir)
    if not d.is_dir():
        raise DftInputError(d, "trackers folder is not a directory")
    name = d.resolve().name
    own = _result_folder(d)
    if own is not None and _has_sequence_files(own):
        return {name: own}
    if _has_sequence_files(d):
        return {name: d}
    found = {
        p.name: folder
        for p in sorted(d.iterdir())
        if p.is_dir() and p.name not in RESULT_FOLDERS and (folder := _result_folder(p)) is not None
    }
    if found:
        return found
    if own is not None:
        return {name: own}
    raise DftInputError(
        d,
        "no tracker results: expected DIR/<tracker>/data/SSSS.txt, DIR/data/SSSS.txt, DIR/data_0/SSSS.txt "
        "or DIR/SSSS.txt",
    )


def select_tracker(trackers: dict[str, Path], name: str | None, trackers_dir: str | Path) -> tuple[str, Path]:
    """The one tracker named ``name`` (or the only one when ``name`` is None) of a resolved folder."""
    if name is None:
        if len(trackers) != 1:
            names = ", ".join(trackers)
            raise DftInputError(trackers_dir, f"several trackers ({names}); choose one with --tracker")
        return next(iter(trackers.items()))
    if name not in trackers:
        raise DftInputError(trackers_dir, f"no tracker {name!r} (found: {', '.join(trackers)})")
    return name, trackers[name]


def check_output_folder(out: str | Path, inputs: dict[str, str | Path]) -> None:
    """Refuse an output folder that is, or lies inside, one of the input folders ``{what: folder}``."""
    for what, folder in inputs.items():
        if is_within(out, folder):
            raise DftInputError(out, f"output lies inside the {what} {folder}; choose another output folder")
