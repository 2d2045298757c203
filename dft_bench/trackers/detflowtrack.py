"""DetFlowTrack's box association (the paper's "Box Association"): the in-box points of each track's box
at t-1 and their copies moved by the flow give the box's rigid motion by SVD (Kabsch, rotation about z
only, as the box-transformation label is defined); the moved box is matched against the detections."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_bench.trackers.flow_tracker import FlowBoxTracker, box_flow_sums
from dft_bench.trackers.translation import translate_boxes
from dft_data.geometry import wrap_angle


def kabsch_yaw(
    box_index: NDArray[np.intp], points: NDArray[np.float64], moved: NDArray[np.float64], n_boxes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Per box the least-squares rigid motion ``q = Rz(theta) (p - cp) + cq`` of its points (P, 3) onto
    their moved copies (P, 3): theta (T,), source and target centroids (T, 3), point counts (T,).

    The 2x2 SVD of the cross-covariance has the closed form ``theta = atan2(sum(px qy - py qx),
    sum(px qx + py qy))`` over the centred x/y coordinates; z is a pure translation.
    """
    cnt, cp, cq = box_flow_sums(box_index, points, moved, n_boxes)
    dp = points - cp[box_index]
    dq = moved - cq[box_index]
    s = np.bincount(box_index, dp[:, 0] * dq[:, 1] - dp[:, 1] * dq[:, 0], minlength=n_boxes)
    c = np.bincount(box_index, dp[:, 0] * dq[:, 0] + dp[:, 1] * dq[:, 1], minlength=n_boxes)
    return np.arctan2(s, c), cp, cq, cnt


def transform_boxes_by_flow(
    boxes_tm1: NDArray[np.float64],
    box_index: NDArray[np.intp],
    points: NDArray[np.float64],
    moved: NDArray[np.float64],
    min_points: int = 3,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Boxes (T, 7) moved by the Kabsch motion of their points; boxes with fewer than ``min_points``
    points (but some) by the mean flow. Returns the boxes and the mask (T,) of boxes with points."""
    n = len(boxes_tm1)
    theta, cp, cq, cnt = kabsch_yaw(box_index, points, moved, n)
    c, s = np.cos(theta), np.sin(theta)
    rel = boxes_tm1[:, :3] - cp
    out = boxes_tm1.copy()
    out[:, 0] = c * rel[:, 0] - s * rel[:, 1] + cq[:, 0]
    out[:, 1] = s * rel[:, 0] + c * rel[:, 1] + cq[:, 1]
    out[:, 2] = rel[:, 2] + cq[:, 2]
    out[:, 6] = wrap_angle(boxes_tm1[:, 6] + theta)
    few = cnt < min_points
    if few.any():
        shifted, _ = translate_boxes(boxes_tm1, box_index, points, moved)
        out[few] = shifted[few]
    return out, cnt > 0


class DetFlowTrackTracker(FlowBoxTracker):
    """The paper's tracker (``detflowtrack``)."""

    name = "detflowtrack"

    def move_boxes(
        self,
        boxes_tm1: NDArray[np.float64],
        box_index: NDArray[np.intp],
        points: NDArray[np.float64],
        moved: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        return transform_boxes_by_flow(boxes_tm1, box_index, points, moved, self.config.min_points)
