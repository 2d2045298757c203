"""The boxes a sequence is scored on: image boxes for ``2d``, lidar boxes for ``bev`` / ``3d``, and their
pairwise similarity.

Camera labels become lidar boxes per the SPEC (``dft_data.geometry.camera_to_lidar_boxes`` with the
sequence calib); similarities are ``dft_data.geometry.bev_iou`` / ``iou_3d`` (numba) or TrackEval's own 2D
box IoU, so ``2d`` is bit-identical to Kitti2DBox. A row without a usable 3D box (a non-positive
dimension, as 2D-only trackers write) has similarity 0 to everything in ``bev`` / ``3d``.

The KITTI preprocessing also needs an image box for every tracker row (the 25 px height rule and the
DontCare overlap, DontCare having no 3D box). In ``2d`` that is the file's box; in ``bev`` / ``3d`` it is the
file's box where the file gives one (x2 > x1 and y2 > y1), else the 3D box projected with P2 (the clipped
hull of its corners, as the SPEC defines 2D boxes), so a lidar-only tracker is filtered like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from trackeval.datasets import Kitti2DBox

from dft_bench.eval.data import TrackRows
from dft_data.geometry import bev_iou, camera_to_lidar_boxes, iou_3d, project_boxes
from dft_data.kitti.calib import Calib


def image_box_iou(
    a: NDArray[np.float64], b: NDArray[np.float64], do_ioa: bool = False
) -> NDArray[np.float64]:
    """TrackEval's 2D IoU (N, M) of x1 y1 x2 y2 boxes (N, 4), (M, 4); ``do_ioa``: intersection / area of a."""
    return Kitti2DBox._calculate_box_ious(a, b, box_format="x0y0x1y1", do_ioa=do_ioa)


def lidar_boxes(rows: TrackRows, calib: Calib) -> NDArray[np.float64]:
    """Lidar boxes (N, 7) of the rows' camera labels (dummy DontCare values give meaningless boxes)."""
    if len(rows) == 0:
        return np.zeros((0, 7))
    return camera_to_lidar_boxes(rows.location, rows.hwl, rows.ry, calib.cam_from_lidar)


def tracker_image_boxes(rows: TrackRows, boxes: NDArray[np.float64], calib: Calib) -> NDArray[np.float64]:
    """Image boxes (N, 4) for the preprocessing of bev / 3d: the file's where valid, else projected."""
    out = rows.box2d.copy()
    empty = ~((out[:, 2] > out[:, 0]) & (out[:, 3] > out[:, 1]))
    if empty.any():
        projected, _, _ = project_boxes(boxes[empty], calib.cam_from_lidar, calib.P2)
        out[empty] = projected
    return out


_BATCH_PAIRS = 40_000  # box pairs per batched IoU call (320 kB of output)


def _frame_gap(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """A translation step (m) that puts two frames' boxes beyond each other's bounding circles (boxes with
    a non-positive dimension, such as DontCare's dummies, score 0 anyway and are left out)."""
    both = np.concatenate([a, b])
    both = both[(both[:, 3:6] > 0).all(axis=1)]
    if len(both) == 0:
        return 1.0
    reach = np.abs(both[:, :2]).max() + 0.5 * np.hypot(both[:, 3], both[:, 4]).max()
    return float(2.0 * reach + 1.0)


def _batches(n_gt: list[int], n_trk: list[int]) -> list[tuple[int, int]]:
    """Consecutive frame ranges [start, stop) whose ground-truth x tracker box count stays within
    ``_BATCH_PAIRS`` (a single frame may exceed it)."""
    out: list[tuple[int, int]] = []
    start, ng, nt = 0, 0, 0
    for t, (g, k) in enumerate(zip(n_gt, n_trk, strict=True)):
        if t > start and (ng + g) * (nt + k) > _BATCH_PAIRS:
            out.append((start, t))
            start, ng, nt = t, 0, 0
        ng += g
        nt += k
    if start < len(n_gt):
        out.append((start, len(n_gt)))
    return out


def _shifted(boxes: NDArray[np.float64], groups: list[NDArray[np.int64]], gap: float) -> NDArray[np.float64]:
    """The boxes of consecutive frames' groups, frame j of the batch moved by j * gap along x."""
    if not groups:
        return np.zeros((0, 7))
    idx = np.concatenate(groups)
    out = boxes[idx]
    out[:, 0] += gap * np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    return out


@dataclass(frozen=True)
class ScoredSequence:
    """One sequence of one tracker, ready for preprocessing.

    gt, trk: the parsed rows; gt_image, trk_image: (G, 4), (T, 4) image boxes for the preprocessing;
    gt_lidar, trk_lidar: (G, 7), (T, 7) lidar boxes (None in 2d); sim: "2d", "bev" or "3d".
    """

    seq: str
    num_frames: int
    sim: str
    gt: TrackRows
    trk: TrackRows
    gt_image: NDArray[np.float64]
    trk_image: NDArray[np.float64]
    gt_lidar: NDArray[np.float64] | None
    trk_lidar: NDArray[np.float64] | None

    def frame_similarities(
        self, gt_groups: list[NDArray[np.int64]], trk_groups: list[NDArray[np.int64]]
    ) -> list[NDArray[np.float64]]:
        """Similarity (G_t, T_t) of the ground-truth and tracker rows of each frame t.

        In bev / 3d, frames are batched into few IoU calls: each frame's boxes are translated along x by
        its own multiple of a gap wider than the sequence's boxes reach, which leaves every same-frame IoU
        unchanged (up to rounding, ~1e-12) and makes cross-frame pairs fail the kernel's bounding-circle
        test at once; the cross-frame entries are discarded."""
        if self.sim == "2d":
            pairs = zip(gt_groups, trk_groups, strict=True)
            return [image_box_iou(self.gt_image[g], self.trk_image[k]) for g, k in pairs]
        assert self.gt_lidar is not None and self.trk_lidar is not None
        iou = bev_iou if self.sim == "bev" else iou_3d
        gap = _frame_gap(self.gt_lidar, self.trk_lidar)
        out: list[NDArray[np.float64]] = []
        for start, stop in _batches([len(g) for g in gt_groups], [len(k) for k in trk_groups]):
            gs, ks = gt_groups[start:stop], trk_groups[start:stop]
            a = _shifted(self.gt_lidar, gs, gap)
            b = _shifted(self.trk_lidar, ks, gap)
            full = iou(a, b) if len(a) and len(b) else np.zeros((len(a), len(b)))
            full[~(a[:, 3:6] > 0).all(axis=1)] = 0.0
            full[:, ~(b[:, 3:6] > 0).all(axis=1)] = 0.0
            i = j = 0
            for g, k in zip(gs, ks, strict=True):
                out.append(full[i : i + len(g), j : j + len(k)].copy())
                i += len(g)
                j += len(k)
        return out


def scored_sequence(
    seq: str, num_frames: int, sim: str, gt: TrackRows, trk: TrackRows, calib: Calib | None
) -> ScoredSequence:
    """Build the boxes of one sequence; ``calib`` is needed for bev / 3d only."""
    if sim == "2d":
        return ScoredSequence(seq, num_frames, sim, gt, trk, gt.box2d, trk.box2d, None, None)
    if calib is None:
        raise ValueError(f"sim {sim!r} needs the sequence calibration")
    gt_lidar = lidar_boxes(gt, calib)
    trk_lidar = lidar_boxes(trk, calib)
    trk_image = tracker_image_boxes(trk, trk_lidar, calib)
    return ScoredSequence(seq, num_frames, sim, gt, trk, gt.box2d, trk_image, gt_lidar, trk_lidar)
