"""sAMOTA / AMOTA / AMOTP and the CLEAR tables exactly as AB3DMOT's ``scripts/KITTI/evaluate.py`` computes
them (xinshuoweng/AB3DMOT at 61f3bd7, the KITTI devkit's ``trackingEvaluation`` with AB3DMOT's additions).

Per class, over all the sequences (see docs/eval.md, "sAMOTA: the AB3DMOT protocol"):

- Loading: ground-truth and tracker rows whose lower-case type *contains* one of the class's strings (car:
  ``car``, ``van``; pedestrian: ``pedestrian``, ``person_sitting``; cyclist: ``cyclist``) or ``dontcare``,
  except rows with track id -1 that are not DontCare. Ground-truth DontCare rows are ignore regions; tracker
  DontCare rows stay tracker boxes. KITTI tracking's ``Person`` is not loaded for pedestrians.
- Each sequence has one frame more than its seqmap count (the devkit's ``end - start + 1``).
- Scores: each pass replaces every tracker box's score by its track's mean, recomputed from the previous
  pass's scores (Python's sequential ``sum(list) / n``, so a mean can move by an ulp between passes), and
  drops the tracks whose mean is below the pass's threshold.
- Per frame: cost 1 - overlap (3D: camera-frame 3D IoU; 2D: image-box IoU), 1e9 above 1 - threshold, the
  devkit's Munkres (:mod:`dft_bench.eval.munkres`); a pair with cost < 1e9 is a true positive.
- Ignored ground truth: occlusion > 2, truncation > 0, or a neighbouring type (car: ``van``; pedestrian:
  ``person_sitting``). Ignored tracker boxes: neighbouring type, image height <= 25 px, or more than half of
  the box inside a DontCare region, unless the box was matched in this frame *or in any earlier pass* (the
  script's ``valid`` flag is never reset; passes run: all boxes, the recall points, the best threshold).
- Counts: TP includes matches to ignored ground truth (ignored TP), FN excludes ignored ground truth,
  FP = boxes - (TP - ignored TP) - ignored boxes - ignored TP; n_gt = ground truth - ignored ground truth;
  MOTA = 1 - (FN + FP + IDS) / n_gt, MODA without IDS, MOTAL with log10(IDS), MOTP = mean 1 - cost of all
  TP, MODP = per-frame mean overlap of non-ignored TP (1 for frames without), averaged over frames;
  recall = TP / (TP + FN), precision = TP / (TP + FP), FAR = FP / frames.
- Trajectories (per ground-truth id, over the frames it appears in): ID switches, fragmentations and
  MT / PT / ML (tracked ratio > 0.8 / else / < 0.2) with the devkit's rules, ignored frames skipped.
- Recall points: the scores of the first pass's TP sorted high to low; ``getThresholds`` picks the score at
  which the TP count is closest to each r = k / L (r accumulated as a float), k = 1, 2, ...;
  sMOTA_r = min(1, max(0, 1 - (FN + FP + IDS - (1 - r) n_gt) / (r n_gt))); sAMOTA, AMOTA, AMOTP are the
  sums over the recall points divided by L; the best single threshold is the first with the highest MOTA
  (> 0; otherwise every box is kept).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from dft_bench.eval.ab3dmot_boxes import camera_boxes, camera_iou_3d_pairs, image_overlap_pairs
from dft_bench.eval.data import TrackRows
from dft_bench.eval.munkres import munkres_into
from dft_data.errors import DftInputError

MAX_COST = 1e9
#: The type strings each class loads (substring match), and its neighbouring (ignored) types.
LOADED_TYPES = {
    "car": ("car", "van"), "pedestrian": ("pedestrian", "person_sitting"), "cyclist": ("cyclist",),
}
NEIGHBOUR_TYPE = {"car": "van", "pedestrian": "person_sitting", "cyclist": ""}
FIRST_THRESHOLD = -10000.0  # the script's "keep everything" threshold


@dataclass(frozen=True)
class Ab3dmotSettings:
    """sim: "3d" (camera-frame 3D IoU) or "2d" (image boxes); iou: the match threshold; points: recall
    points L (the script's num_sample_pts - 1); the KITTI ignore limits."""

    sim: str = "3d"
    iou: float = 0.25
    points: int = 40
    max_occlusion: int = 2
    max_truncation: int = 0
    min_height: float = 25.0
    dontcare_ioa: float = 0.5


@dataclass(frozen=True)
class ClearResult:
    """One pass of the script's ``compute3rdPartyMetrics``: ratios as fractions, counts as integers (None:
    a count the ``dft`` protocol does not have)."""

    threshold: float
    recall_point: float
    sMOTA: float
    MOTA: float
    MOTP: float
    MOTAL: float
    MODA: float
    MODP: float | None
    recall: float
    precision: float
    F1: float
    FAR: float
    MT: float
    PT: float
    ML: float
    TP: int
    ignored_TP: int | None
    FP: int
    FN: int
    ignored_FN: int | None
    IDS: int
    FRAG: int
    gt_objects: int
    ignored_gt_objects: int | None
    gt_trajectories: int
    tracker_objects: int
    ignored_tracker_objects: int | None
    tracker_trajectories: int | None


@dataclass(frozen=True)
class SamotaResult:
    """One class: the CLEAR result at each recall point, the best single threshold's, and the averages
    (fractions)."""

    protocol: str
    sim: str
    iou: float
    points: int
    curve: tuple[ClearResult, ...]
    best: ClearResult | None
    sAMOTA: float
    AMOTA: float
    AMOTP: float


_PERCENT = ("recall_point", "sMOTA", "MOTA", "MOTP", "MOTAL", "MODA", "MODP", "recall", "precision", "F1",
            "MT", "PT", "ML")


def _finite(value: float | int | None) -> float | int | None:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def clear_json(res: ClearResult) -> dict[str, Any]:
    """A CLEAR result for the eval JSON: ratios (and the recall point) in percent, None where the script has
    -inf; FAR (false positives per frame), the score threshold and counts as they are."""
    out: dict[str, Any] = {}
    for f in fields(res):
        v = getattr(res, f.name)
        out[f.name] = _finite(100.0 * v if f.name in _PERCENT and v is not None else v)
    return out


def samota_json(res: SamotaResult) -> dict[str, Any]:
    """The ``samota`` entry of a class in the eval JSON."""
    return {
        "protocol": res.protocol, "sim": res.sim, "iou": res.iou, "recall_points": res.points,
        "sAMOTA": _finite(100.0 * res.sAMOTA), "AMOTA": _finite(100.0 * res.AMOTA),
        "AMOTP": _finite(100.0 * res.AMOTP),
        "best": clear_json(res.best) if res.best is not None else None,
        "curve": [clear_json(p) for p in res.curve],
    }


def get_thresholds(scores: list[float], num_gt: int, points: int) -> tuple[list[float], list[float]]:
    """The script's ``getThresholds``: score thresholds and their recall points, the first (r = 0) dropped."""
    s = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    current = 0.0
    thresholds: list[float] = []
    recalls: list[float] = []
    step = 1.0 / float(points)
    for i, score in enumerate(s):
        left = (i + 1) / float(num_gt)
        last = i == len(s) - 1
        right = left if last else (i + 2) / float(num_gt)
        if (right - current) < (current - left) and not last:
            continue
        thresholds.append(float(score))
        recalls.append(current)
        current += step
    return thresholds[1:], recalls[1:]


@dataclass(frozen=True)
class _ClassData:
    """One class over all the sequences, flattened; frames run over every sequence (one extra each).

    gt_start / trk_start (F + 1,): row ranges per frame of the ground-truth objects and tracker boxes (in
    the flat order below); cost_start (F + 1,): offsets of each frame's (G_f, T_f) gated cost block in
    cost. gt_ignored (G,); traj_order: ground-truth rows grouped by (sequence, id), frame order within,
    traj_start (J + 1,) the group starts. trk_ids, trk_scores (T,); trk_candidate (T,): ignorable unless
    matched; track_order / track_start: tracker rows by (sequence, id) then frame, file order (the score
    lists).
    """

    gt_start: NDArray[np.int64]
    trk_start: NDArray[np.int64]
    cost_start: NDArray[np.int64]
    cost: NDArray[np.float64]
    gt_ignored: NDArray[np.bool_]
    traj_order: NDArray[np.int64]
    traj_start: NDArray[np.int64]
    trk_ids: NDArray[np.int64]
    trk_scores: NDArray[np.float64]
    trk_candidate: NDArray[np.bool_]
    track_order: NDArray[np.int64]
    track_start: NDArray[np.int64]
    n_frames: int
    gt_trajectories: int
    tracker_trajectories: int


def _loaded(rows: TrackRows, cls: str) -> NDArray[np.bool_]:
    wanted = (*LOADED_TYPES[cls], "dontcare")
    types = rows.type.astype(str)
    hit = np.zeros(len(rows), dtype=bool)
    for w in wanted:
        hit |= np.char.find(types, w) >= 0
    return hit & ~((rows.track_id == -1) & (rows.type != "dontcare"))


def _by_frame(frame: NDArray[np.int64], mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    idx = np.flatnonzero(mask)
    return idx[np.argsort(frame[idx], kind="stable")]


def _check_unique(trk: TrackRows, rows: NDArray[np.int64], cls: str) -> None:
    key = trk.frame[rows] * (2**31) + trk.track_id[rows]
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = rows[np.flatnonzero(key == key[first[np.argmax(counts > 1)]])[1]]
        raise DftInputError(
            trk.path, f"track id {trk.track_id[dup]} twice in frame {trk.frame[dup]} among the types "
            f"AB3DMOT's evaluation loads for {cls} ({', '.join(LOADED_TYPES[cls])}, dontcare)",
            int(trk.line[dup]))


def _overlaps(
    sim: str, gt: TrackRows, trk: TrackRows, gi: NDArray[np.int64], ti: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Overlap (P,) of the pairs (gt row gi[p], tracker row ti[p]) in the script's 3D or 2D mode."""
    if sim == "2d":
        return image_overlap_pairs(gt.box2d, trk.box2d, gi, ti, True)
    a = camera_boxes(gt.location, gt.hwl, gt.ry)
    b = camera_boxes(trk.location, trk.hwl, trk.ry)
    return camera_iou_3d_pairs(a, b, gi, ti)


def prepare_class(
    sequences: list[tuple[TrackRows, TrackRows, int]], cls: str, st: Ab3dmotSettings
) -> _ClassData:
    """Flatten the (ground truth, tracker, frames) of each sequence for one class (:class:`_ClassData`)."""
    neighbour = NEIGHBOUR_TYPE[cls]
    gt_start, trk_start, cost_start = [0], [0], [0]
    costs, gt_ign, gt_traj_key, trk_ids, trk_scores, trk_cand, trk_track_key = [], [], [], [], [], [], []
    n_gt = n_trk = n_cost = 0
    gt_trajectories = tracker_trajectories = 0
    for s, (gt, trk, frames) in enumerate(sequences):
        gl, tl = _loaded(gt, cls), _loaded(trk, cls)
        g_obj = _by_frame(gt.frame, gl & (gt.type != "dontcare"))
        g_dc = _by_frame(gt.frame, gl & (gt.type == "dontcare"))
        t_obj = _by_frame(trk.frame, tl)
        _check_unique(trk, t_obj, cls)
        gt_trajectories += np.unique(gt.track_id[g_obj]).size
        tracker_trajectories += np.unique(trk.track_id[t_obj[trk.type[t_obj] != "dontcare"]]).size
        n = frames + 1
        gb = np.searchsorted(gt.frame[g_obj], np.arange(n + 1))
        tb = np.searchsorted(trk.frame[t_obj], np.arange(n + 1))
        db = np.searchsorted(gt.frame[g_dc], np.arange(n + 1))
        pairs_g = [np.repeat(g_obj[gb[f] : gb[f + 1]], tb[f + 1] - tb[f]) for f in range(n)]
        pairs_t = [np.tile(t_obj[tb[f] : tb[f + 1]], gb[f + 1] - gb[f]) for f in range(n)]
        pg = np.concatenate(pairs_g).astype(np.int64) if pairs_g else np.zeros(0, np.int64)
        pt = np.concatenate(pairs_t).astype(np.int64) if pairs_t else np.zeros(0, np.int64)
        cost = 1.0 - _overlaps(st.sim, gt, trk, pg, pt)
        costs.append(np.where(cost <= 1.0 - st.iou, cost, MAX_COST))
        sizes = (gb[1:] - gb[:-1]) * (tb[1:] - tb[:-1])
        cost_start.extend((n_cost + np.cumsum(sizes)).tolist())
        n_cost += int(sizes.sum())
        gt_start.extend((n_gt + gb[1:]).tolist())
        trk_start.extend((n_trk + tb[1:]).tolist())
        n_gt += g_obj.size
        n_trk += t_obj.size
        gt_ign.append((gt.occlusion[g_obj] > st.max_occlusion) | (gt.truncation[g_obj] > st.max_truncation)
                      | (gt.type[g_obj] == neighbour))
        gt_traj_key.append(np.stack([np.full(g_obj.size, s), gt.track_id[g_obj]], axis=1))
        box = trk.box2d[t_obj]
        cand = (trk.type[t_obj] == neighbour) | (np.abs(box[:, 1] - box[:, 3]) <= st.min_height)
        dg = np.repeat(np.arange(t_obj.size), (db[trk.frame[t_obj] + 1] - db[trk.frame[t_obj]]))
        dd = np.concatenate([g_dc[db[f] : db[f + 1]] for f in trk.frame[t_obj]]) if t_obj.size else dg
        if dg.size:
            ioa = image_overlap_pairs(box, gt.box2d, dg, dd.astype(np.int64), False)
            cand |= np.bincount(dg, weights=(ioa > st.dontcare_ioa), minlength=t_obj.size) > 0
        trk_cand.append(cand)
        trk_ids.append(trk.track_id[t_obj])
        trk_scores.append(trk.score[t_obj])
        trk_track_key.append(np.stack([np.full(t_obj.size, s), trk.track_id[t_obj]], axis=1))
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    traj_order, traj_start = _groups(cat(gt_traj_key, np.int64).reshape(-1, 2))
    track_order, track_start = _groups(cat(trk_track_key, np.int64).reshape(-1, 2))
    return _ClassData(
        np.array(gt_start, np.int64), np.array(trk_start, np.int64), np.array(cost_start, np.int64),
        cat(costs, np.float64), cat(gt_ign, np.bool_), traj_order, traj_start, cat(trk_ids, np.int64),
        cat(trk_scores, np.float64), cat(trk_cand, np.bool_), track_order, track_start,
        sum(f + 1 for _, _, f in sequences), gt_trajectories, tracker_trajectories,
    )


def _groups(keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows (already in frame, file order) grouped by key (K, 2), order kept within a group; group starts."""
    if len(keys) == 0:
        return np.zeros(0, np.int64), np.zeros(1, np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(inv, kind="stable").astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(np.bincount(inv))]).astype(np.int64)
    return order, starts


#: Python's ``sum`` of floats is compensated (Neumaier) from 3.12 on, sequential before; the script's means
#: follow the interpreter it runs under, and so do ours.
COMPENSATED_SUM = sys.version_info >= (3, 12)


@numba.njit(cache=True)
def _python_sum(values: NDArray[np.float64], compensated: bool) -> float:
    """``sum(list_of_floats)`` as CPython computes it (sequential, or Neumaier's compensation from 3.12)."""
    total = 0.0
    c = 0.0
    for x in values:
        t = total + x
        if compensated:
            if abs(total) >= abs(x):
                c += (total - t) + x
            else:
                c += (x - t) + total
        total = t
    if compensated and c != 0.0 and np.isfinite(c):
        total += c
    return total


@numba.njit(cache=True)
def _mean_scores(
    scores: NDArray[np.float64], order: NDArray[np.int64], start: NDArray[np.int64], compensated: bool
) -> None:
    """Replace each track's scores by their mean, ``sum(list) / float(len(list))`` (in place)."""
    for k in range(start.shape[0] - 1):
        total = _python_sum(scores[order[start[k] : start[k + 1]]], compensated)
        mean = total / float(start[k + 1] - start[k])
        for q in range(start[k], start[k + 1]):
            scores[order[q]] = mean


@numba.njit(cache=True)
def _frames_pass(
    gt_start: NDArray[np.int64], trk_start: NDArray[np.int64], cost_start: NDArray[np.int64],
    cost: NDArray[np.float64], gt_ignored: NDArray[np.bool_], trk_ids: NDArray[np.int64],
    keep: NDArray[np.bool_], valid: NDArray[np.bool_], candidate: NDArray[np.bool_],
    assigned: NDArray[np.int64], matched: NDArray[np.bool_],
) -> tuple:
    """One pass over every frame: the devkit's association and counts. ``valid`` (T,) is updated in place;
    ``assigned`` (G,) gets the tracker id each ground truth is matched to (-1 if none), ``matched`` (T,)
    the matched tracker boxes. Returns (tp, itp, fp, fn, ifn, n_gt, n_igt, n_tr, n_itr, total_cost,
    modp_sum)."""
    tp = itp = fp = fn = ifn = n_gt = n_igt = n_tr = n_itr = 0
    total_cost = 0.0
    modp_sum = 0.0
    rows = np.zeros(64, dtype=np.int64)
    cols = np.zeros(64, dtype=np.int64)
    for f in range(gt_start.shape[0] - 1):
        g0, g1, t0, t1 = gt_start[f], gt_start[f + 1], trk_start[f], trk_start[f + 1]
        ng, nt_all = g1 - g0, t1 - t0
        kept = np.zeros(nt_all, dtype=np.int64)
        nt = 0
        for j in range(nt_all):
            if keep[t0 + j]:
                kept[nt] = j
                nt += 1
        kept = kept[:nt]
        n_gt += ng
        n_tr += nt
        c = np.empty((ng, nt))
        for i in range(ng):
            for j in range(nt):
                c[i, j] = cost[cost_start[f] + i * nt_all + kept[j]]
        m = min(ng, nt)
        if rows.shape[0] < m:
            rows = np.zeros(m, dtype=np.int64)
            cols = np.zeros(m, dtype=np.int64)
        n_assoc = munkres_into(c, rows, cols)
        tmptp = 0
        tmpc = 0.0
        tmpcs = np.zeros(ng)
        for i in range(ng):
            assigned[g0 + i] = -1
        for q in range(n_assoc):
            cc = c[rows[q], cols[q]]
            trow = t0 + kept[cols[q]]
            if cc < MAX_COST:
                assigned[g0 + rows[q]] = trk_ids[trow]
                valid[trow] = True
                matched[trow] = True
                total_cost += 1.0 - cc
                tmpc += 1.0 - cc
                tmpcs[rows[q]] = 1.0 - cc
                tp += 1
                tmptp += 1
            else:
                fn += 1
        nignoredtracker = 0
        for j in range(nt):
            trow = t0 + kept[j]
            if candidate[trow] and not valid[trow]:
                nignoredtracker += 1
        ignoredfn = 0
        nignoredtp = 0
        for i in range(ng):
            if gt_ignored[g0 + i]:
                if assigned[g0 + i] < 0:
                    ignoredfn += 1
                else:
                    nignoredtp += 1
                    tmpc -= tmpcs[i]
        tmptp -= nignoredtp
        itp += nignoredtp
        n_gt -= ignoredfn + nignoredtp
        n_igt += ignoredfn + nignoredtp
        n_itr += nignoredtracker
        fn += ng - n_assoc - ignoredfn
        ifn += ignoredfn
        fp += nt - tmptp - nignoredtracker - nignoredtp
        modp_sum += tmpc / float(tmptp) if tmptp != 0 else 1.0
    return tp, itp, fp, fn, ifn, n_gt, n_igt, n_tr, n_itr, total_cost, modp_sum


@numba.njit(cache=True)
def _trajectories(
    assigned: NDArray[np.int64], gt_ignored: NDArray[np.bool_], order: NDArray[np.int64],
    start: NDArray[np.int64],
) -> tuple:
    """The devkit's per-trajectory loop: (id switches, fragmentations, MT, PT, ML, ignored trajectories)."""
    ids = frag = mt = pt = ml = n_ign = 0
    for k in range(start.shape[0] - 1):
        s0, s1 = start[k], start[k + 1]
        n = s1 - s0
        g = assigned[order[s0:s1]]
        ign = gt_ignored[order[s0:s1]]
        if ign.all():
            n_ign += 1
            continue
        if (g == -1).all():
            ml += 1
            continue
        last_id = g[0]
        tracked = 1 if g[0] >= 0 else 0
        f = 0
        for f in range(1, n):
            if ign[f]:
                last_id = -1
                continue
            if last_id != g[f] and last_id != -1 and g[f] != -1 and g[f - 1] != -1:
                ids += 1
            if f < n - 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and g[f + 1] != -1:
                frag += 1
            if g[f] != -1:
                tracked += 1
                last_id = g[f]
        if n > 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and not ign[f]:
            frag += 1
        ratio = tracked / float(n - ign.sum())
        if ratio > 0.8:
            mt += 1
        elif ratio < 0.2:
            ml += 1
        else:
            pt += 1
    return ids, frag, mt, pt, ml, n_ign


class _Evaluation:
    """The script's evaluation object for one class: tracker scores and ``valid`` flags persist between
    passes, as they do there."""

    def __init__(self, data: _ClassData) -> None:
        self.d = data
        self.scores = data.trk_scores.copy()
        self.valid = np.zeros(data.trk_ids.size, dtype=bool)

    def run(self, threshold: float, recall_point: float) -> tuple[ClearResult, NDArray[np.float64]]:
        """One ``compute3rdPartyMetrics(threshold, recall_point)``; also the scores of its TP boxes."""
        d = self.d
        _mean_scores(self.scores, d.track_order, d.track_start, COMPENSATED_SUM)
        keep = ~(self.scores < threshold)
        assigned = np.full(d.gt_ignored.size, -1, dtype=np.int64)
        matched = np.zeros(d.trk_ids.size, dtype=bool)
        tp, itp, fp, fn, ifn, n_gt, n_igt, n_tr, n_itr, total_cost, modp_sum = _frames_pass(
            d.gt_start, d.trk_start, d.cost_start, d.cost, d.gt_ignored, d.trk_ids, keep, self.valid,
            d.trk_candidate, assigned, matched)
        ids, frag, mt, pt, ml, n_ign = _trajectories(assigned, d.gt_ignored, d.traj_order, d.traj_start)
        counted = d.gt_trajectories - n_ign
        mt_r, pt_r, ml_r = (mt / counted, pt / counted, ml / counted) if counted else (0.0, 0.0, 0.0)
        if fp + tp == 0 or tp + fn == 0:
            recall = precision = 0.0
        else:
            recall, precision = tp / (tp + fn), tp / (fp + tp)
        f1 = 0.0 if recall + precision == 0 else 2.0 * precision * recall / (precision + recall)
        if n_gt == 0:
            mota = moda = smota = motal = -math.inf
        else:
            mota = 1.0 - (fn + fp + ids) / n_gt
            moda = 1.0 - (fn + fp) / n_gt
            excess = (fn + fp + ids - (1.0 - recall_point) * n_gt) / (recall_point * n_gt)
            smota = min(1.0, max(0.0, 1.0 - excess))
            motal = mota if ids == 0 else 1.0 - (fn + fp + math.log10(ids)) / n_gt
        res = ClearResult(
            threshold=float(threshold), recall_point=float(recall_point), sMOTA=smota, MOTA=mota,
            MOTP=total_cost / tp if tp else 0.0, MOTAL=motal, MODA=moda, MODP=modp_sum / d.n_frames,
            recall=recall, precision=precision, F1=f1, FAR=fp / d.n_frames, MT=mt_r, PT=pt_r, ML=ml_r,
            TP=tp, ignored_TP=itp, FP=fp, FN=fn, ignored_FN=ifn, IDS=ids, FRAG=frag,
            gt_objects=n_gt + n_igt, ignored_gt_objects=n_igt, gt_trajectories=d.gt_trajectories,
            tracker_objects=n_tr, ignored_tracker_objects=n_itr, tracker_trajectories=d.tracker_trajectories,
        )
        return res, self.scores[matched]


def evaluate_class(
    sequences: list[tuple[TrackRows, TrackRows, int]], cls: str, st: Ab3dmotSettings,
    on_point: Any = None,
) -> SamotaResult:
    """The script's evaluation of one class over (ground truth, tracker, frames) per sequence. A class the
    tracker has no trajectory of gets no passes (the script skips it): empty curve, averages 0."""
    data = prepare_class(sequences, cls, st)
    if data.tracker_trajectories == 0:
        return SamotaResult("ab3dmot", st.sim, st.iou, st.points, (), None, 0.0, 0.0, 0.0)
    ev = _Evaluation(data)
    first, scores = ev.run(FIRST_THRESHOLD, 1.0)
    thresholds, recalls = get_thresholds(scores.tolist(), first.TP + first.FN, st.points)
    curve: list[ClearResult] = []
    best_mota, best_threshold = 0.0, FIRST_THRESHOLD
    totals = [0.0, 0.0, 0.0]
    for thr, r in zip(thresholds, recalls, strict=True):
        res, _ = ev.run(thr, r)
        curve.append(res)
        totals[0] += res.sMOTA
        totals[1] += res.MOTA
        totals[2] += res.MOTP
        if res.MOTA > best_mota:
            best_mota, best_threshold = res.MOTA, thr
        if on_point is not None:
            on_point()
    best, _ = ev.run(best_threshold, 1.0)
    return SamotaResult("ab3dmot", st.sim, st.iou, st.points, tuple(curve), best,
                        totals[0] / st.points, totals[1] / st.points, totals[2] / st.points)
