"""The detected / missed chain of labelled tracks: its hit probability (shared by the simulator and the fit)
and the joint maximum-likelihood fit of its detectability loadings, run-age and end factors and table levels.

A track's rows (sorted by frame, within the detector's reach) are events: a chain *start* (first row, or
the first after a gap), a row after a detected one (*stay*, hit age = frames detected so far) or after a
missed one (*recover*, miss age = frames missed so far). Given the track's latent normal u, the hit
probability of an event in cell c (:func:`hit_probability`) is

- start: ``sigmoid(a_first[c] + s_first u)``;
- stay: ``1 - (1 - sigmoid(a_stay[c] + s_stay u)) * miss_age_factor[age]``, times the points factor;
- recover: ``sigmoid(a_recover[c] + s_recover u) * recover_age_factor[age]``, times the points factor;
- on the rows k = 0, 1, 2 frames before the end of their segment of consecutive labelled frames, the loss
  probability of a stay times ``end_loss_factor[k]``, the hit probability of a start or recovery times
  ``end_hit_factor[k]`` (objects leaving the view are lost before their labels end and do not come back:
  PointRCNN misses 35 % of the cars' last labelled frames, 5 % elsewhere, and 23 of the 24 cars missed in
  the second last frame are missed in the last one too); all clipped to [0, 1];

with the loadings ``detectability_sigma`` = (s_first, s_stay, s_recover) and a = :func:`conditional_logit`
of the model's tables (population averages: E_u[sigmoid(a + s u)] = table, at the reference ages, the last
hit age and the first miss age, whose factors are 1).

The fit (:func:`fit_chain_ml`) maximises the likelihood of the tracks detected at least once, u integrated
out by Gauss-Hermite quadrature and each track's likelihood conditioned on its being detected at least
once (the never-detected ones are ``p_hidden``'s), with an analytic gradient, over the loadings (normal
prior, sd :data:`SIGMA_PRIOR_SD`; s_stay >= 0 fixes the sign of u), the log run-age and end factors (normal
prior, sd :data:`FACTOR_PRIOR_SD`, towards 1) and one logit shift per table (each table's cell pattern is
its count ratios', its level fitted jointly), so the slower recovery of the hard tracks is not counted
twice: once by the detectability, once more by run-age factors measured against population tables.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from scipy.special import expit, logsumexp

START, STAY, RECOVER = 0, 1, 2
#: Miss ages (frames missed so far: 1, ..., >= 6) with their own recovery factor.
MISS_AGES = 6
#: Hit ages (frames detected so far: 1, 2, >= 3) with their own miss factor.
HIT_AGES = 3
#: Rows this close to the end of their chain segment (frames to its last row: 0, 1, 2) have their own
#: factor on the hit probability (objects leaving the view or the labels are lost before their labels end).
END_FRAMES = 3
#: Prior sd of the log run-age factors (towards 1).
FACTOR_PRIOR_SD = 1.0
#: Prior sd of the detectability loadings (matters only for classes with few tracks).
SIGMA_PRIOR_SD = 1.0
#: Detectability loadings: one for all tables or (start, stay, recover).
Loadings = float | tuple[float, ...] | NDArray[np.float64]
#: Largest |loading| the fit considers.
MAX_SIGMA = 3.0

_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(24)
_GH_W = _GH_W / _GH_W.sum()
GH_X: NDArray[np.float64] = _GH_X
GH_W: NDArray[np.float64] = _GH_W


def conditional_logit(p: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """Logits a (N,) with E_u[sigmoid(a + sigma u)] = p (N,), u standard normal (bisection, quadrature)."""
    p = np.clip(np.asarray(p, dtype=np.float64), 1e-6, 1 - 1e-6)
    lo, hi = np.full(p.shape, -40.0), np.full(p.shape, 40.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        mean = (expit(mid[..., None] + sigma * _GH_X) * _GH_W).sum(axis=-1)
        lo, hi = np.where(mean < p, mid, lo), np.where(mean < p, hi, mid)
    return 0.5 * (lo + hi)


def population_mean(a: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """E_u[sigmoid(a + sigma u)] for logits a (any shape): the inverse of :func:`conditional_logit`."""
    return (expit(np.asarray(a)[..., None] + sigma * _GH_X) * _GH_W).sum(axis=-1)


def hit_probability(
    kind: NDArray[np.int64],
    logit: NDArray[np.float64],
    age: NDArray[np.int64],
    scale: NDArray[np.float64],
    miss_age_factor: NDArray[np.float64],
    recover_age_factor: NDArray[np.float64],
    end_loss: NDArray[np.float64] | None = None,
    end_hit: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Hit probability of events (module docstring): kind (E,), conditional logits with the track's shift
    (E, K) or (E,), run age (E,) (ignored at starts), points factor (E,), end-of-segment factors of the
    stays' loss and of the starts' and recoveries' hit probability (E,) (None: 1)."""
    kind, age, scale = np.asarray(kind), np.asarray(age), np.asarray(scale, dtype=np.float64)
    logit = np.asarray(logit, dtype=np.float64)
    extra = (slice(None),) + (None,) * (logit.ndim - 1)
    p = expit(logit)
    fm = np.asarray(miss_age_factor)[np.clip(age, 1, len(miss_age_factor)) - 1][extra]
    fr = np.asarray(recover_age_factor)[np.clip(age, 1, len(recover_age_factor)) - 1][extra]
    el = (1.0 if end_loss is None else np.asarray(end_loss, dtype=np.float64)[extra])
    eh = (1.0 if end_hit is None else np.asarray(end_hit, dtype=np.float64)[extra])
    k = kind[extra]
    raw = np.where(k == START, p * eh, np.where(k == STAY, 1.0 - (1.0 - p) * fm * el, p * fr * eh))
    return np.clip(raw * np.where(kind == START, 1.0, scale)[extra], 0.0, 1.0)


@dataclass(frozen=True)
class EventSet:
    """Distinct events with their counts (E,): track index, kind, cell (E, 3), run age (capped; 0 at
    starts), points factor, detected, frames to the segment's end (capped at :data:`END_FRAMES`)."""

    track: NDArray[np.int64]
    kind: NDArray[np.int64]
    cell: NDArray[np.int64]
    age: NDArray[np.int64]
    scale: NDArray[np.float64]
    hit: NDArray[np.bool_]
    to_end: NDArray[np.int64]
    count: NDArray[np.float64]


@dataclass(frozen=True)
class ChainEvents:
    """The events of T tracks (module docstring): ``outcomes``, one per labelled row as it happened, and
    ``miss_path``, the events the rows would be were every row of its chain segment so far missed."""

    n_tracks: int
    outcomes: EventSet
    miss_path: EventSet


def _distinct(track: NDArray, kind: NDArray, cell: NDArray, age: NDArray, scale: NDArray, hit: NDArray,
              to_end: NDArray) -> EventSet:
    cap = np.where(kind == STAY, np.minimum(age, HIT_AGES), np.minimum(age, MISS_AGES))
    keys = np.column_stack([track, kind, cell, cap, scale, hit, np.minimum(to_end, END_FRAMES)])
    uniq, count = np.unique(keys.astype(np.float64), axis=0, return_counts=True)
    i = uniq.astype(np.int64)
    hits = uniq[:, 7] > 0
    return EventSet(i[:, 0], i[:, 1], i[:, 2:5], i[:, 5], uniq[:, 6], hits, i[:, 8], count.astype(np.float64))


def frames_to_end(frame: NDArray[np.int64]) -> NDArray[np.int64]:
    """Per row of one track (frames (N,) sorted), the rows left after it in its segment of consecutive
    frames (0 at a segment's last row)."""
    f = np.asarray(frame, dtype=np.int64)
    n = len(f)
    out = np.zeros(n, dtype=np.int64)
    for i in range(n - 2, -1, -1):
        out[i] = out[i + 1] + 1 if f[i + 1] == f[i] + 1 else 0
    return out


def chain_events(
    track: NDArray[np.int64],
    frame: NDArray[np.int64],
    cell: NDArray[np.int64],
    hit: NDArray[np.bool_],
    scale: NDArray[np.float64] | None = None,
) -> ChainEvents:
    """Events of labelled rows (N,) (any order; track ids, frames, cells (N, 3), detected, points factor)."""
    order = np.lexsort((frame, track))
    t, f, d = np.asarray(track)[order], np.asarray(frame)[order], np.asarray(hit, dtype=bool)[order]
    n = len(order)
    cont = np.zeros(n, dtype=bool)
    cont[1:] = (t[1:] == t[:-1]) & (f[1:] == f[:-1] + 1)
    kind = np.full(n, START, dtype=np.int64)
    age = np.zeros(n, dtype=np.int64)
    miss_age = np.zeros(n, dtype=np.int64)
    for i in range(1, n):
        if not cont[i]:
            continue
        kind[i] = STAY if d[i - 1] else RECOVER
        same = age[i - 1] > 0 and kind[i - 1] == kind[i]
        age[i] = age[i - 1] + 1 if same else 1
        miss_age[i] = miss_age[i - 1] + 1
    _, idx = np.unique(t, return_inverse=True)
    sc = np.ones(n) if scale is None else np.asarray(scale, dtype=np.float64)[order]
    c = np.asarray(cell, dtype=np.int64).reshape(-1, 3)[order]
    path_kind = np.where(cont, RECOVER, START)
    to_end = np.zeros(n, dtype=np.int64)
    for i in range(n - 2, -1, -1):
        to_end[i] = to_end[i + 1] + 1 if cont[i + 1] else 0
    return ChainEvents(
        int(idx.max()) + 1 if n else 0,
        _distinct(idx, kind, c, age, sc, d, to_end),
        _distinct(idx, path_kind, c, miss_age, sc, np.zeros(n, dtype=bool), to_end),
    )


@dataclass(frozen=True)
class ChainFit:
    """The jointly fitted chain: detectability loadings, run-age factors, end-of-segment factors of the loss
    and of the hit probability [frames to the segment's last row: 0, 1, 2] and the three tables (population
    averages at the fitted levels, at the reference ages, away from segment ends;
    [range][occlusion][truncated])."""

    sigma: tuple[float, float, float]
    miss_age_factor: tuple[float, ...]
    recover_age_factor: tuple[float, ...]
    end_loss_factor: tuple[float, ...]
    end_hit_factor: tuple[float, ...]
    p_first: NDArray[np.float64]
    p_stay: NDArray[np.float64]
    p_recover: NDArray[np.float64]


def _logits_of(es: EventSet, logits: tuple[NDArray, NDArray, NDArray]) -> NDArray[np.float64]:
    """Each event's own table's conditional logit (E,)."""
    c = es.cell
    return np.choose(es.kind, [a[c[:, 0], c[:, 1], c[:, 2]] for a in logits])


def _track_sums(es: EventSet, values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Count-weighted sums (T, K) of per-event values (E, K) by track."""
    w = values * es.count[:, None]
    cols = [np.bincount(es.track, weights=w[:, k], minlength=n) for k in range(values.shape[1])]
    return np.stack(cols, axis=1)


def _probability(es: EventSet, logits: tuple[NDArray, NDArray, NDArray], sigma: Loadings, fm: NDArray,
                 fr: NDArray, fe: NDArray) -> NDArray[np.float64]:
    load = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (3,))[es.kind]
    own = _logits_of(es, logits)[:, None] + load[:, None] * _GH_X
    el, eh = (np.r_[f, 1.0][es.to_end] for f in (fe[:END_FRAMES], fe[END_FRAMES:]))
    return hit_probability(es.kind, own, es.age, es.scale, fm, fr, el, eh)


def all_miss_log(
    ev: ChainEvents, logits: tuple[NDArray, NDArray, NDArray], sigma: Loadings, fm: NDArray, fr: NDArray,
    fe: NDArray,
) -> NDArray[np.float64]:
    """log P(every row of the track missed | u) per track and quadrature node (T, K); fe: the end factors
    of the loss, then of the hit probability (2 END_FRAMES,)."""
    q = _probability(ev.miss_path, logits, sigma, fm, fr, fe)
    return _track_sums(ev.miss_path, np.log(np.clip(1.0 - q, 1e-300, 1.0)), ev.n_tracks)


def chain_log_likelihood(
    ev: ChainEvents, logits: tuple[NDArray, NDArray, NDArray], sigma: Loadings, fm: NDArray, fr: NDArray,
    fe: NDArray,
) -> float:
    """Log-likelihood of the tracks' outcomes, each conditioned on being detected at least once, u
    integrated out (logits: the conditional logit tables of start, stay, recover at their loadings
    ``sigma``, one for all or one per table)."""
    es = ev.outcomes
    q = np.clip(_probability(es, logits, sigma, fm, fr, fe), 1e-12, 1 - 1e-12)
    ll = _track_sums(es, np.where(es.hit[:, None], np.log(q), np.log1p(-q)), ev.n_tracks)
    seen = 1.0 - np.exp(all_miss_log(ev, logits, sigma, fm, fr, fe))
    num = logsumexp(ll + np.log(_GH_W), axis=1)
    den = np.log(np.clip((seen * _GH_W).sum(axis=1), 1e-300, None))
    return float((num - den).sum())


def _logit_slope(a: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """d a / d sigma of conditional logits a (N,) at loading sigma (the population mean held):
    -E[sigmoid'(a + sigma u) u] / E[sigmoid'(a + sigma u)]."""
    p = expit(a[:, None] + sigma * _GH_X)
    d = p * (1.0 - p) * _GH_W
    return -(d * _GH_X).sum(axis=1) / np.maximum(d.sum(axis=1), 1e-300)


def _event_terms(es: EventSet, x: NDArray, base: list[NDArray], slope: list[NDArray]) -> dict[str, NDArray]:
    """Hit probabilities (E, K) of events and their derivatives for the parameter vector x (``_split``
    layout; cells of ``es`` index the compact tables ``base`` (conditional logits) and ``slope``)."""
    load, fm, fr, fe, shift = _split(x)
    c = es.cell[:, 0]
    k = es.kind
    a = np.choose(k, [b[c] for b in base]) + shift[k]
    da = np.choose(k, [sl[c] for sl in slope])
    s = np.asarray(load)[k]
    p = expit(a[:, None] + s[:, None] * _GH_X)
    fm_e = fm[np.clip(es.age, 1, HIT_AGES) - 1][:, None]
    fr_e = fr[np.clip(es.age, 1, MISS_AGES) - 1][:, None]
    sc = np.where(k == START, 1.0, es.scale)[:, None]
    el = np.r_[fe[:END_FRAMES], 1.0][es.to_end][:, None]
    eh = np.r_[fe[END_FRAMES:], 1.0][es.to_end][:, None]
    kk = k[:, None]
    loss = (1.0 - p) * fm_e * el
    raw = np.where(kk == START, p * eh, np.where(kk == STAY, 1.0 - loss, p * fr_e * eh))
    q_un = raw * sc
    inside = (q_un > 0.0) & (q_un < 1.0)
    slope = np.where(kk == START, eh, np.where(kk == STAY, fm_e * el, fr_e * eh))
    dq_dl = p * (1.0 - p) * slope * sc * inside
    dq_dfm = np.where(kk == STAY, -loss * sc, 0.0) * inside
    dq_dfr = np.where(kk == RECOVER, q_un, 0.0) * inside
    near = es.to_end[:, None] < END_FRAMES
    dq_del = np.where(near & (kk == STAY), -loss * sc, 0.0) * inside
    dq_deh = np.where(near & (kk != STAY), q_un, 0.0) * inside
    return {"q": np.clip(q_un, 0.0, 1.0), "dl": dq_dl, "dfm": dq_dfm, "dfr": dq_dfr, "del": dq_del,
            "deh": dq_deh, "ds": dq_dl * (da[:, None] + _GH_X)}


def _gradient(es: EventSet, t: dict[str, NDArray], u: NDArray, n_par: int) -> NDArray[np.float64]:
    """Sum over events and nodes of u (E, K) times dq/dx, as a vector over the parameters (n_par,)."""
    grad = np.zeros(n_par)
    a, b, c = 3 + HIT_AGES, 3 + HIT_AGES + MISS_AGES, 3 + HIT_AGES + MISS_AGES + 2 * END_FRAMES
    for kind in (START, STAY, RECOVER):
        sel = es.kind == kind
        grad[kind] += float((u[sel] * t["ds"][sel]).sum())
        grad[c + kind] += float((u[sel] * t["dl"][sel]).sum())
    grad[3:a] += np.bincount(np.clip(es.age, 1, HIT_AGES) - 1, weights=(u * t["dfm"]).sum(axis=1),
                             minlength=HIT_AGES)
    grad[a:b] += np.bincount(np.clip(es.age, 1, MISS_AGES) - 1, weights=(u * t["dfr"]).sum(axis=1),
                             minlength=MISS_AGES)
    end = np.minimum(es.to_end, END_FRAMES)
    for j, key in enumerate(("del", "deh")):
        lo = b + j * END_FRAMES
        grad[lo : lo + END_FRAMES] += np.bincount(end, weights=(u * t[key]).sum(axis=1),
                                                  minlength=END_FRAMES + 1)[:END_FRAMES]
    return grad


def log_likelihood_and_gradient(
    ev: ChainEvents, x: NDArray, base: list[NDArray], slope: list[NDArray]
) -> tuple[float, NDArray[np.float64]]:
    """The conditional log-likelihood (:func:`chain_log_likelihood`) at parameters x (``_split`` layout) and
    its gradient, for events whose cells index the compact conditional-logit tables ``base`` (at x's
    loadings, without the shifts) and their slopes ``slope`` (:func:`_logit_slope`)."""
    es, mp, n = ev.outcomes, ev.miss_path, ev.n_tracks
    t_o = _event_terms(es, x, base, slope)
    q = np.clip(t_o["q"], 1e-12, 1 - 1e-12)
    ll = _track_sums(es, np.where(es.hit[:, None], np.log(q), np.log1p(-q)), n)
    log_w = np.log(_GH_W)
    num = logsumexp(ll + log_w, axis=1)
    post = np.exp(ll + log_w - num[:, None])  # (T, K) posterior weights of the nodes
    r = np.where(es.hit[:, None], 1.0 / q, -1.0 / (1.0 - q)) * es.count[:, None]
    grad = _gradient(es, t_o, post[es.track] * r, len(x))
    t_m = _event_terms(mp, x, base, slope)
    q_m = np.clip(t_m["q"], 0.0, 1 - 1e-12)
    miss = np.exp(_track_sums(mp, np.log1p(-q_m), n))  # (T, K)
    den = np.clip(((1.0 - miss) * _GH_W).sum(axis=1), 1e-300, None)
    v = (miss * _GH_W / den[:, None])[mp.track] * (-1.0 / (1.0 - q_m)) * mp.count[:, None]
    grad += _gradient(mp, t_m, v, len(x))
    return float((num - np.log(den)).sum()), grad


def _split(x: NDArray) -> tuple[tuple[float, float, float], NDArray, NDArray, NDArray, NDArray]:
    """Parameter vector -> loadings (3,), miss-age, recover-age and end factors (loss then hit), table logit
    shifts (3,)."""
    a, b, c = 3 + HIT_AGES, 3 + HIT_AGES + MISS_AGES, 3 + HIT_AGES + MISS_AGES + 2 * END_FRAMES
    return (float(x[0]), float(x[1]), float(x[2])), np.exp(x[3:a]), np.exp(x[a:b]), np.exp(x[b:c]), x[c:]


def fit_chain_ml(ev: ChainEvents, tables: tuple[NDArray, NDArray, NDArray]) -> ChainFit:
    """Joint maximum-likelihood fit (module docstring) on the events of tracks detected at least once;
    the count-ratio tables (start, stay, recover; [range][occlusion][truncated]) give the cell patterns."""
    tables = tuple(np.asarray(t, dtype=np.float64) for t in tables)  # type: ignore[assignment]
    n_factors = HIT_AGES + MISS_AGES + 2 * END_FRAMES
    es = ev.outcomes
    if not ev.n_tracks:
        ones = (1.0,) * END_FRAMES
        return ChainFit((0.0, 0.0, 0.0), (1.0,) * HIT_AGES, (1.0,) * MISS_AGES, ones, ones, *tables)
    used = [bool(np.any(es.kind == k)) for k in (START, STAY, RECOVER)]
    # the reference ages (factor 1): the longest hit age, the first miss age
    used_fm = [k < HIT_AGES - 1 and bool(np.any((es.kind == STAY) & (es.age == k + 1)))
               for k in range(HIT_AGES)]
    used_fr = [k > 0 and bool(np.any((es.kind == RECOVER) & (es.age == k + 1))) for k in range(MISS_AGES)]
    used_fe = [bool(np.any((es.to_end == k) & (es.kind == STAY))) for k in range(END_FRAMES)]
    used_fe += [bool(np.any((es.to_end == k) & (es.kind != STAY))) for k in range(END_FRAMES)]
    # conditional logits are needed only at the cells that hold events
    cells, inverse = np.unique(np.vstack([es.cell, ev.miss_path.cell]), axis=0, return_inverse=True)
    local = [t[cells[:, 0], cells[:, 1], cells[:, 2]] for t in tables]
    n_out = len(es.cell)
    zeros = np.zeros((len(inverse), 2), dtype=np.int64)
    ev_c = ChainEvents(
        ev.n_tracks,
        replace(es, cell=np.column_stack([inverse[:n_out], zeros[:n_out]])),
        replace(ev.miss_path, cell=np.column_stack([inverse[n_out:], zeros[n_out:]])),
    )
    cache: dict[tuple[float, ...], tuple[list[NDArray], list[NDArray]]] = {}

    def objective(x: NDArray) -> tuple[float, NDArray]:
        load = (float(x[0]), float(x[1]), float(x[2]))
        if load not in cache:
            cache.clear()
            base = [conditional_logit(t, sk) for t, sk in zip(local, load, strict=True)]
            cache[load] = (base, [_logit_slope(b, sk) for b, sk in zip(base, load, strict=True)])
        ll, grad = log_likelihood_and_gradient(ev_c, x, *cache[load])
        prior = 0.5 * float((x[3 : 3 + n_factors] ** 2).sum()) / FACTOR_PRIOR_SD**2
        prior += 0.5 * float((x[:3] ** 2).sum()) / SIGMA_PRIOR_SD**2
        g_prior = np.zeros(len(x))
        g_prior[3 : 3 + n_factors] = x[3 : 3 + n_factors] / FACTOR_PRIOR_SD**2
        g_prior[:3] = x[:3] / SIGMA_PRIOR_SD**2
        return -ll + prior, -grad + g_prior

    # the stay loading fixes the sign of u; the start and recover loadings may have either sign
    bounds = [(-MAX_SIGMA, MAX_SIGMA) if used[0] else (0.0, 0.0), (0.0, MAX_SIGMA) if used[1] else (0.0, 0.0),
              (-MAX_SIGMA, MAX_SIGMA) if used[2] else (0.0, 0.0)]
    bounds += [(-3.0, 3.0) if u else (0.0, 0.0) for u in used_fm + used_fr + used_fe]
    bounds += [(-4.0, 4.0) if u else (0.0, 0.0) for u in used]
    best = None
    for s0 in (0.4, 1.5):
        x0 = np.zeros(3 + n_factors + 3)
        x0[:3] = [s0 if u else 0.0 for u in used]
        res = minimize(objective, x0, method="L-BFGS-B", jac=True, bounds=bounds)
        if best is None or res.fun < best.fun - 1e-9:
            best = res
    s, fm, fr, fe, shift = _split(best.x)  # type: ignore[union-attr]
    rs = tuple(round(v, 4) for v in s)
    return ChainFit(
        rs,  # type: ignore[arg-type]
        tuple(round(float(v), 4) for v in fm),
        tuple(round(float(v), 4) for v in fr),
        tuple(round(float(v), 4) for v in fe[:END_FRAMES]),
        tuple(round(float(v), 4) for v in fe[END_FRAMES:]),
        *(np.round(population_mean(conditional_logit(t, sk) + d, rk), 5)
          for t, sk, rk, d in zip(tables, s, rs, shift, strict=True)),
    )
