"""Training samples from frame pairs: the input points the network sees and their labels.

Pure numpy (no torch): a pair (:class:`dft_data.flow.pairs.FramePair`) becomes a :class:`TrainingPair` with
the points kept in the model's range, per-point segmentation labels and boxes for the detection loss, and
the flow with the in-box mask for the flow loss of eq. 8.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_bench.model.config import CLASSES, ModelConfig
from dft_data.augment.augmentor import PairAugmentor
from dft_data.flow.constants import DEFAULT_BOX_MARGIN
from dft_data.flow.pairs import FramePair, load_pair
from dft_data.geometry import points_in_boxes
from dft_data.kitti.root import TrackingRoot

IGNORE = -1
"""Segmentation label of points in boxes of other labelled types (Van, Truck, ...): not trained on."""


def _crops(fov_deg: float) -> bool:
    """Whether a field of view of ``fov_deg`` removes anything (0 is off, 360 or more the whole circle)."""
    return 0.0 < fov_deg < 360.0


def in_fov(points: NDArray[np.floating], fov_deg: float) -> NDArray[np.bool_]:
    """(N,) bool: the points (N, >=2) lidar frame within ``fov_deg / 2`` of azimuth of the x axis (all
    points when ``fov_deg`` is 0 or >= 360)."""
    p = np.asarray(points)
    if not _crops(fov_deg):
        return np.ones(p.shape[0], dtype=bool)
    azimuth = np.arctan2(p[:, 1].astype(np.float64), p[:, 0].astype(np.float64))
    return np.abs(azimuth) <= np.deg2rad(fov_deg) / 2.0


def crop_fov(pair: FramePair, fov_deg: float) -> FramePair:
    """The pair with only the points of both frames in the field of view of :func:`in_fov` (frame t-1's
    flow, valid flags and track ids with its points); boxes are kept, empty ones included."""
    if not _crops(fov_deg):
        return pair
    k1, k2 = in_fov(pair.points1, fov_deg), in_fov(pair.points2, fov_deg)
    track = pair.point_track_id
    return pair.with_(
        points1=pair.points1[k1],
        points2=pair.points2[k2],
        flow=pair.flow[k1],
        valid=pair.valid[k1],
        point_track_id=None if track is None else track[k1],
    )


def select_points(
    points: NDArray[np.floating], cfg: ModelConfig, limit: int | None = None
) -> NDArray[np.int64]:
    """Indices of the points (N, >=3) the network reads: those inside ``cfg.point_range`` and the field of
    view ``cfg.fov_deg``, thinned to at most ``limit`` (default ``cfg.input_points``) by a uniform stride
    over the scan order (deterministic, no RNG)."""
    most = cfg.input_points if limit is None else limit
    p = np.asarray(points)[:, :3]
    lo, hi = np.asarray(cfg.point_range[:3]), np.asarray(cfg.point_range[3:])
    inside = np.flatnonzero(np.all((p >= lo) & (p < hi), axis=1) & in_fov(p, cfg.fov_deg))
    if inside.shape[0] > most:
        inside = inside[np.linspace(0, inside.shape[0] - 1, most).round().astype(np.int64)]
    return inside.astype(np.int64)


def bev_input(
    points: NDArray[np.floating], inputs: NDArray[np.float32], cfg: ModelConfig
) -> NDArray[np.float32]:
    """The points (B, 4) float32 the pillar encoder reads from the scan ``points`` (N, 4): ``inputs`` (the
    network's input points, the same array) when ``cfg.bev_points`` is 0, else the scan's
    :func:`select_points` thinned to ``cfg.bev_points``."""
    if cfg.bev_points == 0:
        return inputs
    index = select_points(points, cfg, cfg.bev_points)
    return np.ascontiguousarray(np.asarray(points, dtype=np.float32)[index])


def _box_index(
    points: NDArray[np.floating], boxes: NDArray[np.floating], classes: NDArray[np.str_]
) -> NDArray[np.int32]:
    """Index (N,) into the boxes (M, 7) that are not DontCare of the box holding each point (N, >=3), -1
    for none; the flow labels' margin."""
    keep = np.asarray(classes).astype(str) != "DontCare"
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)[keep]
    if b.shape[0] == 0:
        return np.full(np.asarray(points).shape[0], -1, dtype=np.int32)
    return points_in_boxes(points, b, DEFAULT_BOX_MARGIN)  # float32 scans read as they are, no copy


def point_labels(
    points: NDArray[np.floating], boxes: NDArray[np.floating], classes: NDArray[np.str_]
) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.int32]]:
    """Per-point labels of one frame's points (N, >=3) from its boxes (M, 7) and class names (M,).

    Returns segmentation labels (N,) int64 (0 background, k for ``CLASSES[k - 1]``, ``IGNORE`` in boxes
    of other types), the box (N, 7) float32 holding each point (zeros for none) and the box index (N,)
    int32 (-1 for none). Boxes take the flow labels' margin; DontCare boxes are left out.
    """
    cls = np.asarray(classes).astype(str)
    keep = cls != "DontCare"
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)[keep]
    cls = cls[keep]
    n = np.asarray(points).shape[0]
    box_index = _box_index(points, boxes, classes)
    code = np.array([CLASSES.index(c) + 1 if c in CLASSES else IGNORE for c in cls], dtype=np.int64)
    seg = np.where(box_index >= 0, code[np.maximum(box_index, 0)] if b.shape[0] else 0, 0).astype(np.int64)
    point_boxes = np.zeros((n, 7), dtype=np.float32)
    inbox = box_index >= 0
    point_boxes[inbox] = b[box_index[inbox]]
    return seg, point_boxes, box_index


@dataclass(frozen=True)
class TrainingPair:
    """One training sample, lidar frame of each scan.

    points1 (N1, 4) / points2 (N2, 4) float32: the network's input points; seg1 (N1,) / seg2 (N2,) int64
    segmentation labels; point_boxes1 (N1, 7) / point_boxes2 (N2, 7) float32 boxes holding the points;
    flow (N1, 3) float32 labels; inbox (N1,) bool: in an object box with a valid flow (the mask of eq. 8);
    boxes1 (M1, 7) / classes1 (M1,) and boxes2 / classes2: the frames' object boxes of CLASSES;
    box_points1 (M1,) / box_points2 (M2,): how many of the pillar encoder's points each of those boxes
    holds; bev_points1 (B1, 4) / bev_points2 (B2, 4) float32: those points (:func:`bev_input`; the input
    points themselves when ``bev_points`` is 0).
    """

    points1: NDArray[np.float32]
    points2: NDArray[np.float32]
    seg1: NDArray[np.int64]
    seg2: NDArray[np.int64]
    point_boxes1: NDArray[np.float32]
    point_boxes2: NDArray[np.float32]
    flow: NDArray[np.float32]
    inbox: NDArray[np.bool_]
    boxes1: NDArray[np.float64]
    classes1: NDArray[np.str_]
    boxes2: NDArray[np.float64]
    classes2: NDArray[np.str_]
    box_points1: NDArray[np.int64]
    box_points2: NDArray[np.int64]
    bev_points1: NDArray[np.float32]
    bev_points2: NDArray[np.float32]


def _class_boxes(
    boxes: NDArray[np.floating], classes: NDArray[np.str_]
) -> tuple[NDArray[np.float64], NDArray]:
    cls = np.asarray(classes).astype(str)
    keep = np.isin(cls, CLASSES)
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 7)[keep], cls[keep]


def build_training_pair(pair: FramePair, cfg: ModelConfig) -> TrainingPair:
    """The :class:`TrainingPair` of a frame pair for a model config."""
    s1, s2 = select_points(pair.points1, cfg), select_points(pair.points2, cfg)
    p1 = np.ascontiguousarray(np.asarray(pair.points1, dtype=np.float32)[s1])
    p2 = np.ascontiguousarray(np.asarray(pair.points2, dtype=np.float32)[s2])
    seg1, pb1, idx1 = point_labels(p1, pair.boxes1, pair.classes1)
    seg2, pb2, idx2 = point_labels(p2, pair.boxes2, pair.classes2)
    flow = np.asarray(pair.flow, dtype=np.float32)[s1]
    inbox = (idx1 >= 0) & np.asarray(pair.valid, dtype=bool)[s1]
    b1, c1 = _class_boxes(pair.boxes1, pair.classes1)
    b2, c2 = _class_boxes(pair.boxes2, pair.classes2)
    bev1, bev2 = bev_input(pair.points1, p1, cfg), bev_input(pair.points2, p2, cfg)
    if cfg.bev_points:  # the centre head's targets: boxes the pillar encoder sees
        idx1 = _box_index(bev1, pair.boxes1, pair.classes1)
        idx2 = _box_index(bev2, pair.boxes2, pair.classes2)
    n1, n2 = _class_box_points(idx1, pair.classes1), _class_box_points(idx2, pair.classes2)
    return TrainingPair(p1, p2, seg1, seg2, pb1, pb2, flow, inbox, b1, c1, b2, c2, n1, n2, bev1, bev2)


def _class_box_points(box_index: NDArray[np.int32], classes: NDArray[np.str_]) -> NDArray[np.int64]:
    """Points held by each box of CLASSES, from :func:`point_labels`' box index (N,) into the boxes that
    are not DontCare, in the order of :func:`_class_boxes`."""
    cls = np.asarray(classes).astype(str)
    labelled = cls[cls != "DontCare"]
    counts = np.bincount(box_index[box_index >= 0], minlength=labelled.shape[0])
    return counts[np.isin(labelled, CLASSES)].astype(np.int64)


class RootPairs:
    """The consecutive frame pairs (t-1, t) with both scans of some sequences of a KITTI tracking root,
    loaded by :func:`dft_data.flow.pairs.load_pair` (flow labels by box transformation, read from a
    `dft flow` folder when ``flow_dir`` is given), and as training samples, optionally through a
    :class:`dft_data.augment.PairAugmentor`."""

    def __init__(
        self,
        root: TrackingRoot,
        seqs: Sequence[str],
        cfg: ModelConfig,
        augmentor: PairAugmentor | None = None,
        flow_dir: Path | None = None,
    ) -> None:
        self.root, self.cfg, self.augmentor, self.flow_dir = root, cfg, augmentor, flow_dir
        self.pairs = [(seq, f) for seq in seqs for f in root.scan_pairs(seq)]

    def __len__(self) -> int:
        return len(self.pairs)

    def pair(self, index: int) -> FramePair:
        """Pair ``index`` with its flow labels (frame t-1's points moved into frame t's coordinates)."""
        seq, f = self.pairs[index]
        return load_pair(self.root, seq, f, flow_dir=self.flow_dir)

    def sample(self, index: int, rng: np.random.Generator) -> TrainingPair:
        """Training sample of pair ``index``, cropped to the model's field of view, then augmented with
        ``rng`` when an augmentor is set."""
        pair = crop_fov(self.pair(index), self.cfg.fov_deg)
        if self.augmentor is not None:
            pair = self.augmentor.augment(pair, rng)
        return build_training_pair(pair, self.cfg)
