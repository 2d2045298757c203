"""AB3DMOT's 3D MOT metrics: sAMOTA, AMOTA and AMOTP over recall points (Weng et al., AB3DMOT, 2020).

As AB3DMOT's evaluation does it, for one class over all the sequences:

1. Each tracker box's score becomes its track's mean score (tracks are kept or dropped whole).
2. A first CLEAR pass over everything (3D IoU >= ``samota_iou``, default 0.25) gives the scores of the
   matched boxes; sorted high to low, the score at which the matched count first reaches recall
   r = k / L (k = 1..L, L = 40) is that recall point's threshold (AB3DMOT's ``getThresholds``).
3. For each threshold, the tracks with mean score >= it are scored again (KITTI preprocessing, then
   TrackEval's CLEAR), giving MOTA_r = 1 - (FN + FP + IDSW) / n_gt, MOTP_r (mean IoU of the matches) and
   sMOTA_r = min(1, max(0, 1 - (FN + FP + IDSW - (1 - r) n_gt) / (r n_gt))).
4. sAMOTA, AMOTA, AMOTP are the sums over the recall points divided by L (points never reached add 0).

Differences from AB3DMOT's script, on purpose: the matching and ignore rules are the same KITTI
preprocessing the HOTA path uses (so n_gt counts the ground truth actually scored; AB3DMOT's also counts
matches to ignored ground truth), and CLEAR is TrackEval's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import trackeval
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.eval.config import ClassRule, EvalConfig
from dft_bench.eval.data import TrackRows
from dft_bench.eval.kitti3d import ScoredSequence
from dft_bench.eval.preprocess import frame_similarities, preprocess_sequence

SAMOTA_FIELDS = ("sAMOTA", "AMOTA", "AMOTP")
_EPS = float(np.finfo("float").eps)


def track_mean_scores(trk: TrackRows, rule: ClassRule) -> NDArray[np.float64]:
    """Scores (T,) with each row of the class replaced by its track's mean score (other rows unchanged)."""
    out = trk.score.copy()
    sel = np.flatnonzero(np.isin(trk.type, rule.types))
    if sel.size:
        ids, inv = np.unique(trk.track_id[sel], return_inverse=True)
        total = np.bincount(inv, weights=trk.score[sel], minlength=ids.size)
        mean = total / np.bincount(inv, minlength=ids.size)
        out[sel] = mean[inv]
    return out


def matched_confidences(data: dict[str, Any], threshold: float) -> list[float]:
    """Confidences of the tracker boxes that CLEAR's association matches in a preprocessed sequence.

    The same association as ``trackeval.metrics.CLEAR`` (keep last frame's pairs first, then the best
    similarity, pairs below ``threshold`` excluded), which TrackEval does not expose."""
    out: list[float] = []
    prev = np.full(data["num_gt_ids"], np.nan)
    keys = ("gt_ids", "tracker_ids", "similarity_scores", "tracker_confidences")
    frames = zip(*(data[k] for k in keys), strict=True)
    for gt_ids, trk_ids, sim, conf in frames:
        if len(gt_ids) == 0 or len(trk_ids) == 0:
            continue  # CLEAR keeps last frame's pairs across such frames
        score = 1000.0 * (trk_ids[None, :] == prev[gt_ids[:, None]]) + sim
        score[sim < threshold - _EPS] = 0.0
        rows, cols = linear_sum_assignment(-score)
        ok = score[rows, cols] > _EPS
        rows, cols = rows[ok], cols[ok]
        prev[:] = np.nan
        prev[gt_ids[rows]] = trk_ids[cols]
        out.extend(float(c) for c in conf[cols])
    return out


def recall_thresholds(scores: list[float], num_gt: int, points: int) -> tuple[list[float], list[float]]:
    """AB3DMOT's ``getThresholds``: score thresholds and their recall points r = k / points, k >= 1."""
    s = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    thresholds: list[float] = []
    recalls: list[float] = []
    current = 0.0
    for i, score in enumerate(s):
        left = (i + 1) / num_gt
        last = i == len(s) - 1
        right = left if last else (i + 2) / num_gt
        if not last and (right - current) < (current - left):
            continue
        thresholds.append(float(score))
        recalls.append(current)
        current += 1.0 / points
    return thresholds[1 : points + 1], recalls[1 : points + 1]


def samota_scores(
    sequences: dict[str, ScoredSequence],
    rule: ClassRule,
    cfg: EvalConfig,
    on_point: Callable[[], None] | None = None,
) -> dict[str, dict[str, float]]:
    """``{"COMBINED_SEQ": {"sAMOTA", "AMOTA", "AMOTP"}}`` (fractions) of one class over the sequences,
    which must carry 3D IoU similarity; ``on_point`` is called after each recall point is scored."""
    cfg = replace(cfg, sim="3d")  # the 3D distractor threshold, whatever the run's --sim
    clear = trackeval.metrics.CLEAR({"THRESHOLD": cfg.samota_iou, "PRINT_CONFIG": False})
    averaged, frames = {}, {}
    for s, sc in sequences.items():
        mean = track_mean_scores(sc.trk, rule)
        averaged[s] = (replace(sc, trk=replace(sc.trk, score=mean)), mean)
        frames[s] = frame_similarities(averaged[s][0], [rule])
    first = {s: preprocess_sequence(sc, [rule], cfg, frames[s])[0] for s, (sc, _) in averaged.items()}
    num_gt = sum(d["num_gt_dets"] for d in first.values())
    scores = [c for d in first.values() for c in matched_confidences(d, cfg.samota_iou)]
    totals = {"sAMOTA": 0.0, "AMOTA": 0.0, "AMOTP": 0.0}
    if num_gt == 0 or not scores:
        return {"COMBINED_SEQ": totals}
    thresholds, recalls = recall_thresholds(scores, num_gt, cfg.samota_points)
    eval_clear = type(clear).eval_sequence.__wrapped__
    combined: dict[float, dict[str, Any]] = {}  # tied scores give the same threshold more than once
    caches: dict[str, dict] = {s: {} for s in averaged}  # frames whose kept rows did not change
    for thr, r in zip(thresholds, recalls, strict=True):
        if thr not in combined:
            res = {}
            for s, (sc, mean) in averaged.items():
                data = preprocess_sequence(sc, [rule], cfg, frames[s], keep=mean >= thr, cache=caches[s])[0]
                res[s] = eval_clear(clear, data)
            combined[thr] = clear.combine_sequences(res)
        comb = combined[thr]
        if on_point is not None:
            on_point()
        errors = comb["CLR_FN"] + comb["CLR_FP"] + comb["IDSW"]
        totals["AMOTA"] += 1.0 - errors / num_gt
        totals["sAMOTA"] += min(1.0, max(0.0, 1.0 - (errors - (1.0 - r) * num_gt) / (r * num_gt)))
        totals["AMOTP"] += float(comb["MOTP"])
    return {"COMBINED_SEQ": {k: v / cfg.samota_points for k, v in totals.items()}}
