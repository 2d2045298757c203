"""Detections matched to the ground truth, per frame and class: the input of the fit and of the realism
report.

Rule (per frame, per class C of Car / Pedestrian / Cyclist; lidar frame, BEV centre distance):
1. Hungarian assignment of C's detections to C's labelled objects, pairs farther apart than the class gate
   (:data:`GATES`) forbidden: matched detections are true positives, unmatched objects are misses;
2. the detections left are assigned the same way to C's neighbour types (:data:`NEIGHBOURS`: Van for Car,
   Person (sitting) for Pedestrian, as KITTI's evaluation treats them): those are "neighbour" detections,
   neither true nor false in the fit's sense;
3. the rest are false positives.
DontCare rows are no objects. Truncation and occlusion are kept as they are (the fit uses them as covariates).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.detections.sources import DETECTED_CLASSES, read_sequence_detection_rows
from dft_data.kitti import Calib, TrackingRoot, labels_to_lidar_boxes

#: Largest BEV centre distance (m) of a match, per class.
GATES = {"Car": 2.0, "Pedestrian": 1.0, "Cyclist": 1.5}
#: Ground-truth types whose detections are neither true nor false, per detected class.
NEIGHBOURS: dict[str, tuple[str, ...]] = {"Car": ("Van",), "Pedestrian": ("Person",), "Cyclist": ()}

FP, TP, NEIGHBOUR = 0, 1, 2


def assign(a_xy: NDArray[np.float64], b_xy: NDArray[np.float64], gate: float) -> tuple[NDArray, NDArray]:
    """Minimum-cost one-to-one pairs (ia, ib) of BEV points a (N, 2) and b (M, 2) at distance <= gate."""
    if len(a_xy) == 0 or len(b_xy) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    d = np.linalg.norm(a_xy[:, None, :] - b_xy[None, :, :], axis=2)
    cost = np.where(d <= gate, d, 1e6)
    ia, ib = linear_sum_assignment(cost)
    ok = d[ia, ib] <= gate
    return ia[ok].astype(np.int64), ib[ok].astype(np.int64)


@dataclass(frozen=True)
class ClassMatch:
    """One class of one sequence, matched.

    gt: the class's labelled rows (frame, track_id, truncated, occluded, ...) with lidar ``boxes`` (M, 7) and
    ``gt_det`` (M,) the index of the matched detection or -1; neighbours: the neighbour types' rows likewise
    (``nb_boxes``, ``nb_det``); dets: the class's detections (frame, score, ...) with ``det_boxes`` (K, 7),
    ``status`` (K,) FP / TP / NEIGHBOUR and ``det_gt`` (K,) the matched row of gt (TP) or of neighbours
    (NEIGHBOUR), else -1.
    """

    cls: str
    gt: pd.DataFrame
    boxes: NDArray[np.float64]
    gt_det: NDArray[np.int64]
    neighbours: pd.DataFrame
    nb_boxes: NDArray[np.float64]
    nb_det: NDArray[np.int64]
    dets: pd.DataFrame
    det_boxes: NDArray[np.float64]
    status: NDArray[np.int64]
    det_gt: NDArray[np.int64]


def _frame_index(frames: NDArray[np.int64]) -> dict[int, NDArray[np.int64]]:
    if len(frames) == 0:
        return {}
    order = np.argsort(frames, kind="stable")
    uniq, starts = np.unique(frames[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    return {int(f): order[a:b] for f, a, b in zip(uniq, starts, ends, strict=True)}


def _boxes(df: pd.DataFrame, calib: Calib) -> NDArray[np.float64]:
    return labels_to_lidar_boxes(df, calib) if len(df) else np.zeros((0, 7))


def match_class(labels: pd.DataFrame, dets: pd.DataFrame, calib: Calib, cls: str) -> ClassMatch:
    """Match one class's detections (label rows with scores, camera frame) to the labels (module rule)."""
    gt = labels[labels["type"] == cls].reset_index(drop=True)
    nb = labels[labels["type"].isin(NEIGHBOURS[cls])].reset_index(drop=True)
    dt = dets[dets["type"] == cls].reset_index(drop=True)
    gb, nbb, db = _boxes(gt, calib), _boxes(nb, calib), _boxes(dt, calib)
    gt_det = np.full(len(gt), -1, dtype=np.int64)
    nb_det = np.full(len(nb), -1, dtype=np.int64)
    status = np.full(len(dt), FP, dtype=np.int64)
    det_gt = np.full(len(dt), -1, dtype=np.int64)
    g_frames = _frame_index(gt["frame"].to_numpy(np.int64))
    n_frames = _frame_index(nb["frame"].to_numpy(np.int64))
    empty = np.zeros(0, dtype=np.int64)
    gate = GATES[cls]
    for f, d_rows in _frame_index(dt["frame"].to_numpy(np.int64)).items():
        g_rows = g_frames.get(f, empty)
        ig, idt = assign(gb[g_rows, :2], db[d_rows, :2], gate)
        gt_det[g_rows[ig]] = d_rows[idt]
        status[d_rows[idt]] = TP
        det_gt[d_rows[idt]] = g_rows[ig]
        left = d_rows[status[d_rows] == FP]
        n_rows = n_frames.get(f, empty)
        inb, idt = assign(nbb[n_rows, :2], db[left, :2], gate)
        nb_det[n_rows[inb]] = left[idt]
        status[left[idt]] = NEIGHBOUR
        det_gt[left[idt]] = n_rows[inb]
    return ClassMatch(cls, gt, gb, gt_det, nb, nbb, nb_det, dt, db, status, det_gt)


@dataclass(frozen=True)
class SequenceMatch:
    """Every detected class of one sequence matched, with all labelled objects (not DontCare) of the
    sequence (``objects`` rows, ``object_boxes`` (N, 7) lidar) for placing false positives."""

    seq: str
    num_frames: int
    classes: dict[str, ClassMatch]
    objects: pd.DataFrame
    object_boxes: NDArray[np.float64]


def match_sequence(root: TrackingRoot, dets_dir: str | Path, seq: str) -> SequenceMatch:
    """Labels of ``seq`` in ``root`` matched to the detections of ``seq`` in ``dets_dir`` (any layout)."""
    calib = root.calib(seq)
    labels = root.labels(seq)
    labels = labels[labels["type"] != "DontCare"].reset_index(drop=True)
    dets = read_sequence_detection_rows(dets_dir, seq)
    classes = {c: match_class(labels, dets, calib, c) for c in DETECTED_CLASSES}
    return SequenceMatch(seq, root.num_frames(seq), classes, labels, _boxes(labels, calib))
