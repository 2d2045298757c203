"""PointTrackNet-style association: each track's box moves by the mean flow of its in-box points
(a translation; the heading is kept), then rotated BEV IoU and Hungarian matching."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_bench.trackers.flow_tracker import FlowBoxTracker, box_flow_sums


def translate_boxes(
    boxes_tm1: NDArray[np.float64],
    box_index: NDArray[np.intp],
    points: NDArray[np.float64],
    moved: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Boxes (T, 7) shifted by the mean flow of their points; the mask (T,) of boxes with points."""
    cnt, cp, cq = box_flow_sums(box_index, points, moved, len(boxes_tm1))
    out = boxes_tm1.copy()
    out[:, :3] += cq - cp
    return out, cnt > 0


class TranslationTracker(FlowBoxTracker):
    """The box-translation baseline (``translation``)."""

    name = "translation"

    def move_boxes(
        self,
        boxes_tm1: NDArray[np.float64],
        box_index: NDArray[np.intp],
        points: NDArray[np.float64],
        moved: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        return translate_boxes(boxes_tm1, box_index, points, moved)
