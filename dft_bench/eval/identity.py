"""Identity metrics (IDTP, IDFN, IDFP, IDR, IDP, IDF1) in memory linear in the rows, equal to TrackEval's.

TrackEval's ``Identity.eval_sequence`` solves a dense ``(G + T) x (G + T)`` assignment (G ground-truth and
T tracker ids): a real pair (g, t) costs ``n_g + n_t - 2 m_gt`` (``n``: boxes of the id, ``m_gt``: frames in
which the two overlap by at least the threshold), an unmatched id costs its boxes. Every assignment
therefore costs ``sum(n_g) + sum(n_t) - 2 * sum(m over the matched pairs)``, so the optimum is a maximum
weight bipartite matching on the potential-match counts ``m`` alone, and

    IDTP = that weight,  IDFN = sum(n_g) - IDTP,  IDFP = sum(n_t) - IDTP.

Only the pairs that overlap in some frame are edges (``m > 0``): ids that overlap nothing stay unmatched,
and a pair with ``m = 0`` adds nothing. The matching runs on the sparse edges with
:func:`scipy.sparse.csgraph.min_weight_full_bipartite_matching`: each ground-truth id gets a private
dummy column so that a full matching always exists, an edge costs ``C - m`` and a dummy ``C``
(``C = max m + 1``, all weights positive), and a full matching of minimum cost ``G' C - sum m`` is one of
maximum ``sum m``. The counts are integers (exact in float64), so the optimum equals TrackEval's exactly.
Memory is linear in the number of overlapping (ground truth, tracker) box pairs and ids.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching

INTEGER_FIELDS = ("IDTP", "IDFN", "IDFP")
FLOAT_FIELDS = ("IDF1", "IDR", "IDP")


def potential_matches(
    data: dict[str, Any], threshold: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], csr_matrix]:
    """Boxes per ground-truth id (G,), boxes per tracker id (T,) and the sparse (G, T) counts of frames in
    which the two ids' boxes have similarity >= ``threshold`` (TrackEval's data dict of one sequence)."""
    n_gt, n_trk = int(data["num_gt_ids"]), int(data["num_tracker_ids"])
    gt_ids = [np.asarray(g, dtype=np.int64) for g in data["gt_ids"]]
    trk_ids = [np.asarray(t, dtype=np.int64) for t in data["tracker_ids"]]
    rows, cols = [], []
    for g, t, sim in zip(gt_ids, trk_ids, data["similarity_scores"], strict=True):
        i, j = np.nonzero(np.greater_equal(sim, threshold))
        rows.append(g[i])
        cols.append(t[j])
    gt_count = np.bincount(np.concatenate([np.zeros(0, np.int64), *gt_ids]), minlength=n_gt)
    trk_count = np.bincount(np.concatenate([np.zeros(0, np.int64), *trk_ids]), minlength=n_trk)
    r = np.concatenate([np.zeros(0, np.int64), *rows])
    c = np.concatenate([np.zeros(0, np.int64), *cols])
    counts = coo_matrix((np.ones(r.size, dtype=np.int64), (r, c)), shape=(n_gt, n_trk)).tocsr()
    counts.sum_duplicates()
    return gt_count, trk_count, counts


def max_matching_weight(counts: csr_matrix) -> int:
    """The largest total of ``counts`` over a one-to-one matching of its rows to its columns (entries >= 0,
    sparse; rows and columns without an entry play no part)."""
    coo = counts.tocoo()
    keep = coo.data > 0
    r, c, m = coo.row[keep], coo.col[keep], coo.data[keep].astype(np.int64)
    if m.size == 0:
        return 0
    row_ids, r = np.unique(r, return_inverse=True)
    col_ids, c = np.unique(c, return_inverse=True)
    n_rows, n_cols = row_ids.size, col_ids.size
    big = int(m.max()) + 1
    weights = np.concatenate([big - m, np.full(n_rows, big, dtype=np.int64)]).astype(np.float64)
    rr = np.concatenate([r, np.arange(n_rows)])
    cc = np.concatenate([c, n_cols + np.arange(n_rows)])
    graph = csr_matrix((weights, (rr, cc)), shape=(n_rows, n_cols + n_rows))
    match_r, match_c = min_weight_full_bipartite_matching(graph)
    real = match_c < n_cols
    picked = np.asarray(graph[match_r[real], match_c[real]]).ravel()
    return int(round(float((big - picked).sum())))


def final_fields(res: dict[str, Any]) -> dict[str, Any]:
    """IDR, IDP and IDF1 from IDTP / IDFN / IDFP, by TrackEval's formulas (``res`` updated and returned)."""
    res["IDR"] = res["IDTP"] / np.maximum(1.0, res["IDTP"] + res["IDFN"])
    res["IDP"] = res["IDTP"] / np.maximum(1.0, res["IDTP"] + res["IDFP"])
    res["IDF1"] = res["IDTP"] / np.maximum(1.0, res["IDTP"] + 0.5 * res["IDFP"] + 0.5 * res["IDFN"])
    return res


class SparseIdentity:
    """Drop-in for ``trackeval.metrics.Identity`` (``eval_sequence``, ``combine_sequences``, the same
    result fields and values) that never builds a dense id x id matrix."""

    fields = (*FLOAT_FIELDS, *INTEGER_FIELDS)

    def __init__(self, threshold: float = 0.5) -> None:
        self.threshold = float(threshold)

    def eval_sequence(self, data: dict[str, Any]) -> dict[str, Any]:
        """One sequence's IDTP, IDFN, IDFP (ints) and IDR, IDP, IDF1 (fractions)."""
        res: dict[str, Any] = dict.fromkeys(self.fields, 0)
        if data["num_tracker_dets"] == 0:
            res["IDFN"] = int(data["num_gt_dets"])
            return res
        if data["num_gt_dets"] == 0:
            res["IDFP"] = int(data["num_tracker_dets"])
            return res
        gt_count, trk_count, counts = potential_matches(data, self.threshold)
        idtp = max_matching_weight(counts)
        res["IDTP"] = idtp
        res["IDFN"] = int(gt_count.sum()) - idtp
        res["IDFP"] = int(trk_count.sum()) - idtp
        return final_fields(res)

    def combine_sequences(self, all_res: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """Sequences combined as TrackEval does: IDTP / IDFN / IDFP summed, then the ratios."""
        res = {f: sum(r[f] for r in all_res.values()) for f in INTEGER_FIELDS}
        return final_fields(res)
