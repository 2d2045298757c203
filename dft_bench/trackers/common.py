"""What every bundled tracker shares: per-frame inputs and outputs, class gating and matching.

All boxes are lidar boxes ``(x, y, z, l, w, h, yaw)`` of the current frame (``(M, 7)`` float64).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_data.geometry import SE3

TRACKED_CLASSES = ("Car", "Pedestrian", "Cyclist")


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


@dataclass(frozen=True)
class Matching:
    """Result of one association: ``matches`` (K, 2) rows (track index, detection index), and the
    indices of unmatched tracks and detections (sorted)."""

    matches: NDArray[np.intp]
    unmatched_tracks: NDArray[np.intp]
    unmatched_detections: NDArray[np.intp]


@dataclass
class IdCounter:
    """Hands out track ids 0, 1, 2, ... (one counter per tracker run, so ids are unique across classes)."""

    next_id: int = field(default=0)

    def take(self, n: int) -> NDArray[np.int64]:
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        self.next_id += n
        return ids


def class_gate(
    similarity: NDArray[np.float64], track_classes: NDArray[np.str_], det_classes: NDArray[np.str_]
) -> NDArray[np.float64]:
    """Similarity (T, D) with pairs of different classes set to -inf."""
    same = track_classes[:, None] == det_classes[None, :]
    return np.where(same, similarity, -np.inf)


def associate(similarity: NDArray[np.float64], threshold: float, method: str = "hungarian") -> Matching:
    """Match tracks (rows) to detections (columns) of a similarity matrix (T, D), higher is better.

    A pair is admissible when its similarity is strictly above ``threshold``. ``hungarian`` (scipy's
    linear_sum_assignment) first maximises the number of admissible matches, then their total similarity;
    ``greedy`` takes pairs in order of decreasing similarity (ties: lower track, then lower detection
    index) while both are free.
    """
    sim = np.asarray(similarity, dtype=np.float64)
    n_t, n_d = sim.shape
    ok = sim > threshold
    if not ok.any():
        return Matching(np.zeros((0, 2), dtype=np.intp), np.arange(n_t), np.arange(n_d))
    if method == "hungarian":
        finite = sim[ok]
        # Inadmissible pairs cost more than any set of admissible ones could gain, so they are never chosen
        # over an admissible alternative; the ones that are chosen are dropped below.
        big = float(finite.max() - finite.min() + 1.0) * (min(n_t, n_d) + 1)
        cost = np.where(ok, -sim, float(-finite.min()) + big)
        rows, cols = linear_sum_assignment(cost)
        keep = ok[rows, cols]
        pairs = np.stack([rows[keep], cols[keep]], axis=1).astype(np.intp)
    elif method == "greedy":
        ti, di = np.nonzero(ok)
        order = np.lexsort((di, ti, -sim[ti, di]))
        used_t = np.zeros(n_t, dtype=bool)
        used_d = np.zeros(n_d, dtype=bool)
        chosen = []
        for k in order:
            t, d = ti[k], di[k]
            if not used_t[t] and not used_d[d]:
                used_t[t] = used_d[d] = True
                chosen.append((t, d))
        pairs = np.array(chosen, dtype=np.intp).reshape(-1, 2)
        pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    else:
        raise ValueError(f"unknown matching method {method!r} (hungarian, greedy)")
    mt = np.ones(n_t, dtype=bool)
    md = np.ones(n_d, dtype=bool)
    mt[pairs[:, 0]] = False
    md[pairs[:, 1]] = False
    return Matching(pairs, np.nonzero(mt)[0], np.nonzero(md)[0])


def empty_output() -> TrackOutput:
    return TrackOutput(np.zeros((0, 7)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.str_), np.zeros(0))


def concat_outputs(outputs: list[TrackOutput]) -> TrackOutput:
    """One TrackOutput from several (e.g. one per class), ordered by track id."""
    outputs = [o for o in outputs if len(o)]
    if not outputs:
        return empty_output()
    ids = np.concatenate([o.track_ids for o in outputs])
    order = np.argsort(ids, kind="stable")
    return TrackOutput(
        np.concatenate([o.boxes for o in outputs])[order],
        ids[order],
        np.concatenate([o.classes for o in outputs])[order],
        np.concatenate([o.scores for o in outputs])[order],
    )
