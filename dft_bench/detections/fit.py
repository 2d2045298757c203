"""Fitting a :class:`~dft_bench.detections.model.DetectorModel` to a real detector's output matched to the
ground truth (:mod:`dft_bench.detections.matching`). Every estimate is a count ratio or an empirical
quantile, smoothed:

- chain probabilities of a cell (range x occlusion x truncated) shrink towards the (range x truncated)
  estimate, that towards the range bin's, that towards the class's, each with :data:`PSEUDO` pseudo-counts;
  the chain is counted on the tracks detected at least once, these counts giving each table's cell
  pattern; ``detectability_sigma``, the run-age factors (``recover_age_factor`` [miss age 1, ..., >= 6],
  ``miss_age_factor`` [hit age 1, 2, >= 3]), the end factors [frames to a segment's end 0, 1, 2] and each
  table's level are then fitted jointly by maximum
  likelihood with the tracks' latent detectability integrated out
  (:func:`dft_bench.detections.chain.fit_chain_ml`); ``points_factor`` is observed / predicted counts by
  points bin; ``p_hidden`` (per range bin of a track's nearest frame) is the never-detected tracks beyond
  what the fitted chain predicts, (N_never - E_never) / (N - E_never), clipped to [0, 1];
  ``max_forward``, the detector's reach, is the largest forward coordinate of a true positive's labelled box
  over all classes (the farthest labelled box's when there is none); the chain is counted on the rows
  within it;
- quantile tables of a bin with fewer than :data:`MIN_SAMPLES` samples use its range bin's pooled
  quantiles (those, when too few as well, the class's); normal scores of errors go through the marginals
  the simulation draws from (a row's quality level's quantiles interpolated in range,
  :func:`row_quantiles`); the copula's ``correlation`` is that of the normal scores; ``scale_sigma``
  and ``scale_memory`` (a grid) make the copula's mean pairwise correlation of |z| and its tail
  persistence (P(|z| > 1.96 next frame | now)) those of the data, each candidate measured on Monte Carlo
  draws (of the simulation's latent process, :mod:`dft_bench.detections.latent`) from the fit's seeded
  generator;
- a memory ``(w, rho_slow, rho_fast)`` is the least-squares fit (on a grid, weighted by pair counts) of
  ``w rho_slow^k + (1 - w) rho_fast^k`` to the correlations of the normal scores (through the fitted
  marginals) of a track's frames k apart, k in :data:`LAGS` (no memory with fewer than
  :data:`MIN_SAMPLES` lag-1 pairs);
- false-positive tracks link a class's false positives of consecutive frames (Hungarian, BEV centre gate
  :data:`LINK_GATES`); a track is anchored to the labelled object (any type) nearest its first detection
  when within ``anchor_radius``; its offset quantiles are per anchor type for the types with at least
  :data:`MIN_SAMPLES` anchored tracks, pooled for the others.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from dft_bench.detections.chain import (
    GH_W,
    GH_X,
    ChainEvents,
    ChainFit,
    all_miss_log,
    chain_events,
    conditional_logit,
    fit_chain_ml,
)
from dft_bench.detections.latent import Latent, innovation_correlation
from dft_bench.detections.matching import (
    FP,
    GATES,
    NEIGHBOURS,
    TP,
    ClassMatch,
    SequenceMatch,
    assign,
    match_sequence,
)
from dft_bench.detections.model import (
    LIFETIME_BINS,
    MODEL_VERSION,
    QUANTILE_LEVELS,
    AnchorOffset,
    ClassModel,
    DetectChain,
    DetectorModel,
    ErrorModel,
    FalsePositiveModel,
    NeighbourChain,
    ScoreModel,
    lifetime_bin,
    model_from_dict,
    model_to_dict,
)
from dft_bench.detections.sources import DETECTED_CLASSES
from dft_data.geometry import points_in_boxes, wrap_angle
from dft_data.kitti import TrackingRoot

PSEUDO = 3.0
#: Quality levels of the error and score tables: clear, occluded, truncated, each seen with one face or two.
QUALITY_LEVELS = 6
#: Two faces of a box are in view when the sensor's ray is more than 15 degrees off both box axes:
#: |sin(2 (yaw - azimuth))| above this.
TWO_FACES_SIN = 0.5
MIN_SAMPLES = 30
LINK_GATES = {"Car": 3.0, "Pedestrian": 1.5, "Cyclist": 2.0}


@dataclass(frozen=True)
class FitConfig:
    """Bins of the fit: range lower edges (m), points-in-box lower edges, anchor radius (m), longest
    false-positive lifetime kept (longer ones count as this)."""

    range_edges: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
    points_edges: tuple[float, ...] = (0.0, 5.0, 20.0, 100.0)
    anchor_radius: float = 8.0
    max_lifetime: int = 20


def bin_index(values: NDArray[np.float64], edges: Sequence[float]) -> NDArray[np.int64]:
    """Bin (N,) of each value for lower edges ``edges`` (values below the first edge go to bin 0)."""
    return np.clip(np.searchsorted(np.asarray(edges), values, side="right") - 1, 0, len(edges) - 1)


def _quantiles(x: NDArray[np.float64], fallback: NDArray[np.float64] | None = None) -> list[float]:
    if len(x) < MIN_SAMPLES and fallback is not None:
        return [float(v) for v in fallback]
    if len(x) == 0:
        return [0.0] * len(QUANTILE_LEVELS)
    return [round(float(v), 4) for v in np.quantile(x, QUANTILE_LEVELS)]


def normal_scores(x: NDArray[np.float64], quantiles: NDArray[np.float64]) -> NDArray[np.float64]:
    """Normal scores (N,) of values through the marginal given by quantiles (Q,) at QUANTILE_LEVELS."""
    u = np.interp(x, quantiles, QUANTILE_LEVELS) if np.ptp(quantiles) > 0 else np.full(len(x), 0.5)
    return ndtri(np.clip(u, 0.005, 0.995))


LAGS = (1, 2, 3, 5, 10, 20)
_W = np.linspace(0.0, 1.0, 21)
_RHO_SLOW = np.array([0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995])
_RHO_FAST = np.linspace(0.0, 0.9, 19)


def lag_pairs(track: NDArray[np.int64], frame: NDArray[np.int64], lag: int) -> NDArray[np.int64]:
    """Index pairs (P, 2) of rows (track, frame) of the same track ``lag`` frames apart."""
    key = {(int(t), int(f)): i for i, (t, f) in enumerate(zip(track, frame, strict=True))}
    out = [
        (i, j)
        for i, (t, f) in enumerate(zip(track, frame, strict=True))
        if (j := key.get((int(t), int(f) + lag))) is not None
    ]
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def memory_of(c: Sequence[float], n: Sequence[int]) -> list[float]:
    """Memory ``(w, rho_slow, rho_fast)`` fitted to correlations ``c`` at LAGS with pair counts ``n``."""
    if n[0] < MIN_SAMPLES:
        return [0.0, 0.0, 0.0]
    lags = np.asarray(LAGS, dtype=np.float64)
    w, rs, rf = np.meshgrid(_W, _RHO_SLOW, _RHO_FAST, indexing="ij")
    pred = w[..., None] * rs[..., None] ** lags + (1 - w[..., None]) * rf[..., None] ** lags
    ok = np.asarray(n) >= MIN_SAMPLES
    err = ((pred - np.asarray(c)) ** 2 * np.asarray(n, dtype=np.float64))[..., ok].sum(axis=-1)
    i = np.unravel_index(int(np.argmin(err)), err.shape)
    return [round(float(w[i]), 4), round(float(rs[i]), 4), round(float(rf[i]), 4)]


def _memory(z: NDArray[np.float64], pairs: list[NDArray[np.int64]]) -> list[float]:
    c, n = [], []
    for p in pairs:
        a, b = z[p[:, 0]], z[p[:, 1]]
        ok = len(p) >= MIN_SAMPLES and a.std() > 0 and b.std() > 0
        c.append(float(np.corrcoef(a, b)[0, 1]) if ok else 0.0)
        n.append(len(p) if ok else 0)
    return memory_of(c, n)


@dataclass(frozen=True)
class _Rows:
    """Per labelled row of one class over all sequences: keys and covariates, and its detection."""

    track: NDArray[np.int64]  # unique over sequences
    frame: NDArray[np.int64]
    cell: NDArray[np.int64]  # (N, 3) range bin, occlusion, truncated
    points_bin: NDArray[np.int64] | None
    detected: NDArray[np.bool_]


def cells_of(boxes: NDArray[np.float64], gt: pd.DataFrame, edges: Sequence[float]) -> NDArray[np.int64]:
    """Cells (N, 3) of labelled rows: BEV range bin (lower edges ``edges``), occlusion 0..3, truncated."""
    r = np.hypot(boxes[:, 0], boxes[:, 1])
    occ = np.clip(gt["occluded"].to_numpy(np.int64), 0, 3)
    trunc = (gt["truncated"].to_numpy(np.float64) > 0).astype(np.int64)
    return np.column_stack([bin_index(r, edges), occ, trunc])


def _transitions(rows: _Rows) -> tuple[NDArray, NDArray, NDArray]:
    """Row indices of chain starts, and of rows following a detected / missed row (lag 1 in a track)."""
    order = np.lexsort((rows.frame, rows.track))
    t, f = rows.track[order], rows.frame[order]
    cont = np.zeros(len(order), dtype=bool)
    cont[1:] = (t[1:] == t[:-1]) & (f[1:] == f[:-1] + 1)
    prev_det = np.zeros(len(order), dtype=bool)
    prev_det[1:] = rows.detected[order][:-1]
    return order[~cont], order[cont & prev_det], order[cont & ~prev_det]


def _lookup(table: NDArray[np.float64], cells: NDArray[np.int64]) -> NDArray[np.float64]:
    return table[cells[:, 0], cells[:, 1], cells[:, 2]]


def _shrunk_table(cells: NDArray[np.int64], hits: NDArray[np.bool_], shape: tuple[int, int, int]) -> list:
    """Hierarchically smoothed rate per cell (module docstring): cell -> (range, truncated) -> range ->
    class."""
    n_all = len(hits)
    top = float(hits.mean()) if n_all else 0.5
    table = np.zeros(shape)
    for r in range(shape[0]):
        in_r = cells[:, 0] == r
        p_r = (hits[in_r].sum() + PSEUDO * top) / (in_r.sum() + PSEUDO)
        for t in range(shape[2]):
            in_rt = in_r & (cells[:, 2] == t)
            p_rt = (hits[in_rt].sum() + PSEUDO * p_r) / (in_rt.sum() + PSEUDO)
            for o in range(shape[1]):
                sel = in_rt & (cells[:, 1] == o)
                table[r, o, t] = (hits[sel].sum() + PSEUDO * p_rt) / (sel.sum() + PSEUDO)
    return np.round(table, 5).tolist()


def fit_chain(rows: _Rows, n_range: int, points_edges: Sequence[float], max_forward: float) -> DetectChain:
    """The detect chain of one class from its labelled rows within the detector's reach (module
    docstring, :func:`dft_bench.detections.chain.fit_chain_ml`)."""
    shape = (n_range, 4, 2)
    seen = np.isin(rows.track, np.unique(rows.track[rows.detected]))
    sub = _Rows(
        rows.track[seen],
        rows.frame[seen],
        rows.cell[seen],
        None if rows.points_bin is None else rows.points_bin[seen],
        rows.detected[seen],
    )
    first, after_hit, after_miss = _transitions(sub)
    p_first = np.asarray(_shrunk_table(sub.cell[first], sub.detected[first], shape))
    p_stay = np.asarray(_shrunk_table(sub.cell[after_hit], sub.detected[after_hit], shape))
    p_rec = np.asarray(_shrunk_table(sub.cell[after_miss], sub.detected[after_miss], shape))
    factor: list[float] = []
    if sub.points_bin is not None:
        cont = np.concatenate([after_hit, after_miss])
        expected = np.concatenate(
            [_lookup(p_stay, sub.cell[after_hit]), _lookup(p_rec, sub.cell[after_miss])]
        )
        got = sub.detected[cont]
        pb = sub.points_bin[cont]
        for k in range(len(points_edges)):
            e, g = expected[pb == k].sum(), got[pb == k].sum()
            factor.append(round(float((g + PSEUDO) / (e + PSEUDO)), 4))

    def scale_of_rows(r: _Rows) -> NDArray[np.float64] | None:
        return None if not factor or r.points_bin is None else np.asarray(factor)[r.points_bin]

    ev = chain_events(sub.track, sub.frame, sub.cell, sub.detected, scale_of_rows(sub))
    ml = fit_chain_ml(ev, (p_first, p_stay, p_rec))
    every = chain_events(rows.track, rows.frame, rows.cell, rows.detected, scale_of_rows(rows))
    return DetectChain(
        ml.p_first.tolist(),
        ml.p_stay.tolist(),
        ml.p_recover.tolist(),
        ml.recover_age_factor,
        ml.miss_age_factor,
        ml.end_loss_factor,
        ml.end_hit_factor,
        ml.sigma,
        _hidden(every, ml, n_range),
        tuple(points_edges) if factor else (),
        tuple(factor),
        max_forward,
    )


def _hidden(ev: ChainEvents, ml: ChainFit, n_range: int) -> list[float]:
    """Never-detected tracks beyond the fitted chain's prediction E_u[P(all missed | u)], per range bin of a
    track's nearest frame: (N_never - E_never) / (N - E_never), clipped to [0, 1]."""
    if not ev.n_tracks:
        return [0.0] * n_range
    tables = (ml.p_first, ml.p_stay, ml.p_recover)
    logits = tuple(conditional_logit(t, sk) for t, sk in zip(tables, ml.sigma, strict=True))
    fm, fr = np.asarray(ml.miss_age_factor), np.asarray(ml.recover_age_factor)
    fe = np.r_[ml.end_loss_factor, ml.end_hit_factor]
    p_never = (np.exp(all_miss_log(ev, logits, ml.sigma, fm, fr, fe)) * GH_W).sum(axis=1)  # type: ignore[arg-type]
    es = ev.outcomes
    never = np.bincount(es.track, weights=es.hit * es.count, minlength=ev.n_tracks) == 0
    near = np.full(ev.n_tracks, n_range - 1)
    np.minimum.at(near, es.track, es.cell[:, 0])
    out = []
    for r in range(n_range):
        sel = near == r
        n, n_never, e_never = sel.sum(), never[sel].sum(), p_never[sel].sum()
        out.append(round(float(np.clip((n_never - e_never) / max(n - e_never, 1e-9), 0, 1)), 5) if n else 0.0)
    return out


def _neighbour_chain(ms: list[ClassMatch], cls: str) -> NeighbourChain:
    track, frame, det = [], [], []
    for k, m in enumerate(ms):
        track.append(m.neighbours["track_id"].to_numpy(np.int64) + 100000 * k)
        frame.append(m.neighbours["frame"].to_numpy(np.int64))
        det.append(m.nb_det >= 0)
    t, f, d = np.concatenate(track), np.concatenate(frame), np.concatenate(det)
    rows = _Rows(t, f, np.zeros((len(t), 3), dtype=np.int64), None, d)
    first, hit, miss = _transitions(rows)

    def rate(i: NDArray[np.int64]) -> float:
        return round(float(d[i].mean()), 5) if len(i) else 0.0

    return NeighbourChain(NEIGHBOURS[cls], rate(first), rate(hit), rate(miss))


def ray_extent(boxes: NDArray[np.float64], yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Depth (N,) of boxes (N, 7) along the sensor's ray to their centres, for headings ``yaw`` (N,)."""
    rel = yaw - np.arctan2(boxes[:, 1], boxes[:, 0])
    return np.abs(np.cos(rel)) * boxes[:, 3] + np.abs(np.sin(rel)) * boxes[:, 4]


def box_errors(gt: NDArray[np.float64], det: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Errors (N, 7) of detections against their labelled boxes and the flips (N,).

    :data:`ERROR_COMPONENTS`: ``near``, the error along the sensor's ray of the box's near face (the centre's
    ray error less half the change of the box's depth along the ray, the labelled heading for both);
    ``tangential``, the centre's error across the ray; dz; log size ratios; yaw error without flips.
    """
    d = det[:, :3] - gt[:, :3]
    az = np.arctan2(gt[:, 1], gt[:, 0])
    c, s = np.cos(az), np.sin(az)
    dyaw = wrap_angle(det[:, 6] - gt[:, 6])
    flip = np.abs(dyaw) > np.pi / 2
    sized = np.column_stack([gt[:, :3], det[:, 3:6], gt[:, 6]])
    near = c * d[:, 0] + s * d[:, 1] - 0.5 * (ray_extent(sized, gt[:, 6]) - ray_extent(gt, gt[:, 6]))
    e = np.column_stack(
        [
            near,
            -s * d[:, 0] + c * d[:, 1],
            d[:, 2],
            np.log(det[:, 3] / gt[:, 3]),
            np.log(det[:, 4] / gt[:, 4]),
            np.log(det[:, 5] / gt[:, 5]),
            wrap_angle(dyaw - np.pi * flip),
        ]
    )
    return e, flip


def correlation_of(z: NDArray[np.float64]) -> list[list[float]]:
    """Correlation matrix (D, D) of normal scores (N, D), made positive definite (identity for small N)."""
    d = z.shape[1]
    if len(z) < MIN_SAMPLES or np.any(z.std(axis=0) == 0):
        return np.eye(d).tolist()
    c = np.corrcoef(z.T)
    w, v = np.linalg.eigh(c)
    c = (v * np.clip(w, 1e-3, None)) @ v.T
    c = c / np.sqrt(np.outer(np.diag(c), np.diag(c)))
    return np.round(c, 4).tolist()


_GH_X, _GH_W = GH_X, GH_W
_SIGMAS = np.round(np.arange(0.0, 1.21, 0.1), 2)
_SCALE_W = (0.0, 0.25, 0.5, 0.75, 1.0)


def mixture_cdf(x: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """CDF of ``exp(sigma q) g`` (q, g independent standard normals) at x (N,), by Gauss-Hermite."""
    return (ndtr(np.asarray(x)[..., None] * np.exp(-sigma * _GH_X)) * _GH_W).sum(axis=-1)


def _abs_dependence(z: NDArray[np.float64]) -> float:
    """Mean over component pairs of the correlation of |z| (N, D), constant components left out."""
    a = np.abs(z)[:, np.abs(z).std(axis=0) > 0]
    if a.shape[1] < 2:
        return 0.0
    c = np.corrcoef(a.T)
    return float(c[np.triu_indices(len(c), 1)].mean())


def tail_persistence(z: NDArray[np.float64], pairs: NDArray[np.int64]) -> float:
    """Mean over components of P(|z| > 1.96 at the later | at the earlier row) of row pairs (P, 2)."""
    big = np.abs(z) > 1.96
    was = big[pairs[:, 0]]
    both = (was & big[pairs[:, 1]]).sum(axis=0)
    return float(np.mean(both / np.maximum(was.sum(axis=0), 1)))


def scale_of(
    z: NDArray[np.float64],
    pairs: NDArray[np.int64],
    corr: NDArray[np.float64],
    memory: NDArray[np.float64],
    rng: np.random.Generator,
    n: int = 8000,
) -> tuple[float, list[float]]:
    """The common scale ``(scale_sigma, scale_memory)`` whose copula (correlation ``corr``, component
    memories (D, 3)) gives the normal scores' mean |z| dependence within a frame and their tail persistence
    from one frame to the next (z (N, D), lag-1 pairs (P, 2)): least squares over a grid of sigma and of
    the scale's memory ``(w, 0.99, 0)``, each candidate measured on n frame pairs drawn from ``rng``."""
    if len(z) < MIN_SAMPLES or len(pairs) < MIN_SAMPLES:
        return 0.0, [0.0, 0.0, 0.0]
    target = np.array([_abs_dependence(z), tail_persistence(z, pairs)])
    d = len(memory)
    lat = Latent(memory, rng.standard_normal((2, n, d)), innovation_correlation(corr, memory))
    u0 = lat.value
    lat.step(rng.standard_normal((2, n, d)))
    u1 = lat.value
    q0, e = rng.standard_normal((n, 1)), rng.standard_normal((n, 1))
    idx = np.arange(n)
    best, best_err = (0.0, [0.0, 0.0, 0.0]), np.inf
    for w in _SCALE_W:
        q1 = 0.99 * w * q0 + np.sqrt(1 - (0.99 * w) ** 2) * e
        for sigma in _SIGMAS:
            zz = [ndtri(np.clip(mixture_cdf(u * np.exp(sigma * q), float(sigma)), 1e-9, 1 - 1e-9))
                  for u, q in ((u0, q0), (u1, q1))]
            got = np.array([_abs_dependence(zz[0]),
                            tail_persistence(np.vstack(zz), np.column_stack([idx, idx + n]))])
            err = float(((got - target) ** 2).sum())
            if err < best_err - 1e-12:
                best, best_err = (float(sigma), [float(w), 0.99, 0.0] if sigma > 0 else [0.0, 0.0, 0.0]), err
    return best


def _binned_quantiles(
    x: NDArray[np.float64], bins: NDArray[np.int64], n_bins: int, group: int = 1
) -> list[list[float]]:
    """Quantiles per bin; a small bin falls back to its group's (bins b // group) pooled quantiles, a small
    group to the class's."""
    pooled = np.asarray(_quantiles(x))
    parent = [np.asarray(_quantiles(x[bins // group == g], pooled)) for g in range(-(-n_bins // group))]
    return [_quantiles(x[bins == b], parent[b // group]) for b in range(n_bins)]


def two_faces(boxes: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether the sensor sees two faces of each lidar box (N, 7) (an L-shaped outline) rather than one: its
    ray is more than 15 degrees off both box axes."""
    rel = boxes[:, 6] - np.arctan2(boxes[:, 1], boxes[:, 0])
    return np.abs(np.sin(2.0 * rel)) > TWO_FACES_SIN


def quality_bin(
    range_bin: NDArray[np.int64],
    occluded: NDArray[np.int64],
    truncated: NDArray[np.int64],
    faces: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """Bin of the error and score tables: ``QUALITY_LEVELS * range bin + 2 * quality + two faces``, quality
    0 clear, 1 occluded (not truncated), 2 truncated; faces (:func:`two_faces`) 0 one face, 1 two."""
    q = np.where(truncated > 0, 2, np.where(occluded > 0, 1, 0))
    return QUALITY_LEVELS * range_bin + 2 * q + np.asarray(faces, dtype=np.int64)


def range_weights(
    r: NDArray[np.float64], edges: Sequence[float]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Lower and upper range bins (N,) and the upper one's weight (N,) that interpolate per-range-bin tables
    linearly in BEV range r (N,) (m) between the bins' centres (lower edges ``edges``; the last bin as wide as
    the one before it), held at the first and the last centre."""
    e = np.asarray(edges, dtype=np.float64)
    width = np.diff(e)
    width = np.r_[width, width[-1]] if len(width) else np.ones(1)
    pos = np.interp(np.asarray(r, dtype=np.float64), e + 0.5 * width, np.arange(len(e), dtype=np.float64))
    lo = np.floor(pos).astype(np.int64)
    return lo, np.minimum(lo + 1, len(e) - 1), pos - lo


def row_quantiles(
    table: NDArray[np.float64], level: NDArray[np.int64], r: NDArray[np.float64], edges: Sequence[float]
) -> NDArray[np.float64]:
    """Quantiles (N, ..., Q) of rows at quality level ``level`` (N,) (:func:`quality_bin` modulo
    QUALITY_LEVELS) and BEV range r (N,) (m) from a quality-bin table (QUALITY_LEVELS * n_range, ..., Q):
    the level's quantiles of the two nearest range bins mixed by :func:`range_weights`, so a track's
    marginal changes smoothly with its range instead of jumping at a bin edge."""
    t = np.asarray(table, dtype=np.float64)
    lo, hi, w = range_weights(r, edges)
    lv = np.asarray(level, dtype=np.int64)
    a, b = t[QUALITY_LEVELS * lo + lv], t[QUALITY_LEVELS * hi + lv]
    w = w.reshape(-1, *([1] * (a.ndim - 1)))
    return (1.0 - w) * a + w * b


def _row_scores(x: NDArray[np.float64], quantiles: NDArray[np.float64]) -> NDArray[np.float64]:
    """Normal scores (N,) of values (N,), each through its own row's quantiles (N, Q)."""
    return np.array([normal_scores(x[i : i + 1], quantiles[i])[0] for i in range(len(x))])


def _marginal_scores(x: NDArray, bins: NDArray[np.int64], table: list[list[float]]) -> NDArray[np.float64]:
    z = np.zeros(len(x))
    for b, q in enumerate(table):
        sel = bins == b
        z[sel] = normal_scores(x[sel], np.asarray(q))
    return z


def _fit_errors(
    gt: NDArray, det: NDArray, cell: NDArray, lagged: list[NDArray], edges: Sequence[float],
    rng: np.random.Generator,
) -> ErrorModel:
    """The error model of true positives (labelled boxes gt (N, 7), detections det (N, 7), cells (N, 3));
    the normal scores behind the copula and the memories go through the marginals the simulation draws
    from, the quality bins' quantiles interpolated in range (:func:`row_quantiles`)."""
    n_range = len(edges)
    e, flip = box_errors(gt, det)
    rbin = cell[:, 0]
    qbin = quality_bin(rbin, cell[:, 1], cell[:, 2], two_faces(gt))
    pairs = lagged[0]
    memory = []
    tables = [
        _binned_quantiles(e[:, j], qbin, QUALITY_LEVELS * n_range, QUALITY_LEVELS) for j in range(e.shape[1])
    ]
    quant = [[tables[j][b] for j in range(e.shape[1])] for b in range(QUALITY_LEVELS * n_range)]
    rows = row_quantiles(np.asarray(quant), qbin % QUALITY_LEVELS, np.hypot(gt[:, 0], gt[:, 1]), edges)
    z = np.column_stack([_row_scores(e[:, j], rows[:, j]) for j in range(e.shape[1])])
    for j in range(e.shape[1]):
        memory.append(_memory(z[:, j], lagged))
    was = flip[pairs[:, 0]] if len(pairs) else np.zeros(0, dtype=bool)
    now = flip[pairs[:, 1]] if len(pairs) else np.zeros(0, dtype=bool)
    start_rate = []
    first_bins = rbin[pairs[:, 1]] if len(pairs) else np.zeros(0, dtype=np.int64)
    pooled = (now[~was].sum() + 0.5) / ((~was).sum() + 1.0)
    for b in range(n_range):
        sel = (~was) & (first_bins == b)
        start_rate.append(round(float((now[sel].sum() + PSEUDO * pooled) / (sel.sum() + PSEUDO)), 5))
    stay = round(float(now[was].mean()), 5) if was.sum() else 0.0
    corr = correlation_of(z)
    sigma, scale_memory = scale_of(z, pairs, np.asarray(corr), np.asarray(memory), rng)
    return ErrorModel(quant, corr, memory, sigma, scale_memory, start_rate, stay)


def _fit_scores(
    scores: NDArray, bins: NDArray[np.int64], n_bins: int, lagged: list[NDArray], group: int = 1
) -> ScoreModel:
    table = _binned_quantiles(scores, bins, n_bins, group)
    return ScoreModel(table, _memory(_marginal_scores(scores, bins, table), lagged))


@dataclass(frozen=True)
class _FpTracks:
    """False-positive tracks of one class over all sequences, by first detection."""

    lifetime: list[int]
    anchor_type: list[str | None]
    offset: list[tuple[float, float, float]]  # distance, |bearing| rel. anchor heading, yaw offset
    free: list[tuple[float, float]]  # range, azimuth
    size: list[tuple[float, float, float]]
    jitter: list[float]
    scores: list[tuple[int, NDArray[np.float64]]]  # lifetime, scores in order


def link_false_positives(m: ClassMatch) -> list[list[int]]:
    """Chains of false-positive detection indices over consecutive frames (Hungarian, LINK_GATES)."""
    fp = np.nonzero(m.status == FP)[0]
    frames = m.dets["frame"].to_numpy(np.int64)
    by_frame: dict[int, NDArray[np.int64]] = {}
    for f in np.unique(frames[fp]):
        by_frame[int(f)] = fp[frames[fp] == f]
    chains: list[list[int]] = []
    open_: dict[int, int] = {}  # det index -> chain
    for f in sorted(by_frame):
        cur = by_frame[f]
        prev = by_frame.get(f - 1, np.zeros(0, dtype=np.int64))
        ip, ic = assign(m.det_boxes[prev, :2], m.det_boxes[cur, :2], LINK_GATES[m.cls])
        nxt: dict[int, int] = {}
        linked = set(ic.tolist())
        for a, b in zip(ip, ic, strict=True):
            k = open_[int(prev[a])]
            chains[k].append(int(cur[b]))
            nxt[int(cur[b])] = k
        for j, d in enumerate(cur):
            if j not in linked:
                chains.append([int(d)])
                nxt[int(d)] = len(chains) - 1
        open_ = nxt
    return chains


def _fp_tracks(sm: SequenceMatch, cls: str, radius: float, max_life: int, acc: _FpTracks) -> None:
    m = sm.classes[cls]
    obj_frame = sm.objects["frame"].to_numpy(np.int64)
    obj_type = sm.objects["type"].to_numpy(str)
    obj_track = sm.objects["track_id"].to_numpy(np.int64)
    frames = m.dets["frame"].to_numpy(np.int64)
    scores = m.dets["score"].to_numpy(np.float64)
    for chain in link_false_positives(m):
        first = chain[0]
        box = m.det_boxes[first]
        cand = np.nonzero(obj_frame == frames[first])[0]
        dist = np.hypot(*(sm.object_boxes[cand, :2] - box[:2]).T) if len(cand) else np.zeros(0)
        life = min(len(chain), max_life)
        acc.lifetime.append(life)
        acc.size.append((float(box[3]), float(box[4]), float(box[5])))
        acc.scores.append((len(chain), scores[chain]))
        if len(cand) and dist.min() <= radius:
            a = cand[int(np.argmin(dist))]
            ab = sm.object_boxes[a]
            acc.anchor_type.append(str(obj_type[a]))
            bearing = abs(float(wrap_angle(np.arctan2(box[1] - ab[1], box[0] - ab[0]) - ab[6])))
            acc.offset.append((float(dist.min()), bearing, float(wrap_angle(box[6] - ab[6]))))
            for d0, d1 in zip(chain[:-1], chain[1:], strict=True):
                a1 = np.nonzero((obj_frame == frames[d1]) & (obj_track == obj_track[a]))[0]
                a0 = np.nonzero((obj_frame == frames[d0]) & (obj_track == obj_track[a]))[0]
                if len(a0) and len(a1):
                    rel = (m.det_boxes[d1, :2] - sm.object_boxes[a1[0], :2]) - (
                        m.det_boxes[d0, :2] - sm.object_boxes[a0[0], :2]
                    )
                    acc.jitter.extend(rel.tolist())
        else:
            acc.anchor_type.append(None)
            acc.free.append((float(np.hypot(box[0], box[1])), float(np.arctan2(box[1], box[0]))))


def _fit_fp(sms: list[SequenceMatch], cls: str, cfg: FitConfig) -> FalsePositiveModel:
    acc = _FpTracks([], [], [], [], [], [], [])
    for sm in sms:
        _fp_tracks(sm, cls, cfg.anchor_radius, cfg.max_lifetime, acc)
    n_frames = sum(sm.num_frames for sm in sms)
    types = pd.concat([sm.objects["type"] for sm in sms]) if sms else pd.Series(dtype=str)
    counts = types.value_counts()
    births = pd.Series([t for t in acc.anchor_type if t is not None], dtype=str).value_counts()
    per_object = {
        str(t): round(float(births.get(t, 0) / n), 6) for t, n in counts.items() if n >= MIN_SAMPLES
    }
    rare = [t for t, n in counts.items() if n < MIN_SAMPLES]
    n_rare = sum(int(counts[t]) for t in rare)
    default = (sum(int(births.get(t, 0)) for t in rare) / n_rare) if n_rare else 0.0
    life = np.bincount(np.asarray(acc.lifetime, dtype=np.int64), minlength=cfg.max_lifetime + 1)[1:]
    life_p = (life / life.sum()).round(6).tolist() if life.sum() else [1.0]
    off = np.asarray(acc.offset).reshape(-1, 3)
    free = np.asarray(acc.free).reshape(-1, 2)
    size = np.asarray(acc.size).reshape(-1, 3)
    anchored = np.asarray([t for t in acc.anchor_type if t is not None], dtype=str)
    by_type = {
        str(t): AnchorOffset(*(_quantiles(off[anchored == t, j]) for j in range(3)))
        for t in sorted(set(anchored.tolist()))
        if int((anchored == t).sum()) >= MIN_SAMPLES
    }
    jit = np.asarray(acc.jitter)
    jitter = float(1.4826 * np.median(np.abs(jit - np.median(jit))) / np.sqrt(2)) if len(jit) >= 2 else 0.0
    return FalsePositiveModel(
        cfg.anchor_radius,
        per_object,
        round(float(default), 6),
        round(float(len(free) / n_frames), 6) if n_frames else 0.0,
        life_p,
        _quantiles(off[:, 0]),
        _quantiles(off[:, 1]),
        _quantiles(free[:, 0]),
        _quantiles(free[:, 1]),
        [_quantiles(size[:, j]) for j in range(3)],
        _quantiles(off[:, 2]),
        by_type,
        round(jitter, 4),
        _fit_fp_scores(acc.scores),
    )


def _fit_fp_scores(tracks: list[tuple[int, NDArray[np.float64]]]) -> ScoreModel:
    scores, bins, track, pos = [], [], [], []
    for k, (life, s) in enumerate(tracks):
        b = lifetime_bin(life)
        scores.append(s)
        bins.append(np.full(len(s), b))
        track.append(np.full(len(s), k))
        pos.append(np.arange(len(s)))
    if not scores:
        return ScoreModel([[0.0] * len(QUANTILE_LEVELS)] * len(LIFETIME_BINS), [0.0, 0.0, 0.0])
    s, b, t, p = (np.concatenate(x) for x in (scores, bins, track, pos))
    return _fit_scores(s, b, len(LIFETIME_BINS), [lag_pairs(t, p, k) for k in LAGS])


def points_in_rows(
    root: TrackingRoot, seq: str, frames: NDArray[np.int64], boxes: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Scan points in each labelled box (M,) of rows at ``frames`` (M,) with lidar ``boxes`` (M, 7), 0 in
    frames without a scan; None when the sequence has no scans."""
    if not root.has_scans(seq):
        return None
    n = np.zeros(len(frames))
    have = set(root.scan_frames(seq))
    for f in np.unique(frames):
        if int(f) in have:
            rows = np.nonzero(frames == f)[0]
            inside = points_in_boxes(root.read_scan(seq, int(f)), boxes[rows])
            n[rows] = np.bincount(inside + 1, minlength=len(rows) + 1)[1:]
    return n


def detector_reach(sms: list[SequenceMatch]) -> float:
    """The largest forward lidar coordinate (m) of a true positive's labelled box over all classes and
    sequences; the farthest labelled box's when there is no true positive (0 without labels)."""
    hit = [m.boxes[m.gt_det >= 0, 0] for sm in sms for m in sm.classes.values()]
    every = [m.boxes[:, 0] for sm in sms for m in sm.classes.values()]
    for xs in (hit, every):
        x = np.concatenate(xs) if xs else np.zeros(0)
        if len(x):
            return round(float(x.max()), 3)
    return 0.0


def fit_class(
    root: TrackingRoot,
    sms: list[SequenceMatch],
    cls: str,
    cfg: FitConfig,
    rng: np.random.Generator,
    max_forward: float,
) -> ClassModel:
    """One class's model from its matched sequences (the chain on the rows within ``max_forward``)."""
    n_range = len(cfg.range_edges)
    ms = [sm.classes[cls] for sm in sms]
    track, frame, cell, det, pts = [], [], [], [], []
    gtb, dtb, rbin, dscore, dtrack, dframe = [], [], [], [], [], []
    for k, (sm, m) in enumerate(zip(sms, ms, strict=True)):
        tid = m.gt["track_id"].to_numpy(np.int64) + 100000 * k
        c = cells_of(m.boxes, m.gt, cfg.range_edges)
        reach = m.boxes[:, 0] <= max_forward
        track.append(tid[reach])
        frame.append(m.gt["frame"].to_numpy(np.int64)[reach])
        cell.append(c[reach])
        det.append((m.gt_det >= 0)[reach])
        n_pts = points_in_rows(root, sm.seq, m.gt["frame"].to_numpy(np.int64), m.boxes)
        pts.append(None if n_pts is None else n_pts[reach])
        hit = np.nonzero(m.gt_det >= 0)[0]
        gtb.append(m.boxes[hit])
        dtb.append(m.det_boxes[m.gt_det[hit]])
        rbin.append(c[hit])
        dscore.append(m.dets["score"].to_numpy(np.float64)[m.gt_det[hit]])
        dtrack.append(tid[hit])
        dframe.append(m.gt["frame"].to_numpy(np.int64)[hit])
    with_points = all(p is not None for p in pts) and len(pts) > 0
    pbin = bin_index(np.concatenate(pts), cfg.points_edges) if with_points else None  # type: ignore[arg-type]
    rows = _Rows(
        np.concatenate(track),
        np.concatenate(frame),
        np.concatenate(cell).reshape(-1, 3),
        pbin,
        np.concatenate(det),
    )
    dt, df = np.concatenate(dtrack), np.concatenate(dframe)
    lagged = [lag_pairs(dt, df, k) for k in LAGS]
    rb = np.concatenate(rbin).reshape(-1, 3)
    gt_hit = np.concatenate(gtb).reshape(-1, 7)
    return ClassModel(
        cfg.range_edges,
        fit_chain(rows, n_range, cfg.points_edges, max_forward),
        _neighbour_chain(ms, cls),
        _fit_errors(gt_hit, np.concatenate(dtb).reshape(-1, 7), rb, lagged, cfg.range_edges, rng),
        _fit_scores(
            np.concatenate(dscore),
            quality_bin(rb[:, 0], rb[:, 1], rb[:, 2], two_faces(gt_hit)),
            QUALITY_LEVELS * n_range,
            lagged,
            QUALITY_LEVELS,
        ),
        _fit_fp(sms, cls, cfg),
    )


def _counts(sms: list[SequenceMatch]) -> dict[str, dict[str, int]]:
    out = {}
    for cls in DETECTED_CLASSES:
        ms = [sm.classes[cls] for sm in sms]
        out[cls] = {
            "labelled_rows": sum(len(m.gt) for m in ms),
            "tracks": sum(int(m.gt["track_id"].nunique()) for m in ms),
            "detections": sum(len(m.dets) for m in ms),
            "true_positives": sum(int((m.status == TP).sum()) for m in ms),
            "false_positives": sum(int((m.status == FP).sum()) for m in ms),
            "neighbour_detections": sum(int((m.status == 2).sum()) for m in ms),
        }
    return out


def fit_model(
    root: TrackingRoot,
    dets_dir: str | Path,
    sequences: Sequence[str],
    cfg: FitConfig | None = None,
    command: str = "",
    advance: Callable[[int], None] | None = None,
    seed: int = 0,
) -> DetectorModel:
    """Fit the detector model to the detections in ``dets_dir`` (any layout) of ``sequences`` of ``root``;
    ``advance(1)`` is called after each sequence is matched; ``seed`` drives the Monte Carlo draws of the
    scale-mixture fit (same seed, same model)."""
    cfg = cfg or FitConfig()
    sms = []
    for seq in sequences:
        sms.append(match_sequence(root, dets_dir, seq))
        if advance is not None:
            advance(1)
    reach = detector_reach(sms)
    classes = {
        cls: fit_class(root, sms, cls, cfg, np.random.default_rng([seed, k]), reach)
        for k, cls in enumerate(DETECTED_CLASSES)
    }
    provenance: dict[str, Any] = {
        "ground_truth": root.path.name,
        "detections": Path(dets_dir).name,
        "sequences": list(sequences),
        "frames": sum(sm.num_frames for sm in sms),
        "counts": _counts(sms),
        "matching": {"gates_m": GATES, "neighbours": {k: list(v) for k, v in NEIGHBOURS.items()}},
        "scans": any(root.has_scans(s) for s in sequences),
        "command": command,
    }
    # the canonical form (tuples, floats) a saved and loaded model has
    return model_from_dict(model_to_dict(DetectorModel(classes, provenance, MODEL_VERSION)))
