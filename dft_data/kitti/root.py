"""KITTI tracking and object dataset roots.

Tracking layout: ``ROOT/{training,testing}/{velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt,
oxts/SSSS.txt}``. A flat root with those folders directly under ``ROOT`` (such as a label-only copy with
just ``label_02`` and ``calib``) is accepted too; the subset then plays no part. Any part may be missing:
a sequence is any 4-digit name found in one of the folders, and frames without a scan are reported by
:meth:`TrackingRoot.missing_scans`, never a crash.

Object layout: ``ROOT/training/{velodyne,label_2,calib}/NNNNNN.*`` (or those folders directly under ROOT).

Checking a whole root (for ``dft info``) is :mod:`dft_data.kitti.validate`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.kitti.calib import Calib, read_calib
from dft_data.kitti.labels import read_object_labels, read_tracking_labels
from dft_data.kitti.oxts import lidar_poses, read_oxts
from dft_data.kitti.velodyne import read_velodyne

TRACKING_PARTS = ("velodyne", "label_02", "calib", "oxts")
OBJECT_PARTS = ("velodyne", "label_2", "calib")


def _find_base(path: Path, subset: str, parts: tuple[str, ...], what: str) -> tuple[Path, bool]:
    """The folder holding ``parts``: ``path/subset`` (nested) or ``path`` itself (flat)."""
    if not path.is_dir():
        raise DftInputError(path, f"{what} root is not a directory")
    nested = path / subset
    if any((nested / p).is_dir() for p in parts):
        return nested, True
    if any((path / p).is_dir() for p in parts):
        return path, False
    raise DftInputError(path, f"not a {what} root: none of {', '.join(parts)} under it or under {subset}/")


def numbered_names(folder: Path, digits: int, suffix: str, dirs: bool = False) -> list[str]:
    """Sorted names (without suffix) of the ``digits``-digit entries of a folder; [] if it is absent."""
    if not folder.is_dir():
        return []
    out = []
    with os.scandir(folder) as it:
        for e in it:
            stem = e.name[: -len(suffix)] if suffix and e.name.endswith(suffix) else e.name
            if len(stem) == digits and stem.isdigit() and (e.is_dir() if dirs else e.name.endswith(suffix)):
                out.append(stem)
    return sorted(out)


class TrackingRoot:
    """A KITTI tracking root (nested or flat layout). Sequences are 4-digit strings, frames ints."""

    def __init__(self, path: str | Path, subset: str = "training") -> None:
        self.path = Path(path)
        self.subset = subset
        self.base, self.nested = _find_base(self.path, subset, TRACKING_PARTS, "KITTI tracking")
        self._labels: dict[str, pd.DataFrame] = {}
        self._oxts: dict[str, NDArray[np.float64]] = {}

    def __repr__(self) -> str:
        return f"TrackingRoot({str(self.path)!r}, subset={self.subset!r})"

    def sequences(self) -> list[str]:
        """Every sequence with labels, a calibration, oxts or a velodyne folder."""
        names = set(numbered_names(self.base / "label_02", 4, ".txt"))
        names.update(numbered_names(self.base / "calib", 4, ".txt"))
        names.update(numbered_names(self.base / "oxts", 4, ".txt"))
        names.update(numbered_names(self.base / "velodyne", 4, "", dirs=True))
        return sorted(names)

    def label_path(self, seq: str) -> Path:
        return self.base / "label_02" / f"{seq}.txt"

    def calib_path(self, seq: str) -> Path:
        return self.base / "calib" / f"{seq}.txt"

    def oxts_path(self, seq: str) -> Path:
        return self.base / "oxts" / f"{seq}.txt"

    def velodyne_dir(self, seq: str) -> Path:
        return self.base / "velodyne" / seq

    def velodyne_path(self, seq: str, frame: int) -> Path:
        return self.velodyne_dir(seq) / f"{frame:06d}.bin"

    def has_labels(self, seq: str) -> bool:
        return self.label_path(seq).is_file()

    def has_calib(self, seq: str) -> bool:
        return self.calib_path(seq).is_file()

    def has_oxts(self, seq: str) -> bool:
        return self.oxts_path(seq).is_file()

    def has_scans(self, seq: str) -> bool:
        return self.velodyne_dir(seq).is_dir()

    def labels(self, seq: str) -> pd.DataFrame:
        """The sequence's ``label_02`` rows (:func:`read_tracking_labels`); parsed once, a copy returned."""
        if seq not in self._labels:
            path = self.label_path(seq)
            if not path.is_file():
                raise DftInputError(path, "label file missing")
            self._labels[seq] = read_tracking_labels(path)
        return self._labels[seq].copy()

    def calib(self, seq: str) -> Calib:
        return read_calib(self.calib_path(seq))

    def oxts(self, seq: str) -> NDArray[np.float64]:
        """(F, 30) oxts rows; parsed once, a copy returned."""
        if seq not in self._oxts:
            self._oxts[seq] = read_oxts(self.oxts_path(seq))
        return self._oxts[seq].copy()

    def scan_frames(self, seq: str) -> list[int]:
        """Frames that have a ``.bin`` scan, sorted."""
        return [int(s) for s in numbered_names(self.velodyne_dir(seq), 6, ".bin")]

    def scan_pairs(self, seq: str, stride: int = 1) -> list[int]:
        """Frames t-1, ascending, whose pair (t-1, t-1 + ``stride``) has both scans."""
        frames = self.scan_frames(seq)
        have = set(frames)
        return [f for f in frames if f + stride in have]

    def num_frames(self, seq: str) -> int:
        """Frames of the sequence: the most of the oxts line count, the last labelled frame + 1 and the last
        scan + 1 (0 when the sequence has none of them)."""
        n = 0
        if self.has_oxts(seq):
            n = len(self.oxts(seq))
        if self.has_labels(seq):
            frames = self.labels(seq)["frame"]
            n = max(n, int(frames.max()) + 1 if len(frames) else 0)
        scans = self.scan_frames(seq)
        if scans:
            n = max(n, scans[-1] + 1)
        return n

    def missing_scans(self, seq: str) -> list[int]:
        """Frames below :meth:`num_frames` without a scan, for a sequence that has a velodyne folder."""
        if not self.has_scans(seq):
            return []
        have = set(self.scan_frames(seq))
        return [f for f in range(self.num_frames(seq)) if f not in have]

    def read_scan(self, seq: str, frame: int) -> NDArray[np.float32]:
        """(N, 4) float32 scan, memory-mapped; a missing one raises :class:`DftInputError`."""
        path = self.velodyne_path(seq, frame)
        if not path.is_file():
            raise DftInputError(path, f"no scan for sequence {seq} frame {frame}")
        return read_velodyne(path)

    def lidar_poses(self, seq: str) -> NDArray[np.float64] | None:
        """``world_from_lidar`` (F, 4, 4) from oxts and calib, or None without oxts."""
        if not self.has_oxts(seq):
            return None
        return lidar_poses(self.oxts(seq), self.calib(seq))


class ObjectRoot:
    """A KITTI object (3D detection) root; frames are ints (``000123`` -> 123)."""

    def __init__(self, path: str | Path, subset: str = "training") -> None:
        self.path = Path(path)
        self.subset = subset
        self.base, self.nested = _find_base(self.path, subset, OBJECT_PARTS, "KITTI object")

    def __repr__(self) -> str:
        return f"ObjectRoot({str(self.path)!r}, subset={self.subset!r})"

    def frames(self) -> list[int]:
        """Every frame with a scan, labels or a calibration."""
        names = set(numbered_names(self.base / "velodyne", 6, ".bin"))
        names.update(numbered_names(self.base / "label_2", 6, ".txt"))
        names.update(numbered_names(self.base / "calib", 6, ".txt"))
        return sorted(int(n) for n in names)

    def velodyne_path(self, frame: int) -> Path:
        return self.base / "velodyne" / f"{frame:06d}.bin"

    def label_path(self, frame: int) -> Path:
        return self.base / "label_2" / f"{frame:06d}.txt"

    def calib_path(self, frame: int) -> Path:
        return self.base / "calib" / f"{frame:06d}.txt"

    def read_scan(self, frame: int) -> NDArray[np.float32]:
        """(N, 4) float32 scan, memory-mapped."""
        return read_velodyne(self.velodyne_path(frame))

    def labels(self, frame: int) -> pd.DataFrame:
        """The frame's ``label_2`` rows (see :func:`read_object_labels`)."""
        path = self.label_path(frame)
        if not path.is_file():
            raise DftInputError(path, "label file missing")
        return read_object_labels(path)

    def calib(self, frame: int) -> Calib:
        return read_calib(self.calib_path(frame))
