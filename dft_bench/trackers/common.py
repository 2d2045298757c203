"""What every bundled tracker shares: class gating, matching and track ids (the per-frame records are in
:mod:`dft_bench.records`).

All boxes are lidar boxes ``(x, y, z, l, w, h, yaw)`` of the current frame (``(M, 7)`` float64).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.records import TrackOutput

TRACKED_CLASSES = ("Car", "Pedestrian", "Cyclist")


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
