"""One tracker's results on one sequence, with the ground truth, lidar boxes and per-frame match events.

Rows come from :func:`dft_bench.eval.data.read_tracking_file` (the same validation as ``dft eval``),
boxes from the camera labels via the sequence calib, similarities from the evaluation's own
:class:`dft_bench.eval.kitti3d.ScoredSequence` (2D, BEV or 3D IoU) and the matching from
:func:`dft_bench.viz.events.clear_matches`, per class (a tracker box only matches ground truth of its type).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_bench.eval.config import CLASS_RULES
from dft_bench.eval.data import TrackRows, empty_rows, read_tracking_file, sequence_lengths
from dft_bench.eval.kitti3d import lidar_boxes, scored_sequence
from dft_bench.viz.events import clear_matches
from dft_data.errors import DftInputError
from dft_data.kitti.calib import Calib
from dft_data.kitti.root import TrackingRoot

#: Match code of a row outside the shown classes (or with a negative id): never matched, never marked.
NOT_SCORED = -2


@dataclass(frozen=True)
class ShowSequence:
    """Everything drawn for one sequence.

    gt, trk: parsed rows (G and T of them); gt_boxes (G, 7), trk_boxes (T, 7): lidar boxes
    ``(x, y, z, l, w, h, yaw)``; gt_match (G,): row of the tracker box matched to each ground-truth row,
    -1 a miss, :data:`NOT_SCORED`; trk_match (T,): matched ground-truth row, -1 a false positive,
    :data:`NOT_SCORED`; trk_idsw (T,): the box took over an object last matched to another id;
    has_gt: the root has labels for the sequence (without them nothing is matched or marked).
    """

    seq: str
    tracker: str
    num_frames: int
    calib: Calib
    gt: TrackRows
    trk: TrackRows
    gt_boxes: NDArray[np.float64]
    trk_boxes: NDArray[np.float64]
    gt_match: NDArray[np.int64]
    trk_match: NDArray[np.int64]
    trk_idsw: NDArray[np.bool_]
    has_gt: bool

    def gt_rows(self, frame: int) -> NDArray[np.int64]:
        """Ground-truth rows of a frame, DontCare left out (file order)."""
        return np.flatnonzero((self.gt.frame == frame) & (self.gt.type != "dontcare"))

    def trk_rows(self, frame: int) -> NDArray[np.int64]:
        """Tracker rows of a frame (file order)."""
        return np.flatnonzero(self.trk.frame == frame)

    def counts(self, frame: int) -> tuple[int, int, int, int]:
        """(TP, FP, misses, identity switches) of a frame."""
        g, t = self.gt_rows(frame), self.trk_rows(frame)
        m = self.trk_match[t]
        return int((m >= 0).sum()), int((m == -1).sum()), int((self.gt_match[g] == -1).sum()), int(
            self.trk_idsw[t].sum()
        )


def _frame_groups(
    frame: NDArray[np.int64], mask: NDArray[np.bool_], num_frames: int
) -> list[NDArray[np.int64]]:
    """Row indices of the masked rows, one array per frame 0..num_frames-1, file order within a frame."""
    idx = np.flatnonzero(mask)
    idx = idx[np.argsort(frame[idx], kind="stable")]
    bounds = np.searchsorted(frame[idx], np.arange(num_frames + 1))
    return [idx[bounds[t] : bounds[t + 1]] for t in range(num_frames)]


def load_sequence(
    root: TrackingRoot,
    results: Path,
    tracker: str,
    seq: str,
    sim: str = "bev",
    iou: float = 0.5,
    classes: tuple[str, ...] = ("car", "pedestrian", "cyclist"),
) -> ShowSequence:
    """Read ``results/SSSS.txt`` and the root's labels / calib of ``seq`` and match them frame by frame."""
    n = sequence_lengths(root, [seq])[seq]
    if n == 0:
        raise DftInputError(root.path, f"sequence {seq} has no labels, scans, oxts or seqmap entry here")
    if not root.has_calib(seq):
        raise DftInputError(root.calib_path(seq), "calibration missing (needed to draw boxes from above)")
    calib = root.calib(seq)
    trk_path = Path(results) / f"{seq}.txt"
    if not trk_path.is_file():
        raise DftInputError(trk_path, f"tracker {tracker} has no result file for sequence {seq}")
    trk = read_tracking_file(trk_path, n)
    has_gt = root.has_labels(seq)
    gt = read_tracking_file(root.label_path(seq), n) if has_gt else empty_rows(root.label_path(seq))
    gt_boxes, trk_boxes = lidar_boxes(gt, calib), lidar_boxes(trk, calib)
    gt_match = np.full(len(gt), NOT_SCORED, dtype=np.int64)
    trk_match = np.full(len(trk), NOT_SCORED, dtype=np.int64)
    idsw = np.zeros(len(trk), dtype=bool)
    if has_gt:
        scored = scored_sequence(seq, n, sim, gt, trk, calib)
        for c in classes:
            types = CLASS_RULES[c].types
            gt_groups = _frame_groups(gt.frame, np.isin(gt.type, types) & (gt.track_id >= 0), n)
            trk_groups = _frame_groups(trk.frame, np.isin(trk.type, types) & (trk.track_id >= 0), n)
            sims = scored.frame_similarities(gt_groups, trk_groups)
            matches = clear_matches(
                [gt.track_id[g] for g in gt_groups], [trk.track_id[k] for k in trk_groups], sims, iou
            )
            for g, k, m in zip(gt_groups, trk_groups, matches, strict=True):
                gt_match[g], trk_match[k], idsw[k] = -1, -1, m.idsw
                hit_g, hit_k = m.gt_match >= 0, m.trk_match >= 0
                gt_match[g[hit_g]] = k[m.gt_match[hit_g]]
                trk_match[k[hit_k]] = g[m.trk_match[hit_k]]
    return ShowSequence(
        seq, tracker, n, calib, gt, trk, gt_boxes, trk_boxes, gt_match, trk_match, idsw, has_gt
    )
