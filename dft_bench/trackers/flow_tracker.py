"""The online tracker shared by the flow-based methods (translation, detflowtrack): each track's box of
frame t-1 is moved to frame t by the flow of its in-box points (the motion model is the subclass's),
the moved boxes are matched to the detections by rotated BEV IoU with the same class (Hungarian), and
tracks are born, reported and ended by the released DetFlowTrack tracker's rules
(``pcdet/datasets/kitti_tracking/kitti_tracking_dataset.py``: ``MIN_APPEAR_LIFE``, ``MAX_MISS_TIME``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dft_bench.records import FlowSource, FrameInput, TrackOutput
from dft_bench.trackers.common import IdCounter, associate, class_gate
from dft_data.geometry import bev_iou, points_in_boxes, transform_boxes
from dft_data.geometry.bev_grid import grid_indices, rect_grid


@dataclass(frozen=True)
class FlowTrackerConfig:
    """The released tracker's rules. A match needs BEV IoU > ``iou_threshold`` and the same class. A track
    survives ``max_misses`` consecutive misses and ends at the next (``MAX_MISS_TIME``: deleted once its
    miss count exceeds 3). It is reported while its run of consecutive matches, the birth counting as
    one, is at least ``min_hits`` (``appear_life >= MIN_APPEAR_LIFE``; a miss starts the run again), and,
    with ``report_first_frames``, every live track is reported in the sequence's first ``min_hits + 2``
    frames, coasting ones with their moved box (``frame_id <= MIN_APPEAR_LIFE``, ``frame_id`` being the
    pair's first frame). Boxes with fewer than ``min_points`` in-box points move by their mean flow; boxes
    with none by the ego motion."""

    iou_threshold: float = 0.2
    max_misses: int = 3
    min_hits: int = 3
    report_first_frames: bool = True
    min_points: int = 3
    min_score: float = 0.0

    def __post_init__(self) -> None:
        if self.min_hits < 1 or self.max_misses < 0:
            raise ValueError(f"min_hits must be >= 1 and max_misses >= 0, got {self.min_hits}, "
                             f"{self.max_misses}")


def box_flow_sums(
    box_index: NDArray[np.intp], points: NDArray[np.float64], moved: NDArray[np.float64], n_boxes: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Per box: point count (T,), centroid of the points (T, 3) and of their moved copies (T, 3)
    (zeros for empty boxes)."""
    cnt = np.bincount(box_index, minlength=n_boxes)
    div = np.maximum(cnt, 1)[:, None]
    cp = np.stack([np.bincount(box_index, points[:, k], minlength=n_boxes) for k in range(3)], 1) / div
    cq = np.stack([np.bincount(box_index, moved[:, k], minlength=n_boxes) for k in range(3)], 1) / div
    return cnt, cp, cq


GRID_CELL = 2.0  # m, the BEV cell of the candidate filter in :func:`in_box_points`


def in_box_points(
    points: NDArray[np.floating], boxes: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The points (N, >=3) inside boxes (T, 7): their indices (P,) and the box each is in (P,), as
    :func:`dft_data.geometry.points_in_boxes` decides (the deepest box wins).

    The BEV grid of :mod:`dft_data.geometry.bev_grid` over the boxes' bounding squares (of their bounding
    circles) first keeps the candidate points in one pass over the scan, so the exact test runs on a few
    thousand points instead of a whole scan.
    """
    pts = np.asarray(points)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    r = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])[:, None]
    grid, x0, y0 = rect_grid(boxes[:, :2] - r, boxes[:, :2] + r, GRID_CELL)
    cand = grid_indices(pts, grid, x0, y0, GRID_CELL)
    inside = points_in_boxes(pts[cand], boxes)
    hit = inside >= 0
    return cand[hit].astype(np.intp), inside[hit].astype(np.intp)


class FlowBoxTracker(ABC):
    """Base of the flow-based trackers; subclasses define :meth:`move_boxes`."""

    name = "flow"

    def __init__(self, flow_source: FlowSource, config: FlowTrackerConfig | None = None) -> None:
        self.flow_source = flow_source
        self.config = config or FlowTrackerConfig()
        self._ids = IdCounter()
        self.boxes = np.zeros((0, 7))
        self.ids = np.zeros(0, dtype=np.int64)
        self.classes = np.zeros(0, dtype=np.str_)
        self.streak = np.zeros(0, dtype=np.int64)  # consecutive matches, the birth included
        self.misses = np.zeros(0, dtype=np.int64)
        self.scores = np.zeros(0)
        self._prev: FrameInput | None = None
        self._frames = 0

    @abstractmethod
    def move_boxes(
        self,
        boxes_tm1: NDArray[np.float64],
        box_index: NDArray[np.intp],
        points: NDArray[np.float64],
        moved: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Boxes (T, 7) at t from boxes at t-1, their in-box points (P, 3) and moved copies (P, 3) with
        the box each point is in (P,); and which boxes had points to move them (T,)."""

    def predict(self, prev: FrameInput, cur: FrameInput) -> NDArray[np.float64]:
        """The live tracks' boxes of frame t-1 carried to frame t (T, 7); by the ego motion alone (or not at
        all) when a scan the flow source needs is missing."""
        boxes = self.boxes
        ego = cur.lidar_t_SE3_lidar_tm1
        fallback = transform_boxes(ego, boxes) if ego is not None else boxes.copy()
        no_target = cur.points is None and self.flow_source.needs_target_scan
        if prev.points is None or no_target or len(boxes) == 0:
            return fallback
        point_index, box_index = in_box_points(prev.points, boxes)
        if len(point_index) == 0:
            return fallback
        flow = self.flow_source.flow(prev, cur, point_index, box_index, boxes)
        pts = np.asarray(prev.points[point_index, :3], dtype=np.float64)
        moved_boxes, ok = self.move_boxes(boxes, box_index, pts, pts + flow)
        return np.where(ok[:, None], moved_boxes, fallback)

    def step(self, frame: FrameInput) -> TrackOutput:
        """Advance by one frame; returns the tracks reported at this frame."""
        cfg = self.config
        dets = frame.detections.select(frame.detections.scores >= cfg.min_score)
        pred = self.predict(self._prev, frame) if self._prev is not None else self.boxes
        self._prev = frame
        sim = class_gate(bev_iou(pred, dets.boxes), self.classes, dets.classes)
        m = associate(sim, cfg.iou_threshold, "hungarian")
        ti, di = m.matches[:, 0], m.matches[:, 1]
        boxes = pred.copy()
        boxes[ti] = dets.boxes[di]
        matched = np.zeros(len(self.ids), dtype=bool)
        matched[ti] = True
        self.misses = np.where(matched, 0, self.misses + 1)
        self.streak = np.where(matched, self.streak + 1, 0)
        self.scores[ti] = dets.scores[di]
        born = m.unmatched_detections
        self.boxes = np.concatenate([boxes, dets.boxes[born]])
        self.ids = np.concatenate([self.ids, self._ids.take(len(born))])
        self.classes = np.concatenate([self.classes, dets.classes[born]])
        self.streak = np.concatenate([self.streak, np.ones(len(born), dtype=np.int64)])
        self.misses = np.concatenate([self.misses, np.zeros(len(born), dtype=np.int64)])
        self.scores = np.concatenate([self.scores, dets.scores[born]])
        keep = self.misses <= cfg.max_misses
        self.boxes, self.ids, self.classes = self.boxes[keep], self.ids[keep], self.classes[keep]
        self.streak, self.misses, self.scores = self.streak[keep], self.misses[keep], self.scores[keep]
        self._frames += 1
        if cfg.report_first_frames and self._frames <= cfg.min_hits + 2:
            report = np.ones(len(self.ids), dtype=bool)
        else:
            report = self.streak >= cfg.min_hits
        out = TrackOutput(
            self.boxes[report], self.ids[report], self.classes[report], self.scores[report]
        )
        return out
