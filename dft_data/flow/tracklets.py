"""Per-frame lidar boxes of a sequence's tracklets, split into the labelled classes and the rest."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import TRACKING_TYPES, labels_to_lidar_boxes

#: The default labelled classes: every KITTI tracking type but DontCare.
DEFAULT_CLASSES: tuple[str, ...] = tuple(t for t in TRACKING_TYPES if t != "DontCare")


@dataclass(frozen=True)
class FrameBoxes:
    """The boxes of one frame. boxes: (M, 7) lidar frame; track_ids: (M,) int64; classes: (M,) str."""

    boxes: NDArray[np.float64]
    track_ids: NDArray[np.int64]
    classes: NDArray[np.str_]

    @staticmethod
    def empty() -> FrameBoxes:
        return FrameBoxes(np.zeros((0, 7)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype="<U10"))


@dataclass(frozen=True)
class SequenceBoxes:
    """Boxes by frame of one sequence: ``selected`` (the labelled classes) and ``excluded`` (other types)."""

    selected: dict[int, FrameBoxes] = field(default_factory=dict)
    excluded: dict[int, FrameBoxes] = field(default_factory=dict)

    def at(self, frame: int) -> FrameBoxes:
        return self.selected.get(frame, FrameBoxes.empty())

    def excluded_at(self, frame: int) -> FrameBoxes:
        return self.excluded.get(frame, FrameBoxes.empty())


def resolve_classes(classes: Sequence[str] | None) -> tuple[str, ...]:
    """KITTI type names from user spellings (case-insensitive, 'car' -> 'Car'); None gives the default.

    Raises ValueError naming an unknown type or DontCare.
    """
    if classes is None:
        return DEFAULT_CLASSES
    by_lower = {t.lower(): t for t in DEFAULT_CLASSES}
    out: list[str] = []
    for c in classes:
        name = by_lower.get(c.strip().lower())
        if name is None:
            raise ValueError(f"unknown class {c!r}; expected some of {', '.join(DEFAULT_CLASSES)}")
        if name not in out:
            out.append(name)
    return tuple(sorted(out, key=DEFAULT_CLASSES.index))


def _by_frame(
    frames: NDArray[np.int64], ids: NDArray[np.int64], types: NDArray[np.str_], boxes: NDArray[np.float64]
) -> dict[int, FrameBoxes]:
    out: dict[int, FrameBoxes] = {}
    order = np.argsort(frames, kind="stable")
    bounds = np.flatnonzero(np.diff(frames[order])) + 1
    for rows in np.split(order, bounds) if len(order) else []:
        out[int(frames[rows[0]])] = FrameBoxes(boxes[rows], ids[rows], types[rows])
    return out


def sequence_boxes(
    labels: pd.DataFrame, calib: Calib, classes: Sequence[str], label_path: Path
) -> SequenceBoxes:
    """Split a sequence's label rows (``read_tracking_labels``) into per-frame lidar boxes.

    Rows of ``classes`` are ``selected``; other types except DontCare are ``excluded`` (their points get
    no object label). An object row without a track id (< 0) is a :class:`DftInputError` naming the file
    (the label reader already refuses a track id twice in one frame). The columns are read out once and
    split as arrays (a DataFrame's mask and take cost more than the rest of a sequence's planning).
    """
    types = labels["type"].to_numpy(str)
    objects = types != "DontCare"
    types = types[objects]
    frames = labels["frame"].to_numpy(np.int64)[objects]
    ids = labels["track_id"].to_numpy(np.int64)[objects]
    untracked = np.flatnonzero(ids < 0)
    if len(untracked):
        i = int(untracked[0])
        raise DftInputError(label_path, f"{types[i]} in frame {frames[i]} has no track id "
                            f"({ids[i]}): flow labels need every object tracked")
    boxes = labels_to_lidar_boxes(labels, calib)[objects]  # DontCare's dummy boxes are dropped here
    chosen = np.isin(types, list(classes))
    return SequenceBoxes(
        selected=_by_frame(frames[chosen], ids[chosen], types[chosen], boxes[chosen]),
        excluded=_by_frame(frames[~chosen], ids[~chosen], types[~chosen], boxes[~chosen]),
    )
