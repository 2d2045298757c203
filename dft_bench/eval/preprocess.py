"""KITTI's preprocessing, re-implemented from TrackEval's Kitti2DBox for any class and similarity.

For one class of one sequence, frame by frame:

1. Ground truth of the class or of a distractor type (``ClassRule``), with a non-negative id; tracker rows
   of the class with a non-negative id. DontCare rows are ignore regions.
2. Tracker and ground truth are matched (Hungarian, similarity >= the distractor threshold); a tracker
   box matched to a distractor, or to ground truth occluded > 2 or truncated > 0, is removed.
3. An unmatched tracker box of image height <= 25 px, or with more than half its image area inside a
   DontCare region, is removed.
4. Only ground truth of the class itself, not occluded / truncated beyond the limits, is kept.

Ids are then relabelled 0..n-1 in sorted order. The result is TrackEval's documented per-sequence data
dict, which its metrics consume. With the 2D IoU and threshold 0.5 this is exactly Kitti2DBox (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.eval.config import ClassRule, EvalConfig
from dft_bench.eval.kitti3d import ScoredSequence, image_box_iou

_EPS = float(np.finfo("float").eps)


def _frame_groups(
    frame: NDArray[np.int64], mask: NDArray[np.bool_], num_frames: int
) -> list[NDArray[np.int64]]:
    """Row indices (file order) of the masked rows, one array per frame."""
    idx = np.flatnonzero(mask)
    order = idx[np.argsort(frame[idx], kind="stable")]
    bounds = np.searchsorted(frame[order], np.arange(num_frames + 1))
    return [order[bounds[t] : bounds[t + 1]] for t in range(num_frames)]


def _matched_pairs(scores: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Hungarian matching maximising the (already thresholded, >= 0) scores; pairs with score > eps.

    When the non-zero scores already form a matching (at most one per row and column) that matching is the
    unique optimum and is returned without the solver."""
    nz = scores > _EPS
    if not nz.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if (nz.sum(axis=0) <= 1).all() and (nz.sum(axis=1) <= 1).all():
        rows, cols = np.nonzero(nz)
        return rows.astype(np.int64), cols.astype(np.int64)
    rows, cols = linear_sum_assignment(-scores)
    ok = scores[rows, cols] > _EPS
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


def _relabel(ids: list[NDArray[np.int64]]) -> tuple[list[NDArray[np.int64]], int]:
    present = np.unique(np.concatenate(ids)) if ids else np.zeros(0, dtype=np.int64)
    return [np.searchsorted(present, i).astype(np.int64) for i in ids], int(present.size)


@dataclass(frozen=True)
class FrameSimilarities:
    """Each frame's rows of the classes (ground truth incl. distractors, tracker), file order, and their
    similarity (G_t, T_t)."""

    gt_groups: list[NDArray[np.int64]]
    trk_groups: list[NDArray[np.int64]]
    sims: list[NDArray[np.float64]]


def _selections(
    scored: ScoredSequence, rules: Sequence[ClassRule]
) -> tuple[list[NDArray[np.bool_]], list[NDArray[np.bool_]]]:
    gt, trk = scored.gt, scored.trk
    gt_sel = [np.isin(gt.type, (*r.types, *r.distractors)) & (gt.track_id >= 0) for r in rules]
    trk_sel = [np.isin(trk.type, r.types) & (trk.track_id >= 0) for r in rules]
    return gt_sel, trk_sel


def frame_similarities(scored: ScoredSequence, rules: Sequence[ClassRule]) -> FrameSimilarities:
    """Similarities of every frame, computed once for the rows of all the classes."""
    gt_sel, trk_sel = _selections(scored, rules)
    n = scored.num_frames
    gt_groups = _frame_groups(scored.gt.frame, np.logical_or.reduce(gt_sel), n)
    trk_groups = _frame_groups(scored.trk.frame, np.logical_or.reduce(trk_sel), n)
    return FrameSimilarities(gt_groups, trk_groups, scored.frame_similarities(gt_groups, trk_groups))


def preprocess_sequence(
    scored: ScoredSequence,
    rules: Sequence[ClassRule],
    cfg: EvalConfig,
    frames: FrameSimilarities | None = None,
    keep: NDArray[np.bool_] | None = None,
    cache: dict[tuple[int, bytes], list[_Frame]] | None = None,
) -> list[dict[str, Any]]:
    """TrackEval's preprocessed data dicts of one sequence, one per class rule (see the module docstring).

    ``frames``: the :func:`frame_similarities` of these rules, if already computed; ``keep`` (T,): score
    only these tracker rows (as if the others were not in the file); ``cache``: a dict kept across calls
    that differ only in ``keep`` (sAMOTA's score thresholds): a frame whose kept rows are unchanged is
    not preprocessed again."""
    gt, n = scored.gt, scored.num_frames
    frames = frames or frame_similarities(scored, rules)
    gt_sel, trk_sel = _selections(scored, rules)
    dc_groups = _frame_groups(gt.frame, gt.type == "dontcare", n)
    occluded = (gt.occlusion > cfg.max_occlusion + _EPS) | (gt.truncation > cfg.max_truncation + _EPS)
    ignored = [~np.isin(gt.type, r.types) | occluded for r in rules]
    out: list[list[_Frame]] = [[] for _ in rules]
    for t in range(n):
        g_all, k_all, sim_all = frames.gt_groups[t], frames.trk_groups[t], frames.sims[t]
        key = None
        if keep is not None:
            kept = keep[k_all]
            k_all, sim_all = k_all[kept], sim_all[:, kept]
            key = (t, kept.tobytes())
        if cache is not None and key in cache:
            done = cache[key]
        else:
            done = []
            for c in range(len(rules)):
                gm, km = gt_sel[c][g_all], trk_sel[c][k_all]
                sim = sim_all[gm][:, km]
                done.append(_frame(scored, cfg, g_all[gm], k_all[km], sim, dc_groups[t], ignored[c]))
            if cache is not None and key is not None:
                cache[key] = done
        for c, result in enumerate(done):
            out[c].append(result)
    return [_data(frames_c, scored.seq, n) for frames_c in out]


@dataclass(frozen=True)
class _Frame:
    """One frame of one class after preprocessing: kept ids (original), image boxes, confidences and the
    similarity (G, T) of the kept rows."""

    gt_ids: NDArray[np.int64]
    trk_ids: NDArray[np.int64]
    gt_dets: NDArray[np.float64]
    trk_dets: NDArray[np.float64]
    confidences: NDArray[np.float64]
    sim: NDArray[np.float64]


def _data(frames: list[_Frame], seq: str, n: int) -> dict[str, Any]:
    """TrackEval's data dict of one class, ids relabelled 0..n-1 in sorted order."""
    gt_ids, num_gt_ids = _relabel([f.gt_ids for f in frames])
    trk_ids, num_trk_ids = _relabel([f.trk_ids for f in frames])
    return {
        "gt_ids": gt_ids,
        "tracker_ids": trk_ids,
        "gt_dets": [f.gt_dets for f in frames],
        "tracker_dets": [f.trk_dets for f in frames],
        "tracker_confidences": [f.confidences for f in frames],
        "similarity_scores": [f.sim for f in frames],
        "num_gt_dets": int(sum(len(i) for i in gt_ids)),
        "num_tracker_dets": int(sum(len(i) for i in trk_ids)),
        "num_gt_ids": num_gt_ids,
        "num_tracker_ids": num_trk_ids,
        "num_timesteps": n,
        "seq": seq,
    }


def _frame(
    scored: ScoredSequence,
    cfg: EvalConfig,
    g: NDArray[np.int64],
    k: NDArray[np.int64],
    sim: NDArray[np.float64],
    dc: NDArray[np.int64],
    ignored_gt: NDArray[np.bool_],
) -> _Frame:
    """Steps 2-4 for one frame: ground-truth rows g, tracker rows k, their similarity (G, T)."""
    remove = np.zeros(len(k), dtype=bool)
    unmatched = np.ones(len(k), dtype=bool)
    if len(g) and len(k):
        threshold = cfg.distractor_threshold
        rows, cols = _matched_pairs(np.where(sim < threshold - _EPS, 0.0, sim))
        remove[cols[ignored_gt[g[rows]]]] = True
        unmatched[cols] = False
    if unmatched.any():
        cand = np.flatnonzero(unmatched)
        boxes = scored.trk_image[k[cand]]
        drop = boxes[:, 3] - boxes[:, 1] <= cfg.min_height + _EPS
        if len(dc):
            ioa = image_box_iou(boxes, scored.gt.box2d[dc], do_ioa=True)
            drop |= (ioa > cfg.dontcare_ioa + _EPS).any(axis=1)
        remove[cand[drop]] = True
    kk = k[~remove]
    gk = ~ignored_gt[g]
    return _Frame(
        scored.gt.track_id[g[gk]], scored.trk.track_id[kk], scored.gt_image[g[gk]], scored.trk_image[kk],
        scored.trk.score[kk], sim[gk][:, ~remove],
    )
