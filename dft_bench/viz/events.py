"""Per-frame matching of tracker boxes to ground truth, by CLEAR MOT's rule, for pictures of the results.

Frame by frame, the similarity matrix (ground truth x tracker) is thresholded at ``threshold``; a pair
that was matched in the previous frame gets a bonus of 1000, so established matches are kept (CLEAR's
continuity rule, as TrackEval's CLEAR computes it), and the Hungarian method picks the matching. Then:

- a tracker box left unmatched is a false positive (FP);
- a ground-truth box left unmatched is a miss;
- a matched ground-truth object whose tracker id differs from the one it was last matched to (in any
  earlier frame) is an identity switch, marked on the tracker box that took it over.

The counts summed over a sequence equal TrackEval's CLR_TP / CLR_FP / CLR_FN / IDSW on the same data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

_EPS = float(np.finfo("float").eps)


@dataclass(frozen=True)
class FrameMatch:
    """One frame's outcome; indices are positions in that frame's ground-truth / tracker arrays.

    gt_match: (G_t,) tracker position matched to each ground-truth box, -1 for a miss; trk_match: (T_t,)
    ground-truth position matched to each tracker box, -1 for a false positive; idsw: (T_t,) bool, the
    tracker box took over a ground-truth object last matched to another id.
    """

    gt_match: NDArray[np.int64]
    trk_match: NDArray[np.int64]
    idsw: NDArray[np.bool_]

    @property
    def tp(self) -> int:
        return int((self.trk_match >= 0).sum())

    @property
    def fp(self) -> int:
        return int((self.trk_match < 0).sum())

    @property
    def misses(self) -> int:
        return int((self.gt_match < 0).sum())

    @property
    def switches(self) -> int:
        return int(self.idsw.sum())


def clear_matches(
    gt_ids: list[NDArray[np.integer]],
    trk_ids: list[NDArray[np.integer]],
    similarity: list[NDArray[np.floating]],
    threshold: float = 0.5,
) -> list[FrameMatch]:
    """Match every frame t of one class: ``gt_ids[t]`` (G_t,), ``trk_ids[t]`` (T_t,) object ids (any
    integers, unique within a frame) and ``similarity[t]`` (G_t, T_t), e.g. BEV IoU."""
    last_match: dict[int, int] = {}  # ground-truth id -> tracker id it was last matched to
    prev_frame: dict[int, int] = {}  # the same, for the previous frame only
    out: list[FrameMatch] = []
    for g_ids, t_ids, sim in zip(gt_ids, trk_ids, similarity, strict=True):
        g_ids = np.asarray(g_ids, dtype=np.int64)
        t_ids = np.asarray(t_ids, dtype=np.int64)
        sim = np.asarray(sim, dtype=np.float64).reshape(len(g_ids), len(t_ids))
        gt_match = np.full(len(g_ids), -1, dtype=np.int64)
        trk_match = np.full(len(t_ids), -1, dtype=np.int64)
        idsw = np.zeros(len(t_ids), dtype=bool)
        if len(g_ids) and len(t_ids):
            current: dict[int, int] = {}
            kept = np.array([[prev_frame.get(int(g)) == int(t) for t in t_ids] for g in g_ids], dtype=bool)
            score = 1000.0 * kept + sim
            score[sim < threshold - _EPS] = 0.0
            rows, cols = linear_sum_assignment(-score)
            ok = score[rows, cols] > _EPS
            for r, c in zip(rows[ok], cols[ok], strict=True):
                g, t = int(g_ids[r]), int(t_ids[c])
                gt_match[r], trk_match[c] = c, r
                idsw[c] = g in last_match and last_match[g] != t
                current[g] = t
            last_match.update(current)
            prev_frame = current  # as in TrackEval, a frame without boxes on one side keeps the last one
        out.append(FrameMatch(gt_match, trk_match, idsw))
    return out
