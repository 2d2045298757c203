"""Validation of KITTI tracking and object roots (what ``dft info`` reports).

Findings come in three severities: ``error`` (a file that does not parse), ``mismatch`` (parts that
disagree: labels beyond the scans, a missing calibration, boxes without scan points...) and ``note``
(facts worth knowing, such as missing scans).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.geometry import points_in_boxes
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import labels_to_lidar_boxes, read_rows
from dft_data.kitti.root import ObjectRoot, TrackingRoot, numbered_names
from dft_data.kitti.splits import read_seqmap
from dft_data.kitti.velodyne import read_velodyne

#: Problem severities, worst first: a file that does not parse; parts that disagree; facts worth knowing.
SEVERITIES = ("error", "mismatch", "note")
#: The box check fails a sequence where fewer than this share of labelled boxes hold any scan point.
MIN_BOXES_WITH_POINTS = 0.5


@dataclass(frozen=True)
class Problem:
    """One finding of a validation, naming the file (and line) it is about."""

    severity: str
    path: Path
    message: str
    line: int | None = None

    def where(self) -> str:
        return f"{self.path}:{self.line}" if self.line is not None else str(self.path)


class _ProblemReport:
    """What both reports share: their ``problems`` (a tuple of :class:`Problem`), counted and exited on."""

    problems: tuple[Problem, ...]

    def count(self, severity: str) -> int:
        return sum(p.severity == severity for p in self.problems)

    @property
    def exit_code(self) -> int:
        """2 when a file is malformed, 1 when parts disagree, 0 otherwise (notes do not fail)."""
        return 2 if self.count("error") else 1 if self.count("mismatch") else 0

    def _problems_json(self) -> dict[str, object]:
        return {
            "problems": [{"severity": p.severity, "path": str(p.path), "line": p.line, "message": p.message}
                         for p in self.problems],
            "counts": {sev: self.count(sev) for sev in SEVERITIES},
        }


@dataclass(frozen=True)
class SequenceSummary:
    """What one sequence holds; ``class_rows`` / ``class_tracks``: label rows and distinct tracks per type."""

    seq: str
    frames: int
    scans: int
    missing_scans: tuple[int, ...]
    oxts_frames: int | None
    has_calib: bool
    label_rows: int
    tracks: int
    class_rows: dict[str, int] = field(default_factory=dict)
    class_tracks: dict[str, int] = field(default_factory=dict)
    boxes_checked: int = 0
    boxes_with_points: int = 0


@dataclass(frozen=True)
class RootReport(_ProblemReport):
    """The summary and the problems of a tracking root."""

    root: Path
    base: Path
    nested: bool
    sequences: tuple[SequenceSummary, ...]
    problems: tuple[Problem, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "root": str(self.root),
            "layout": "nested" if self.nested else "flat",
            "sequences": [
                {"seq": s.seq, "frames": s.frames, "scans": s.scans, "missing_scans": list(s.missing_scans),
                 "oxts_frames": s.oxts_frames, "calib": s.has_calib, "label_rows": s.label_rows,
                 "tracks": s.tracks, "class_rows": s.class_rows, "class_tracks": s.class_tracks,
                 "boxes_checked": s.boxes_checked, "boxes_with_points": s.boxes_with_points}
                for s in self.sequences
            ],
            **self._problems_json(),
        }


def frame_ranges(frames: list[int] | tuple[int, ...]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out: list[str] = []
    start = prev = None
    for f in sorted(frames):
        if prev is not None and f == prev + 1:
            prev = f
            continue
        if start is not None:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
        start = prev = f
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ", ".join(out)


def _label_line_numbers(path: Path) -> list[int]:
    """1-based file line of each label row (the DataFrame skips blank lines)."""
    return read_rows(path)[1]


def _check_labels(path: Path, df: pd.DataFrame, problems: list[Problem]) -> None:
    """Tracks that change type, objects without a track id (the reader refuses a track twice a frame)."""
    lines = _label_line_numbers(path)
    objects = df["type"] != "DontCare"
    no_id = np.flatnonzero(objects.to_numpy() & (df["track_id"].to_numpy() < 0))
    if len(no_id):
        problems.append(Problem("mismatch", path, f"{len(no_id)} object row(s) without a track id (id < 0)",
                                lines[no_id[0]]))
    tracked = df[objects & (df["track_id"] >= 0)]
    first_type = tracked.groupby("track_id")["type"].transform("first")
    changed = np.flatnonzero((tracked["type"] != first_type).to_numpy())
    if len(changed):
        row = tracked.iloc[changed[0]]
        problems.append(Problem(
            "mismatch", path,
            f"track {row['track_id']} changes type to {row['type']} (was {first_type.iloc[changed[0]]})",
            lines[tracked.index[changed[0]]],
        ))


def _first_line_at_or_beyond(path: Path, df: pd.DataFrame, limit: int) -> tuple[int, int]:
    """(line, frame) of the first label row whose frame is >= limit."""
    i = int(np.argmax(df["frame"].to_numpy() >= limit))
    return _label_line_numbers(path)[i], int(df["frame"].iloc[i])


def _spread(frames: list[int], n: int) -> list[int]:
    """Up to ``n`` of the sorted ``frames``, evenly spread (all of them when ``n < 0``)."""
    if n < 0 or len(frames) <= n:
        return frames
    return [frames[i] for i in np.linspace(0, len(frames) - 1, n).round().astype(int)]


def _boxes_with_points(points: NDArray[np.float32], boxes: NDArray[np.float64]) -> int:
    """How many lidar boxes (M, 7) hold at least one of the scan's points (N, 4)."""
    idx = points_in_boxes(np.asarray(points[:, :3]), boxes)
    return int(np.count_nonzero(np.bincount(idx[idx >= 0], minlength=len(boxes))))


def _check_scan(path: Path, problems: list[Problem]) -> None:
    """A scan that :func:`read_velodyne` refuses (size, NaN or inf values) is an error of that file."""
    try:
        read_velodyne(path)
    except DftInputError as e:
        problems.append(Problem("error", e.path, e.message, e.line))


def _box_check(
    root: TrackingRoot, seq: str, labels: pd.DataFrame, scans: list[int], max_frames: int
) -> tuple[int, int]:
    """(labelled boxes checked, boxes holding at least one scan point) over up to ``max_frames`` labelled
    frames with a readable scan, evenly spread (all of them when ``max_frames < 0``)."""
    objects = labels[labels["type"] != "DontCare"]
    calib = root.calib(seq)
    checked = with_points = 0
    by_frame = objects.groupby("frame")
    for f in _spread(sorted(set(objects["frame"].tolist()) & set(scans)), max_frames):
        try:
            pts = root.read_scan(seq, f)
        except DftInputError:  # reported as malformed already
            continue
        boxes = labels_to_lidar_boxes(by_frame.get_group(f), calib)
        checked += len(boxes)
        with_points += _boxes_with_points(pts, boxes)
    return checked, with_points


def _validate_sequence(
    root: TrackingRoot, seq: str, problems: list[Problem], box_check_frames: int
) -> SequenceSummary:
    labels: pd.DataFrame | None = None
    oxts_frames: int | None = None
    calib_ok = False
    if root.has_calib(seq):
        try:
            root.calib(seq)
            calib_ok = True
        except DftInputError as e:
            problems.append(Problem("error", e.path, e.message, e.line))
    else:
        problems.append(Problem("mismatch", root.calib_path(seq), "calibration missing"))
    if root.has_labels(seq):
        try:
            labels = root.labels(seq)
        except DftInputError as e:
            problems.append(Problem("error", e.path, e.message, e.line))
    if root.has_oxts(seq):
        try:
            oxts_frames = len(root.oxts(seq))
        except DftInputError as e:
            problems.append(Problem("error", e.path, e.message, e.line))
    scans = root.scan_frames(seq)
    for f in scans:
        _check_scan(root.velodyne_path(seq, f), problems)

    label_frames = int(labels["frame"].max()) + 1 if labels is not None and len(labels) else 0
    frames = max(oxts_frames or 0, label_frames, scans[-1] + 1 if scans else 0)
    missing: tuple[int, ...] = ()
    if root.has_scans(seq):
        have = set(scans)
        missing = tuple(f for f in range(frames) if f not in have)
        if not scans:
            problems.append(Problem("mismatch", root.velodyne_dir(seq), "velodyne folder holds no scans"))
        elif missing:
            problems.append(Problem("note", root.velodyne_dir(seq),
                                    f"{len(missing)} frame(s) without a scan: {frame_ranges(missing)}"))
    if labels is not None and len(labels):
        lpath = root.label_path(seq)
        _check_labels(lpath, labels, problems)
        if scans and label_frames > scans[-1] + 1:
            line, f = _first_line_at_or_beyond(lpath, labels, scans[-1] + 1)
            msg = f"label frame {f} beyond the last scan {scans[-1]}"
            problems.append(Problem("mismatch", lpath, msg, line))
        if oxts_frames is not None and label_frames > oxts_frames:
            line, f = _first_line_at_or_beyond(lpath, labels, oxts_frames)
            msg = f"label frame {f} beyond the {oxts_frames} oxts lines"
            problems.append(Problem("mismatch", lpath, msg, line))
    if oxts_frames is not None and scans and scans[-1] >= oxts_frames:
        problems.append(Problem("mismatch", root.oxts_path(seq),
                                f"{oxts_frames} oxts lines but scans up to frame {scans[-1]}"))
    checked = with_points = 0
    if labels is not None and calib_ok and scans and box_check_frames != 0:
        checked, with_points = _box_check(root, seq, labels, scans, box_check_frames)
        if checked and with_points < MIN_BOXES_WITH_POINTS * checked:
            problems.append(Problem(
                "mismatch", root.label_path(seq),
                f"only {with_points} of {checked} labelled boxes hold any scan point: labels, scans and "
                "calibration disagree",
            ))
    class_rows: dict[str, int] = {}
    class_tracks: dict[str, int] = {}
    tracks = 0
    if labels is not None:
        class_rows = {str(k): int(v) for k, v in labels["type"].value_counts().sort_index().items()}
        tracked = labels[(labels["type"] != "DontCare") & (labels["track_id"] >= 0)]
        class_tracks = {str(k): int(v) for k, v in tracked.groupby("type")["track_id"].nunique().items()}
        tracks = int(tracked["track_id"].nunique())
    return SequenceSummary(
        seq=seq, frames=frames, scans=len(scans), missing_scans=missing, oxts_frames=oxts_frames,
        has_calib=calib_ok, label_rows=0 if labels is None else len(labels), tracks=tracks,
        class_rows=class_rows, class_tracks=class_tracks, boxes_checked=checked,
        boxes_with_points=with_points,
    )


def seqmap_paths(root: TrackingRoot) -> list[Path]:
    """TrackEval seqmaps (``evaluate_tracking.seqmap*``) in the root folder and, if nested, its subset."""
    folders = [root.path] + ([root.base] if root.base != root.path else [])
    return [p for folder in folders for p in sorted(folder.glob("evaluate_tracking.seqmap*")) if p.is_file()]


def _check_seqmaps(root: TrackingRoot, frames: dict[str, int], problems: list[Problem]) -> None:
    """Each seqmap must parse and list sequences of the root with their frame counts."""
    for path in seqmap_paths(root):
        try:
            seqmap = read_seqmap(path)
        except DftInputError as e:
            problems.append(Problem("error", e.path, e.message, e.line))
            continue
        linenos = read_rows(path)[1]
        for lineno, (seq, n) in zip(linenos, seqmap.items(), strict=True):
            if seq not in frames:
                problems.append(Problem("mismatch", path, f"sequence {seq} is not in the root", lineno))
            elif n != frames[seq]:
                msg = f"sequence {seq}: {n} frames, the root has {frames[seq]}"
                problems.append(Problem("mismatch", path, msg, lineno))


def validate_tracking_root(
    root: TrackingRoot, on_sequence: Callable[[str], None] | None = None, box_check_frames: int = 10
) -> RootReport:
    """Check every sequence of a root: malformed files (errors; every scan is read in full for NaN or inf
    values), parts that disagree (mismatches: a label frame beyond the scans or the oxts, a missing
    calibration, a track changing type, fewer than half the labelled boxes of ``box_check_frames`` frames a
    sequence (0: none, < 0: all) holding any scan point, seqmaps naming absent sequences or other frame
    counts) and missing scans (notes). ``on_sequence`` is called after each sequence."""
    problems: list[Problem] = []
    for part, digits, suffix in (("label_02", 4, ".txt"), ("calib", 4, ".txt"), ("oxts", 4, ".txt")):
        folder = root.base / part
        if folder.is_dir():
            good = set(numbered_names(folder, digits, suffix))
            for e in sorted(folder.iterdir()):
                if e.suffix == suffix and e.stem not in good:
                    problems.append(Problem("note", e, "ignored: not a 4-digit sequence name"))
    summaries = []
    for seq in root.sequences():
        summaries.append(_validate_sequence(root, seq, problems, box_check_frames))
        if on_sequence is not None:
            on_sequence(seq)
    if not summaries:
        problems.append(Problem("mismatch", root.base, "no sequences found"))
    _check_seqmaps(root, {s.seq: s.frames for s in summaries}, problems)
    return RootReport(root=root.path, base=root.base, nested=root.nested, sequences=tuple(summaries),
                      problems=tuple(problems))


@dataclass(frozen=True)
class ObjectReport(_ProblemReport):
    """The summary and the problems of an object root."""

    root: Path
    base: Path
    nested: bool
    frames: int
    scans: int
    label_files: int
    calib_files: int
    label_rows: int
    class_rows: dict[str, int]
    boxes_checked: int
    boxes_with_points: int
    problems: tuple[Problem, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "root": str(self.root), "layout": "nested" if self.nested else "flat", "frames": self.frames,
            "scans": self.scans, "label_files": self.label_files, "calib_files": self.calib_files,
            "label_rows": self.label_rows, "class_rows": self.class_rows, "boxes_checked": self.boxes_checked,
            "boxes_with_points": self.boxes_with_points, **self._problems_json(),
        }


def validate_object_root(
    root: ObjectRoot, on_frame: Callable[[int], None] | None = None, box_check_frames: int = 10
) -> ObjectReport:
    """Check an object root: malformed labels / calibrations / scans (errors; every scan is read in full for
    NaN or inf values), labels without a scan or a calibration (mismatches), and on ``box_check_frames``
    evenly spread labelled frames (0: none, < 0: all) that at least half the labelled boxes hold a scan
    point. ``on_frame`` is called after each frame."""
    problems: list[Problem] = []
    frames = root.frames()
    scans = set(int(s) for s in numbered_names(root.base / "velodyne", 6, ".bin"))
    label_frames = set(int(s) for s in numbered_names(root.base / "label_2", 6, ".txt"))
    calib_frames = set(int(s) for s in numbered_names(root.base / "calib", 6, ".txt"))
    labels: dict[int, pd.DataFrame] = {}
    calibs: dict[int, Calib] = {}
    for f in frames:
        if f in label_frames:
            try:
                labels[f] = root.labels(f)
            except DftInputError as e:
                problems.append(Problem("error", e.path, e.message, e.line))
            if f not in calib_frames:
                problems.append(Problem("mismatch", root.calib_path(f), "calibration missing"))
            if f not in scans:
                problems.append(Problem("mismatch", root.velodyne_path(f), "scan missing"))
        if f in calib_frames:
            try:
                calibs[f] = root.calib(f)
            except DftInputError as e:
                problems.append(Problem("error", e.path, e.message, e.line))
        if f in scans:
            _check_scan(root.velodyne_path(f), problems)
        if on_frame is not None:
            on_frame(f)
    checked = with_points = 0
    for f in _spread([f for f in sorted(labels) if f in calibs and f in scans], box_check_frames):
        objects = labels[f][labels[f]["type"] != "DontCare"]
        try:
            pts = root.read_scan(f)
        except DftInputError:  # reported as malformed already
            continue
        checked += len(objects)
        with_points += _boxes_with_points(pts, labels_to_lidar_boxes(objects, calibs[f]))
    if checked and with_points < MIN_BOXES_WITH_POINTS * checked:
        problems.append(Problem(
            "mismatch", root.base / "label_2",
            f"only {with_points} of {checked} labelled boxes hold any scan point: labels, scans and "
            "calibration disagree",
        ))
    rows = pd.concat(list(labels.values())) if labels else pd.DataFrame({"type": pd.Series(dtype=str)})
    if not frames:
        problems.append(Problem("mismatch", root.base, "no frames found"))
    return ObjectReport(
        root=root.path, base=root.base, nested=root.nested, frames=len(frames), scans=len(scans),
        label_files=len(label_frames), calib_files=len(calib_frames), label_rows=len(rows),
        class_rows={str(k): int(v) for k, v in rows["type"].value_counts().sort_index().items()},
        boxes_checked=checked, boxes_with_points=with_points, problems=tuple(problems),
    )
