"""AB3DMOT's 3D MOT metrics: sAMOTA, AMOTA and AMOTP over recall points (Weng et al., AB3DMOT, 2020), in two
protocols (``EvalConfig.samota_protocol``; docs/eval.md, "sAMOTA: the AB3DMOT protocol"):

- ``ab3dmot`` (default): AB3DMOT's own ``scripts/KITTI/evaluate.py``, figure for figure
  (:mod:`dft_bench.eval.ab3dmot_protocol`), in its 3D or 2D mode.
- ``dft``: the same recall-point construction on the project's own evaluation path, 3D only:

  1. Each tracker box's score becomes its track's mean score (tracks are kept or dropped whole).
  2. A first CLEAR pass over everything (3D IoU >= the sAMOTA threshold, default 0.25) gives the scores of
     the matched boxes; sorted high to low, the score at which the matched count first reaches recall
     r = k / L (k = 1..L, L = 40) is that recall point's threshold (AB3DMOT's ``getThresholds``).
  3. For each threshold, the tracks with mean score >= it are scored again (KITTI preprocessing, then
     TrackEval's CLEAR), giving MOTA_r = 1 - (FN + FP + IDSW) / n_gt, MOTP_r (mean IoU of the matches) and
     sMOTA_r = min(1, max(0, 1 - (FN + FP + IDSW - (1 - r) n_gt) / (r n_gt))).
  4. sAMOTA, AMOTA, AMOTP are the sums over the recall points divided by L (points never reached add 0).

  It differs from the script on purpose: the matching and ignore rules are the KITTI preprocessing the HOTA
  path uses (lidar-frame 3D IoU through the calibration, Person as the pedestrian distractor, n_gt counts
  only the ground truth actually scored, where the script also counts matches to ignored ground truth),
  CLEAR is TrackEval's (matches kept from the previous frame first), and no state carries over between the
  passes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import trackeval
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from dft_bench.eval.ab3dmot_protocol import (
    Ab3dmotSettings,
    ClearResult,
    SamotaResult,
    evaluate_class,
    get_thresholds,
)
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
    """AB3DMOT's ``getThresholds`` (:func:`~dft_bench.eval.ab3dmot_protocol.get_thresholds`): score
    thresholds and their recall points r = k / points, 1 <= k <= points."""
    thresholds, recalls = get_thresholds(scores, num_gt, points)
    return thresholds[:points], recalls[:points]


def samota_scores(
    sequences: dict[str, ScoredSequence],
    rule: ClassRule,
    cfg: EvalConfig,
    on_point: Callable[[], None] | None = None,
) -> SamotaResult:
    """sAMOTA of one class over the sequences in ``cfg.samota_protocol``; ``on_point`` is called after each
    recall point is scored. The ``dft`` protocol needs sequences with 3D IoU similarity; ``ab3dmot`` reads
    only their rows (its overlaps are its own)."""
    if cfg.samota_protocol == "ab3dmot":
        st = Ab3dmotSettings(
            sim=cfg.samota_sim, iou=cfg.samota_threshold, points=cfg.samota_points,
            max_occlusion=cfg.max_occlusion, max_truncation=cfg.max_truncation, min_height=cfg.min_height,
            dontcare_ioa=cfg.dontcare_ioa,
        )
        runs = [(sc.gt, sc.trk, sc.num_frames) for sc in sequences.values()]
        return evaluate_class(runs, rule.name, st, on_point)
    return _dft_scores(sequences, rule, cfg, on_point)


def _dft_point(comb: dict[str, Any], threshold: float, r: float, num_gt: int, frames: int) -> ClearResult:
    """A recall point of the ``dft`` protocol from TrackEval's combined CLEAR (counts it has no notion of,
    such as ignored objects and trajectories, are None)."""
    errors = comb["CLR_FN"] + comb["CLR_FP"] + comb["IDSW"]
    tp, fp, fn = int(comb["CLR_TP"]), int(comb["CLR_FP"]), int(comb["CLR_FN"])
    return ClearResult(
        threshold=float(threshold), recall_point=float(r),
        sMOTA=min(1.0, max(0.0, 1.0 - (errors - (1.0 - r) * num_gt) / (r * num_gt))),
        MOTA=1.0 - errors / num_gt, MOTP=float(comb["MOTP"]), MOTAL=float(comb["MOTAL"]),
        MODA=float(comb["MODA"]), MODP=None, recall=float(comb["CLR_Re"]), precision=float(comb["CLR_Pr"]),
        F1=float(comb["CLR_F1"]), FAR=fp / frames, MT=float(comb["MTR"]), PT=float(comb["PTR"]),
        ML=float(comb["MLR"]), TP=tp, ignored_TP=None, FP=fp, FN=fn, ignored_FN=None, IDS=int(comb["IDSW"]),
        FRAG=int(comb["Frag"]), gt_objects=tp + fn, ignored_gt_objects=None,
        gt_trajectories=int(comb["MT"] + comb["PT"] + comb["ML"]), tracker_objects=tp + fp,
        ignored_tracker_objects=None, tracker_trajectories=None,
    )


def _dft_scores(
    sequences: dict[str, ScoredSequence],
    rule: ClassRule,
    cfg: EvalConfig,
    on_point: Callable[[], None] | None = None,
) -> SamotaResult:
    """The ``dft`` protocol (module docstring); sequences must carry 3D IoU similarity."""
    iou = cfg.samota_threshold
    cfg = replace(cfg, sim="3d")  # the 3D distractor threshold, whatever the run's --sim
    clear = trackeval.metrics.CLEAR({"THRESHOLD": iou, "PRINT_CONFIG": False})
    averaged, frames = {}, {}
    for s, sc in sequences.items():
        mean = track_mean_scores(sc.trk, rule)
        averaged[s] = (replace(sc, trk=replace(sc.trk, score=mean)), mean)
        frames[s] = frame_similarities(averaged[s][0], [rule])
    first = {s: preprocess_sequence(sc, [rule], cfg, frames[s])[0] for s, (sc, _) in averaged.items()}
    num_gt = sum(d["num_gt_dets"] for d in first.values())
    scores = [c for d in first.values() for c in matched_confidences(d, iou)]
    n_frames = sum(sc.num_frames for sc in sequences.values())
    if num_gt == 0 or not scores:
        return SamotaResult("dft", "3d", iou, cfg.samota_points, (), None, 0.0, 0.0, 0.0)
    thresholds, recalls = recall_thresholds(scores, num_gt, cfg.samota_points)
    eval_clear = type(clear).eval_sequence.__wrapped__
    combined: dict[float, dict[str, Any]] = {}  # tied scores give the same threshold more than once
    caches: dict[str, dict] = {s: {} for s in averaged}  # frames whose kept rows did not change
    curve: list[ClearResult] = []
    for thr, r in zip(thresholds, recalls, strict=True):
        if thr not in combined:
            res = {}
            for s, (sc, mean) in averaged.items():
                data = preprocess_sequence(sc, [rule], cfg, frames[s], keep=mean >= thr, cache=caches[s])[0]
                res[s] = eval_clear(clear, data)
            combined[thr] = clear.combine_sequences(res)
        curve.append(_dft_point(combined[thr], thr, r, num_gt, n_frames))
        if on_point is not None:
            on_point()
    best = max(curve, key=lambda p: p.MOTA)
    points = cfg.samota_points
    return SamotaResult(
        "dft", "3d", iou, points, tuple(curve), best, sum(p.sMOTA for p in curve) / points,
        sum(p.MOTA for p in curve) / points, sum(p.MOTP for p in curve) / points,
    )
