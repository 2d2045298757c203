"""Detection files read into per-frame lidar detections: KITTI tracking result files (18 columns) and
AB3DMOT's comma-separated files, one file per sequence ``DETS/SSSS.txt``; the format is told by the
file's first non-empty line (commas -> AB3DMOT)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dft_bench.trackers.common import Detections
from dft_data.errors import DftInputError
from dft_data.kitti import Calib, labels_to_lidar_boxes, read_ab3dmot_detections, read_tracking_labels

#: The classes detections are kept for (the detectors' and AB3DMOT's three).
DETECTED_CLASSES = ("Car", "Pedestrian", "Cyclist")


def detection_format(path: str | Path) -> str:
    """``ab3dmot`` when the first non-empty line has commas, else ``kitti``."""
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.strip():
                return "ab3dmot" if "," in line else "kitti"
    return "kitti"


def read_detection_file(path: str | Path) -> pd.DataFrame:
    """Detections of one sequence as label rows (``frame type ... ry score``, camera frame), any format.

    KITTI result files must have the 18th column (score); DontCare rows are dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise DftInputError(path, "detection file missing")
    if detection_format(path) == "ab3dmot":
        df = read_ab3dmot_detections(path)
        df = df.assign(track_id=np.int64(-1), truncated=0.0, occluded=np.int64(0))
    else:
        df = read_tracking_labels(path)
        if len(df) and "score" not in df.columns:
            raise DftInputError(path, "detections need the 18th column (score); this reads as ground truth")
        if "score" not in df.columns:
            df = df.assign(score=np.zeros(0))
    return df[df["type"] != "DontCare"].reset_index(drop=True)


def detections_by_frame(df: pd.DataFrame, calib: Calib) -> dict[int, Detections]:
    """Per-frame lidar detections (boxes (M, 7), scores, classes) of label rows with scores."""
    if len(df) == 0:
        return {}
    boxes = labels_to_lidar_boxes(df, calib)
    frames = df["frame"].to_numpy(np.int64)
    scores = df["score"].to_numpy(np.float64)
    classes = df["type"].to_numpy(np.str_)
    order = np.argsort(frames, kind="stable")
    uniq, starts = np.unique(frames[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    return {
        int(f): Detections(boxes[order[a:b]], scores[order[a:b]], classes[order[a:b]])
        for f, a, b in zip(uniq, starts, ends, strict=True)
    }


def sequence_detection_path(dets_dir: str | Path, seq: str) -> Path:
    """``DETS/SSSS.txt``; also accepts TrackEval's ``DETS/data/SSSS.txt``."""
    d = Path(dets_dir)
    direct = d / f"{seq}.txt"
    nested = d / "data" / f"{seq}.txt"
    return nested if not direct.is_file() and nested.is_file() else direct


def load_sequence_detections(dets_dir: str | Path, seq: str, calib: Calib) -> dict[int, Detections]:
    """The detections of sequence ``seq`` under ``dets_dir`` in the lidar frame, by frame."""
    return detections_by_frame(read_detection_file(sequence_detection_path(dets_dir, seq)), calib)
