"""Scoring the joint model on frame pairs: in-box flow EPE3D (beside the ``icp`` flow source) and detection
average precision by rotated BEV IoU.

Ground truth: objects of frame t-1 whose box centre lies inside the model's point range; in-box points are
those of such boxes with a valid flow label (their track has a box at t). Detection AP per class follows
KITTI's R40 protocol (precision interpolated at 40 recall levels) with greedy matching by score, at KITTI's
BEV IoU thresholds (car 0.7, pedestrian and cyclist 0.5) and at looser ones (0.5 / 0.25 / 0.25); ground
truth with fewer than ``min_points`` points is "don't care" (a detection on it is neither TP nor FP).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dft_bench.model.api import ModelRunner
from dft_bench.model.config import CLASSES
from dft_bench.model.data import RootPairs
from dft_bench.records import Detections, FlowSource, FrameInput
from dft_data.flow.constants import DEFAULT_BOX_MARGIN
from dft_data.flow.pairs import FramePair
from dft_data.geometry import bev_iou, points_in_boxes

AP_IOU: dict[str, float] = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
"""BEV IoU thresholds of a true positive per class: KITTI's (moderate BEV benchmark)."""
AP_IOU_LOOSE: dict[str, float] = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
"""Looser thresholds, reported beside KITTI's (KITTI's 'easy' overlap for cars, half that for the others)."""


def average_precision(
    scores: NDArray[np.floating], is_tp: NDArray[np.bool_], num_gt: int, levels: int = 40
) -> float:
    """KITTI R40 AP of detections with scores (D,) and true-positive flags (D,) against ``num_gt``
    objects: the mean over recall r = 1/levels .. 1 of the best precision at recall >= r."""
    if num_gt == 0:
        return float("nan")
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tp = np.asarray(is_tp, dtype=bool)[order]
    ctp = np.cumsum(tp)
    recall = ctp / num_gt
    precision = ctp / np.arange(1, tp.shape[0] + 1)
    out = 0.0
    for r in np.arange(1, levels + 1) / levels:
        ok = recall >= r - 1e-12
        out += float(precision[ok].max()) if ok.any() else 0.0
    return out / levels


def match_frame(
    det_boxes: NDArray[np.floating],
    det_scores: NDArray[np.floating],
    gt_boxes: NDArray[np.floating],
    gt_care: NDArray[np.bool_],
    iou_threshold: float,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Greedy matching of one frame's detections (D, 7), in descending score, each to the unmatched
    ground-truth box (G, 7) of highest BEV IoU >= threshold. Returns (true positive (D,), counted (D,)):
    a detection matched to a don't-care box (``gt_care`` False) is not counted."""
    d = det_boxes.shape[0]
    tp, counted = np.zeros(d, dtype=bool), np.ones(d, dtype=bool)
    if d == 0 or gt_boxes.shape[0] == 0:
        return tp, counted
    iou = bev_iou(det_boxes, gt_boxes)
    taken = np.zeros(gt_boxes.shape[0], dtype=bool)
    for i in np.argsort(-np.asarray(det_scores), kind="stable"):
        cand = np.where(taken, -1.0, iou[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold:
            taken[j] = True
            if gt_care[j]:
                tp[i] = True
            else:
                counted[i] = False
    return tp, counted


@dataclass
class _ApAccumulator:
    thresholds: dict[str, float]
    scores: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in CLASSES})
    tps: dict[str, list[bool]] = field(default_factory=lambda: {c: [] for c in CLASSES})
    num_gt: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CLASSES, 0))

    def add(self, det: Detections, gt_boxes: NDArray, gt_classes: NDArray, gt_care: NDArray) -> None:
        for c in CLASSES:
            dm, gm = det.classes == c, gt_classes == c
            tp, counted = match_frame(det.boxes[dm], det.scores[dm], gt_boxes[gm], gt_care[gm],
                                       self.thresholds[c])
            self.scores[c].extend(det.scores[dm][counted].tolist())
            self.tps[c].extend(tp[counted].tolist())
            self.num_gt[c] += int(gt_care[gm].sum())

    def ap(self) -> dict[str, float]:
        return {
            c: average_precision(np.array(self.scores[c]), np.array(self.tps[c]), self.num_gt[c])
            for c in CLASSES
        }


def _in_range(boxes: NDArray[np.float64], point_range: Sequence[float]) -> NDArray[np.bool_]:
    lo, hi = np.asarray(point_range[:3]), np.asarray(point_range[3:])
    return np.all((boxes[:, :3] >= lo) & (boxes[:, :3] < hi), axis=1)


def _finite(v: float) -> float | None:
    return None if np.isnan(v) else float(v)


@dataclass(frozen=True)
class ModelScores:
    """EPE3D (m) over in-box points for the model and the icp source, AP (R40, fraction) per class at
    :data:`AP_IOU` and at :data:`AP_IOU_LOOSE`, the number of pairs and in-box points, and the model's mean
    inference time per pair (s)."""

    epe_model: float
    epe_icp: float
    ap: dict[str, float]
    ap_loose: dict[str, float]
    pairs: int
    inbox_points: int
    seconds_per_pair: float

    def to_dict(self) -> dict[str, object]:
        """JSON-ready; NaN (nothing to score) becomes null."""
        return {
            "epe3d_inbox_model_m": _finite(self.epe_model),
            "epe3d_inbox_icp_m": _finite(self.epe_icp),
            "ap_r40_percent": {c: _finite(100.0 * v) for c, v in self.ap.items()},
            "ap_bev_iou": AP_IOU,
            "ap_r40_percent_loose": {c: _finite(100.0 * v) for c, v in self.ap_loose.items()},
            "ap_bev_iou_loose": AP_IOU_LOOSE,
            "pairs": self.pairs,
            "inbox_points": self.inbox_points,
            "seconds_per_pair": self.seconds_per_pair,
        }


def evaluate_pairs(
    runner: ModelRunner,
    pairs: RootPairs,
    indices: Sequence[int] | None = None,
    icp: FlowSource | None = None,
    min_points: int = 5,
    progress: Callable[[int, int], None] | None = None,
) -> ModelScores:
    """Score the runner on pairs of ``pairs`` (all by default); see the module docstring. ``icp``: the
    flow source scored beside the model (``dft_bench.trackers.IcpFlow()``; None: not scored). ``progress``
    is called with (pairs done, pairs) after each pair."""
    idx = list(range(len(pairs))) if indices is None else list(indices)
    accs = (_ApAccumulator(AP_IOU), _ApAccumulator(AP_IOU_LOOSE))
    err_model: list[NDArray[np.float64]] = []
    err_icp: list[NDArray[np.float64]] = []
    seconds = 0.0
    for done, i in enumerate(idx, 1):
        pair: FramePair = pairs.pair(i)
        t0 = time.perf_counter()
        det1, _, flow = runner.detect_and_flow(pair.points1, pair.points2)
        seconds += time.perf_counter() - t0
        p1 = pair.points1[:, :3].astype(np.float64)
        keep = _in_range(pair.boxes1, runner.cfg.point_range) & (pair.classes1 != "DontCare")
        boxes1 = pair.boxes1[keep]
        box_of = points_in_boxes(p1, boxes1, DEFAULT_BOX_MARGIN)
        inbox = np.flatnonzero((box_of >= 0) & pair.valid)
        err_model.append(np.linalg.norm(flow[inbox] - pair.flow[inbox], axis=1))
        if icp is not None:
            prev = FrameInput(0, Detections.empty(), pair.points1)
            cur = FrameInput(1, Detections.empty(), pair.points2, pair.lidar_t_SE3_lidar_tm1)
            f_icp = icp.flow(prev, cur, inbox, box_of[inbox], boxes1)
            err_icp.append(np.linalg.norm(f_icp - pair.flow[inbox], axis=1))
        cls_keep = np.isin(pair.classes1, CLASSES) & _in_range(pair.boxes1, runner.cfg.point_range)
        gt_boxes, gt_cls = pair.boxes1[cls_keep], pair.classes1[cls_keep]
        counts = np.bincount(box_of[box_of >= 0], minlength=len(boxes1)) if len(boxes1) else np.zeros(0, int)
        care = counts[np.flatnonzero(cls_keep[keep])] >= min_points if len(boxes1) else np.zeros(0, bool)
        det = Detections(det1.boxes, det1.scores, np.asarray(det1.classes, dtype=np.str_))
        for acc in accs:
            acc.add(det, gt_boxes, gt_cls, care)
        if progress is not None:
            progress(done, len(idx))
    em = np.concatenate(err_model) if err_model else np.zeros(0)
    ei = np.concatenate(err_icp) if err_icp else np.zeros(0)
    return ModelScores(
        epe_model=float(em.mean()) if em.size else float("nan"),
        epe_icp=float(ei.mean()) if ei.size else float("nan"),
        ap=accs[0].ap(),
        ap_loose=accs[1].ap(),
        pairs=len(idx),
        inbox_points=int(em.size),
        seconds_per_pair=seconds / max(1, len(idx)),
    )
