"""A detection simulator: ground truth turned into PointRCNN-like detections.

Per ground-truth object (Car, Pedestrian, Cyclist) of a frame, the probability of being detected is
``max_recall * range factor * occlusion factor * points factor``:
- range: a logistic ``1 / (1 + exp((r - range_half) / range_width))`` of the BEV range r (m);
- occlusion: a factor per KITTI occlusion level 0..3;
- points: ``1 - exp(-n / points_scale)`` of the n scan points in the box (1 when the frame has no scan).
A detected object gets centre noise ``N(0, centre_sigma + centre_sigma_per_m * r)`` per axis, relative
size noise, yaw noise and, with ``flip_prob``, its heading turned by 180 deg.
False positives: per class a Poisson number a frame, placed on scan structure (a random non-ground scan
point in the camera's view outside every labelled box, the box standing on the ground below it);
frames without a scan place them beside labelled objects (2-6 m away), else in the view at 5-40 m.
Scores: ``sigmoid(tp_logit + tp_quality * logit(p_detect) + N(0, score_sigma))`` for true detections and
``sigmoid(fp_logit + N(0, score_sigma))`` for false ones, so true ones rank above most false ones.

Randomness: one generator per frame, ``default_rng([seed, int(seq), frame])``, so any sequence or frame
subset, in any order or worker count, gives the same detections.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_bench.detections.sources import DETECTED_CLASSES
from dft_data.geometry import points_in_boxes, wrap_angle
from dft_data.kitti import (
    TrackingRoot,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
    write_ab3dmot_detections,
    write_tracking_labels,
)
from dft_data.kitti.calib import Calib


@dataclass(frozen=True)
class ClassModel:
    """Detection behaviour of one class (see the module docstring)."""

    max_recall: float
    range_half: float
    range_width: float
    occlusion_factor: tuple[float, float, float, float]
    points_scale: float
    centre_sigma: float
    centre_sigma_per_m: float
    size_sigma: float
    yaw_sigma_deg: float
    flip_prob: float
    fp_per_frame: float
    mean_size: tuple[float, float, float]  # l, w, h (m) of false positives


def _default_classes() -> dict[str, ClassModel]:
    # Hand-set to PointRCNN-like behaviour on KITTI (figures: README, "The detection simulator").
    return {
        "Car": ClassModel(0.96, 55.0, 6.0, (1.0, 0.93, 0.72, 0.45), 6.0, 0.10, 0.004, 0.04, 2.5, 0.02, 1.2,
                          (3.9, 1.6, 1.56)),
        "Pedestrian": ClassModel(0.85, 35.0, 5.0, (1.0, 0.8, 0.55, 0.3), 8.0, 0.08, 0.004, 0.06, 12.0, 0.12,
                                 0.8, (0.8, 0.6, 1.73)),
        "Cyclist": ClassModel(0.85, 40.0, 5.0, (1.0, 0.8, 0.55, 0.3), 6.0, 0.08, 0.004, 0.05, 6.0, 0.05, 0.3,
                              (1.76, 0.6, 1.73)),
    }


@dataclass(frozen=True)
class SimulatorConfig:
    """Per-class models, the score model, and where false positives may go (range m, half FOV deg)."""

    classes: dict[str, ClassModel] = field(default_factory=_default_classes)
    tp_logit: float = 1.5
    tp_quality: float = 0.5
    fp_logit: float = -1.0
    score_sigma: float = 1.0
    fp_range: tuple[float, float] = (5.0, 45.0)
    fp_half_fov_deg: float = 40.0
    fp_ground_clearance: float = 0.4


def _sigmoid(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return 1.0 / (1.0 + np.exp(-x))


def detection_probability(
    model: ClassModel,
    ranges: NDArray[np.float64],
    occluded: NDArray[np.int64],
    n_points: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """Probability (M,) that each object is detected from its BEV range (m), occlusion level and points."""
    p = model.max_recall * _sigmoid(-(ranges - model.range_half) / model.range_width)
    p = p * np.asarray(model.occlusion_factor)[np.clip(occluded, 0, 3)]
    if n_points is not None:
        p = p * (1.0 - np.exp(-n_points / model.points_scale))
    return p


def _false_positive_centres(
    rng: np.random.Generator,
    n: int,
    cfg: SimulatorConfig,
    points: NDArray[np.float32] | None,
    gt_boxes: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(n, 3) ground-level anchor points for false positives (see the module docstring)."""
    lo, hi = cfg.fp_range
    if points is not None and len(points):
        p = np.asarray(points[:, :3], dtype=np.float64)
        r = np.hypot(p[:, 0], p[:, 1])
        ground = float(np.percentile(p[:, 2], 5))
        ok = (r > lo) & (r < hi) & (p[:, 0] > 0) & (p[:, 2] > ground + cfg.fp_ground_clearance)
        ok &= np.abs(np.degrees(np.arctan2(p[:, 1], p[:, 0]))) < cfg.fp_half_fov_deg
        cand = np.nonzero(ok)[0]
        if len(gt_boxes) and len(cand):
            cand = cand[points_in_boxes(p[cand], gt_boxes, margin=0.5) < 0]
        if len(cand):
            pick = p[cand[rng.integers(0, len(cand), n)]]
            return np.column_stack([pick[:, :2], np.full(n, ground)])
    if len(gt_boxes):
        base = gt_boxes[rng.integers(0, len(gt_boxes), n)]
        ang = rng.uniform(-np.pi, np.pi, n)
        dist = rng.uniform(2.0, 6.0, n)
        return np.column_stack(
            [base[:, 0] + dist * np.cos(ang), base[:, 1] + dist * np.sin(ang), base[:, 2] - 0.5 * base[:, 5]]
        )
    rr = rng.uniform(lo, min(hi, 40.0), n)
    az = np.radians(rng.uniform(-cfg.fp_half_fov_deg, cfg.fp_half_fov_deg, n))
    return np.column_stack([rr * np.cos(az), rr * np.sin(az), np.full(n, -1.73)])


@dataclass(frozen=True)
class FrameDetections:
    """Simulated detections of one frame: lidar boxes (M, 7), scores (M,), classes (M,), and for each the
    ground-truth track id it came from (-1 for false positives)."""

    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    classes: NDArray[np.str_]
    source_track: NDArray[np.int64]


def simulate_frame(
    rng: np.random.Generator,
    cfg: SimulatorConfig,
    gt_boxes: NDArray[np.float64],
    gt_classes: NDArray[np.str_],
    gt_occluded: NDArray[np.int64],
    gt_track_ids: NDArray[np.int64],
    points: NDArray[np.float32] | None,
) -> FrameDetections:
    """Detections of one frame from its labelled objects (lidar boxes (M, 7)) and scan (N, 4) or None."""
    n_points = None
    if points is not None and len(gt_boxes):
        n_points = np.bincount(points_in_boxes(points, gt_boxes) + 1, minlength=len(gt_boxes) + 1)[1:]
    boxes, scores, classes, src = [], [], [], []
    for cls, model in cfg.classes.items():
        sel = np.nonzero(gt_classes == cls)[0]
        b = gt_boxes[sel]
        ranges = np.hypot(b[:, 0], b[:, 1])
        p = detection_probability(
            model, ranges, gt_occluded[sel], None if n_points is None else n_points[sel].astype(np.float64)
        )
        hit = rng.random(len(sel)) < p
        k = int(hit.sum())
        d = b[hit].copy()
        sigma = model.centre_sigma + model.centre_sigma_per_m * ranges[hit]
        d[:, :3] += rng.normal(0.0, 1.0, (k, 3)) * sigma[:, None]
        d[:, 3:6] *= np.exp(rng.normal(0.0, model.size_sigma, (k, 3)))
        flip = rng.random(k) < model.flip_prob
        d[:, 6] = wrap_angle(d[:, 6] + np.radians(rng.normal(0.0, model.yaw_sigma_deg, k)) + np.pi * flip)
        ph = np.clip(p[hit], 1e-6, 1 - 1e-6)
        logit = cfg.tp_logit + cfg.tp_quality * np.log(ph / (1 - ph))
        s = _sigmoid(logit + rng.normal(0, cfg.score_sigma, k))
        n_fp = int(rng.poisson(model.fp_per_frame))
        fp = np.zeros((n_fp, 7))
        if n_fp:
            anchor = _false_positive_centres(rng, n_fp, cfg, points, gt_boxes)
            dims = np.asarray(model.mean_size) * np.exp(rng.normal(0.0, 0.08, (n_fp, 3)))
            fp[:, :2] = anchor[:, :2]
            fp[:, 2] = anchor[:, 2] + 0.5 * dims[:, 2]
            fp[:, 3:6] = dims
            fp[:, 6] = rng.uniform(-np.pi, np.pi, n_fp)
        s_fp = _sigmoid(cfg.fp_logit + rng.normal(0, cfg.score_sigma, n_fp))
        boxes += [d, fp]
        scores += [s, s_fp]
        classes += [np.full(k + n_fp, cls)]
        src += [gt_track_ids[sel][hit], np.full(n_fp, -1, dtype=np.int64)]
    return FrameDetections(
        np.concatenate(boxes).reshape(-1, 7),
        np.concatenate(scores),
        np.concatenate(classes).astype(np.str_),
        np.concatenate(src).astype(np.int64),
    )


def simulate_sequence(
    root: TrackingRoot, seq: str, cfg: SimulatorConfig, seed: int, calib: Calib | None = None
) -> pd.DataFrame:
    """Simulated detections of one sequence as KITTI result rows (18 columns, camera frame, track id -1)."""
    calib = calib or root.calib(seq)
    labels = root.labels(seq)
    labels = labels[labels["type"].isin(list(cfg.classes))].reset_index(drop=True)
    boxes_all = labels_to_lidar_boxes(labels, calib) if len(labels) else np.zeros((0, 7))
    frames_all = labels["frame"].to_numpy(np.int64)
    scans = set(root.scan_frames(seq)) if root.has_scans(seq) else set()
    parts = []
    for frame in range(root.num_frames(seq)):
        rows = np.nonzero(frames_all == frame)[0]
        rng = np.random.default_rng([seed, int(seq), frame])
        points = root.read_scan(seq, frame) if frame in scans else None
        det = simulate_frame(
            rng,
            cfg,
            boxes_all[rows],
            labels["type"].to_numpy(np.str_)[rows],
            labels["occluded"].to_numpy(np.int64)[rows],
            labels["track_id"].to_numpy(np.int64)[rows],
            points,
        )
        if len(det.boxes):
            rows_out = lidar_boxes_to_labels(det.boxes, calib, det.classes, frames=frame, scores=det.scores)
            parts.append(rows_out)
    if not parts:
        return lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
    return pd.concat(parts, ignore_index=True)


def write_simulated_detections(
    root: TrackingRoot,
    out: str | Path,
    sequences: Sequence[str],
    cfg: SimulatorConfig | None = None,
    seed: int = 0,
    ab3dmot: bool = True,
) -> list[Path]:
    """Write ``OUT/SSSS.txt`` (KITTI results) and, with ``ab3dmot``, ``OUT/ab3dmot/SSSS.txt`` (AB3DMOT csv)
    for each sequence; returns the KITTI result paths."""
    cfg = cfg or SimulatorConfig()
    out = Path(out)
    paths = []
    for seq in sequences:
        df = simulate_sequence(root, seq, cfg, seed)
        write_tracking_labels(out / f"{seq}.txt", df)
        if ab3dmot:
            write_ab3dmot_detections(out / "ab3dmot" / f"{seq}.txt", df[df["type"].isin(DETECTED_CLASSES)])
        paths.append(out / f"{seq}.txt")
    return paths
