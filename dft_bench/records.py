"""The records the detection readers, the trackers, their flow sources and the model's evaluation share
(a module of its own, so none of those packages imports another for them).

All boxes are lidar boxes ``(x, y, z, l, w, h, yaw)`` of the current frame (``(M, 7)`` float64).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import SE3


@dataclass(frozen=True)
class Detections:
    """Detections of one frame: boxes (M, 7) lidar frame, scores (M,), classes (M,) str, and optionally
    what the detection file says about the image: boxes_2d (M, 4) ``x1 y1 x2 y2`` (px) and alpha (M,)."""

    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    classes: NDArray[np.str_]
    boxes_2d: NDArray[np.float64] | None = None
    alpha: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        b = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7)
        s = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        c = np.asarray(self.classes, dtype=np.str_).reshape(-1)
        if not len(b) == len(s) == len(c):
            raise ValueError(f"detections need one score and class per box: {len(b)} {len(s)} {len(c)}")
        object.__setattr__(self, "boxes", b)
        object.__setattr__(self, "scores", s)
        object.__setattr__(self, "classes", c)
        _set_image_fields(self, len(b))

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 7)), np.zeros(0), np.zeros(0, dtype=np.str_))

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, mask: NDArray[np.bool_] | NDArray[np.intp]) -> Detections:
        return Detections(
            self.boxes[mask],
            self.scores[mask],
            self.classes[mask],
            None if self.boxes_2d is None else self.boxes_2d[mask],
            None if self.alpha is None else self.alpha[mask],
        )


def _set_image_fields(obj: Detections | TrackOutput, m: int) -> None:
    """Validate the optional ``boxes_2d`` (m, 4) and ``alpha`` (m,) of a frozen dataclass in place."""
    if obj.boxes_2d is not None:
        b2 = np.asarray(obj.boxes_2d, dtype=np.float64).reshape(-1, 4)
        if len(b2) != m:
            raise ValueError(f"expected {m} image boxes, got {len(b2)}")
        object.__setattr__(obj, "boxes_2d", b2)
    if obj.alpha is not None:
        a = np.asarray(obj.alpha, dtype=np.float64).reshape(-1)
        if len(a) != m:
            raise ValueError(f"expected {m} alpha values, got {len(a)}")
        object.__setattr__(obj, "alpha", a)


@dataclass(frozen=True)
class GroundTruth:
    """Labelled boxes (M, 7) of one frame (lidar frame) and their track ids (M,): what oracle flow reads."""

    boxes: NDArray[np.float64]
    track_ids: NDArray[np.int64]


@dataclass(frozen=True)
class FrameInput:
    """Everything a tracker may read at frame ``frame``.

    points: (N, 4) float32 scan of this frame (lidar frame) or None; ``lidar_t_SE3_lidar_tm1``: ego motion
    from the previous frame (None when unknown); gt: labels, only for the oracle flow source.
    """

    frame: int
    detections: Detections
    points: NDArray[np.float32] | None = None
    lidar_t_SE3_lidar_tm1: SE3 | None = None
    gt: GroundTruth | None = None


@dataclass(frozen=True)
class TrackOutput:
    """Tracks reported at one frame: boxes (K, 7) lidar frame, track_ids (K,), classes (K,), scores (K,);
    optionally the image box (K, 4) and alpha (K,) to write instead of those of the 3D box (NaN: use the
    3D box's)."""

    boxes: NDArray[np.float64]
    track_ids: NDArray[np.int64]
    classes: NDArray[np.str_]
    scores: NDArray[np.float64]
    boxes_2d: NDArray[np.float64] | None = None
    alpha: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        _set_image_fields(self, len(self.boxes))

    def __len__(self) -> int:
        return len(self.boxes)


class FlowSource(Protocol):
    """Flow of selected points of frame t-1 into frame t."""

    name: str
    needs_gt: bool  # reads prev.gt / cur.gt (labelled boxes)
    needs_target_scan: bool  # reads cur.points (the scan of frame t)

    def flow(
        self,
        prev: FrameInput,
        cur: FrameInput,
        point_index: NDArray[np.intp],
        box_index: NDArray[np.intp],
        boxes_tm1: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """(P, 3) flow of the points ``prev.points[point_index]``."""
        ...
