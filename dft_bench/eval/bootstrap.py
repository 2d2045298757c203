"""Paired-bootstrap intervals of HOTA, DetA and AssA: pure functions on per-unit TrackEval results.

A *unit* is a sequence, or a window of consecutive frames of one, scored on its own by TrackEval's
``HOTA.eval_sequence``. A resample draws U units with replacement out of U; its score is what
``trackeval.metrics.HOTA().combine_sequences`` gives over that multiset of units: per alpha the
``HOTA_TP`` / ``HOTA_FN`` / ``HOTA_FP`` are summed, AssA is the ``HOTA_TP``-weighted mean of the units'
AssA (divided by max(1, TP)), DetA = TP / max(1, TP + FN + FP), HOTA = sqrt(DetA AssA), and the figure
is the mean over the 19 alphas, in percent. Every tracker (and class) of a set is resampled with the same
draws, so the difference of two trackers gets its own interval (paired). Intervals are percentile
intervals. Arrays: ``(U, A)`` per unit and alpha, ``(B, U)`` multiplicities, ``(B,)`` resampled scores.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The scores that get intervals.
CI_FIELDS = ("HOTA", "DetA", "AssA")


@dataclass(frozen=True)
class BootstrapConfig:
    """``n_boot`` resamples, a ``level`` interval; a set with fewer than ``min_sequences`` sequences is
    resampled in windows of ``window_frames`` consecutive frames (see :func:`frame_windows`)."""

    n_boot: int = 1000
    level: float = 0.95
    min_sequences: int = 10
    window_frames: int = 10

    def __post_init__(self) -> None:
        if self.n_boot < 1 or self.min_sequences < 1 or self.window_frames < 1:
            raise ValueError("n_boot, min_sequences and window_frames must be >= 1")
        if not 0.0 < self.level < 1.0:
            raise ValueError(f"level must be in (0, 1), got {self.level}")


@dataclass(frozen=True)
class UnitCounts:
    """One tracker's and class's units: ``tp``, ``fn``, ``fp`` (U, A) HOTA_TP / FN / FP and
    ``ass_tp`` (U, A) = AssA * HOTA_TP (the weighted sum combine_sequences divides)."""

    tp: NDArray[np.float64]
    fn: NDArray[np.float64]
    fp: NDArray[np.float64]
    ass_tp: NDArray[np.float64]

    @property
    def n_units(self) -> int:
        return int(self.tp.shape[0])


def unit_counts(results: Sequence[Mapping[str, Any]]) -> UnitCounts:
    """Stack TrackEval HOTA result dicts (one per unit, arrays over alpha) into :class:`UnitCounts`."""
    if not results:
        raise ValueError("no units to resample")

    def stack(field: str) -> NDArray[np.float64]:
        return np.stack([np.asarray(r[field], dtype=np.float64) for r in results])

    tp = stack("HOTA_TP")
    return UnitCounts(tp, stack("HOTA_FN"), stack("HOTA_FP"), stack("AssA") * tp)


def resample_weights(n_units: int, n_boot: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """(n_boot, n_units) multiplicities: row b counts how often each unit is in resample b (rows sum to
    n_units)."""
    draws = rng.integers(0, n_units, size=(n_boot, n_units))
    flat = draws + n_units * np.arange(n_boot)[:, None]
    return np.bincount(flat.ravel(), minlength=n_boot * n_units).reshape(n_boot, n_units)


def recombine(units: UnitCounts, weights: NDArray[np.integer]) -> dict[str, NDArray[np.float64]]:
    """HOTA, DetA, AssA (percent, mean over alpha), shape (B,), of the multisets ``weights`` (B, U)."""
    w = np.asarray(weights, dtype=np.float64)
    tp, fn, fp, ass_tp = (w @ a for a in (units.tp, units.fn, units.fp, units.ass_tp))
    det_a = tp / np.maximum(1.0, tp + fn + fp)
    ass_a = ass_tp / np.maximum(1.0, tp)
    hota = np.sqrt(det_a * ass_a)
    return {"HOTA": 100.0 * hota.mean(axis=1), "DetA": 100.0 * det_a.mean(axis=1),
            "AssA": 100.0 * ass_a.mean(axis=1)}


def full_sample(units: UnitCounts) -> dict[str, float]:
    """HOTA, DetA, AssA (percent) of all units once: TrackEval's combined figure over those units."""
    return {f: float(v[0]) for f, v in recombine(units, np.ones((1, units.n_units))).items()}


def percentile_interval(samples: NDArray[np.floating], level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of the samples (B,)."""
    tail = 50.0 * (1.0 - level)
    lo, hi = np.percentile(np.asarray(samples, dtype=np.float64), [tail, 100.0 - tail])
    return float(lo), float(hi)


def shifted_samples(
    units: UnitCounts, point: Mapping[str, float], weights: NDArray[np.integer]
) -> dict[str, NDArray[np.float64]]:
    """The resampled HOTA, DetA, AssA (B,) of ``units`` under ``weights`` (B, U), each moved by (reported
    ``point`` - full-sample recombination). The move is zero when the units are the sequences the figure
    was combined from; with frame windows it removes what the cut changes (associations across a window
    boundary), so that the interval sits around the reported figure."""
    full = full_sample(units)
    boot = recombine(units, weights)
    return {f: boot[f] + (float(point[f]) - full[f]) for f in CI_FIELDS}


@dataclass(frozen=True)
class SetIntervals:
    """Intervals of one set: ``intervals[tracker][class]["HOTA_ci"] = [lo, hi]`` (and DetA_ci, AssA_ci);
    ``differences[tracker][class]`` = ``{"HOTA": d, "HOTA_ci": [lo, hi], ...}``, tracker minus baseline,
    for every tracker but the baseline (empty without one); ``samples[tracker][class][field]`` (B,) the
    shifted resampled scores, for further paired comparisons."""

    intervals: dict[str, dict[str, dict[str, list[float]]]]
    differences: dict[str, dict[str, dict[str, Any]]]
    samples: dict[str, dict[str, dict[str, NDArray[np.float64]]]]


def paired_intervals(
    units: Mapping[str, Mapping[str, UnitCounts]],
    points: Mapping[str, Mapping[str, Mapping[str, float]]],
    weights: NDArray[np.integer],
    baseline: str | None,
    level: float = 0.95,
) -> SetIntervals:
    """Intervals of every tracker and class of ``units`` ``{tracker: {class: UnitCounts}}``, all resampled
    with the same ``weights`` (B, U) (:func:`shifted_samples` around the reported ``points``
    ``{tracker: {class: {field: value}}}``), and of each tracker's difference to ``baseline``. Score
    intervals are clipped to [0, 100]."""
    samples = {key: {c: shifted_samples(u, points[key][c], weights) for c, u in per_cls.items()}
               for key, per_cls in units.items()}
    intervals = {
        key: {c: {f"{f}_ci": _clipped(percentile_interval(s[f], level), 0.0, 100.0) for f in CI_FIELDS}
              for c, s in per_cls.items()}
        for key, per_cls in samples.items()
    }
    differences: dict[str, dict[str, dict[str, Any]]] = {}
    if baseline is not None and baseline in samples:
        base = samples[baseline]
        for key, per_cls in samples.items():
            if key == baseline:
                continue
            differences[key] = {}
            for c, s in per_cls.items():
                d: dict[str, Any] = {}
                for f in CI_FIELDS:
                    d[f] = float(points[key][c][f] - points[baseline][c][f])
                    d[f"{f}_ci"] = _clipped(percentile_interval(s[f] - base[c][f], level), -100.0, 100.0)
                differences[key][c] = d
    return SetIntervals(intervals, differences, samples)


def _clipped(interval: tuple[float, float], lo: float, hi: float) -> list[float]:
    return [min(max(v, lo), hi) for v in interval]


def frame_windows(num_frames: int, window: int) -> list[tuple[int, int]]:
    """Consecutive ``[start, stop)`` windows covering 0..num_frames: max(1, num_frames // window) of
    them, lengths within one frame of each other (so each is about ``window`` frames, none shorter)."""
    if num_frames < 1:
        return []
    k = max(1, num_frames // window)
    edges = np.linspace(0, num_frames, k + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def window_data(data: Mapping[str, Any], start: int, stop: int) -> dict[str, Any]:
    """TrackEval's per-sequence data dict cut to timesteps ``[start, stop)``: the same boxes, similarities
    and track identities, ids relabelled 0..n-1 over the window (HOTA does not depend on the labels)."""
    out: dict[str, Any] = {k: list(data[k][start:stop]) for k in
                           ("gt_dets", "tracker_dets", "tracker_confidences", "similarity_scores")}
    for ids_key, count_key in (("gt_ids", "num_gt_ids"), ("tracker_ids", "num_tracker_ids")):
        ids = data[ids_key][start:stop]
        present = np.unique(np.concatenate(ids)) if ids else np.zeros(0, dtype=np.int64)
        out[ids_key] = [np.searchsorted(present, i).astype(np.int64) for i in ids]
        out[count_key] = int(present.size)
    out["num_gt_dets"] = int(sum(len(i) for i in out["gt_ids"]))
    out["num_tracker_dets"] = int(sum(len(i) for i in out["tracker_ids"]))
    out["num_timesteps"] = stop - start
    out["seq"] = f"{data['seq']}[{start}:{stop}]"
    return out
