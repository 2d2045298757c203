"""The online tracker shared by the flow-based methods (translation, detflowtrack): each track's box of
frame t-1 is moved to frame t by the flow of its in-box points (the motion model is the subclass's),
the moved boxes are matched to the detections by rotated BEV IoU with the same class (Hungarian), and
tracks are born and ended by hit and miss counts (the released DetFlowTrack tracker's defaults).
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
    """A match needs BEV IoU > ``iou_threshold`` and the same class; a track ends after ``max_misses``
    consecutive misses and is reported (when matched) from its ``min_hits``-th hit on. Boxes with fewer
    than ``min_points`` in-box points move by their mean flow; boxes with none by the ego motion."""

    iou_threshold: float = 0.2
    max_misses: int = 3
    min_hits: int = 3
    min_points: int = 3
    min_score: float = 0.0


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
        self.hits = np.zeros(0, dtype=np.int64)
        self.misses = np.zeros(0, dtype=np.int64)
        self.scores = np.zeros(0)
        self._prev: FrameInput | None = None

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
        self.hits[ti] += 1
        self.misses += 1
        self.misses[ti] = 0
        self.scores[ti] = dets.scores[di]
        born = m.unmatched_detections
        self.boxes = np.concatenate([boxes, dets.boxes[born]])
        self.ids = np.concatenate([self.ids, self._ids.take(len(born))])
        self.classes = np.concatenate([self.classes, dets.classes[born]])
        self.hits = np.concatenate([self.hits, np.ones(len(born), dtype=np.int64)])
        self.misses = np.concatenate([self.misses, np.zeros(len(born), dtype=np.int64)])
        self.scores = np.concatenate([self.scores, dets.scores[born]])
        report = (self.misses == 0) & (self.hits >= cfg.min_hits)
        out = TrackOutput(
            self.boxes[report], self.ids[report], self.classes[report], self.scores[report]
        )
        keep = self.misses < cfg.max_misses
        self.boxes, self.ids, self.classes = self.boxes[keep], self.ids[keep], self.classes[keep]
        self.hits, self.misses, self.scores = self.hits[keep], self.misses[keep], self.scores[keep]
        return out
