"""Detection files read into per-frame lidar detections.

Layouts of a detections folder DETS:
- one file per sequence, ``DETS/SSSS.txt`` (or TrackEval's ``DETS/data/SSSS.txt``), in KITTI tracking
  results (18 columns) or AB3DMOT's comma-separated format; the format is told by the file's first
  non-empty line (commas -> AB3DMOT);
- AB3DMOT's per-class folders as released, ``DETS/<detector>_<Class>_<split>/SSSS.txt`` with Class one of
  Car, Pedestrian, Cyclist (e.g. ``pointrcnn_Car_val/0001.txt``); the classes of one sequence are read
  and concatenated. A class folder without the sequence's file counts as no detections of that class.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from dft_bench.records import Detections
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
    """Per-frame lidar detections (boxes (M, 7), scores, classes, the image boxes and alpha of the file)
    of label rows with scores."""
    if len(df) == 0:
        return {}
    boxes = labels_to_lidar_boxes(df, calib)
    frames = df["frame"].to_numpy(np.int64)
    scores = df["score"].to_numpy(np.float64)
    classes = df["type"].to_numpy(np.str_)
    boxes_2d = df[["x1", "y1", "x2", "y2"]].to_numpy(np.float64)
    alpha = df["alpha"].to_numpy(np.float64)
    order = np.argsort(frames, kind="stable")
    uniq, starts = np.unique(frames[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    out = {}
    for f, a, b in zip(uniq, starts, ends, strict=True):
        o = order[a:b]
        out[int(f)] = Detections(boxes[o], scores[o], classes[o], boxes_2d[o], alpha[o])
    return out


_CLASS_FOLDER = re.compile(r"^(?P<detector>.+)_(?P<cls>Car|Pedestrian|Cyclist)_(?P<split>[^_]+)$")


def per_class_folders(dets_dir: str | Path) -> list[Path]:
    """AB3DMOT's per-class folders ``<detector>_<Class>_<split>`` under ``dets_dir`` (sorted), or [] when
    the folder has another layout. More than one detector or split is ambiguous and refused."""
    d = Path(dets_dir)
    if not d.is_dir():
        return []
    found = sorted(p for p in d.iterdir() if p.is_dir() and _CLASS_FOLDER.match(p.name))
    sets = sorted({(m["detector"], m["split"]) for p in found if (m := _CLASS_FOLDER.match(p.name))})
    if len(sets) > 1:
        names = ", ".join(f"{det}_<Class>_{split}" for det, split in sets)
        raise DftInputError(d, f"several per-class detection sets ({names}); give a folder with one of them")
    return found


def sequence_detection_paths(dets_dir: str | Path, seq: str) -> list[Path]:
    """The files holding sequence ``seq``'s detections: ``[DETS/SSSS.txt]`` (or ``DETS/data/SSSS.txt``),
    or, for AB3DMOT's per-class layout, each class folder's ``SSSS.txt`` that exists."""
    classes = per_class_folders(dets_dir)
    if classes:
        return [p for c in classes if (p := c / f"{seq}.txt").is_file()]
    d = Path(dets_dir)
    direct = d / f"{seq}.txt"
    nested = d / "data" / f"{seq}.txt"
    return [nested if not direct.is_file() and nested.is_file() else direct]


def sequence_detection_path(dets_dir: str | Path, seq: str) -> Path:
    """``DETS/SSSS.txt``; also accepts TrackEval's ``DETS/data/SSSS.txt``. For the per-class layout, the
    first class file of the sequence (or the Car folder's path when there is none)."""
    paths = sequence_detection_paths(dets_dir, seq)
    if paths:
        return paths[0]
    return per_class_folders(dets_dir)[0] / f"{seq}.txt"


def has_sequence_detections(dets_dir: str | Path, seq: str) -> bool:
    """Whether ``dets_dir`` holds a detection file of ``seq`` (in any layout)."""
    return any(p.is_file() for p in sequence_detection_paths(dets_dir, seq))


def detection_sequences(dets_dir: str | Path) -> list[str]:
    """The sequences (``SSSS``) that ``dets_dir`` holds detection files for, sorted."""
    d = Path(dets_dir)
    folders = per_class_folders(d) or [d, d / "data"]
    names = {p.stem for f in folders if f.is_dir() for p in f.glob("*.txt")}
    return sorted(n for n in names if re.fullmatch(r"\d{4}", n))


def read_sequence_detection_rows(dets_dir: str | Path, seq: str) -> pd.DataFrame:
    """Detections of sequence ``seq`` as label rows with scores (camera frame), from any layout; rows keep
    the order of their files (class folders in name order), frames as written."""
    paths = sequence_detection_paths(dets_dir, seq)
    if not paths or not any(p.is_file() for p in paths):
        missing = paths[0] if paths else sequence_detection_path(dets_dir, seq)
        raise DftInputError(missing, "detection file missing")
    frames = [read_detection_file(p) for p in paths]
    if len(frames) == 1:
        return frames[0]
    return pd.concat(frames, ignore_index=True)


def load_sequence_detections(dets_dir: str | Path, seq: str, calib: Calib) -> dict[int, Detections]:
    """The detections of sequence ``seq`` under ``dets_dir`` (any layout) in the lidar frame, by frame."""
    return detections_by_frame(read_sequence_detection_rows(dets_dir, seq), calib)
