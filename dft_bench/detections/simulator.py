"""Simulated detections drawn from a fitted :class:`~dft_bench.detections.model.DetectorModel`.

Each labelled track of a detected class runs the model's detected / missed chain over its frames within the
detector's reach (with its own detectability; hidden tracks are never detected); a detected frame gets
localisation errors around its labelled box (the scale-mixture copula through the quality bin's quantiles,
interpolated in range between the range bins' centres so that an error does not jump where a track crosses
a bin edge; each latent with its slow + fast memory, :mod:`dft_bench.detections.latent`), a heading flip
(Markov) and a score on the detector's scale (copula, memory). Neighbour types (Van for Car, ...) run the
neighbour chain and come out under the class's name. False positives are short tracks born beside labelled
objects (following them) or free (on scan structure when the frame has a scan, else at a fitted range /
azimuth), with fitted lifetime, size, jitter and score.

Randomness: a generator per track, ``default_rng([seed, int(seq), 0 | 1, track_id])`` (class tracks |
neighbour tracks), and per frame and class for false-positive births
``default_rng([seed, int(seq), 2, frame, class index])``, so any subset or order of sequences gives the
same bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from dft_bench.detections.chain import (
    RECOVER,
    START,
    STAY,
    conditional_logit,
    frames_to_end,
    hit_probability,
)
from dft_bench.detections.fit import (
    QUALITY_LEVELS,
    bin_index,
    cells_of,
    mixture_cdf,
    points_in_rows,
    quality_bin,
    ray_extent,
    row_quantiles,
    two_faces,
)
from dft_bench.detections.latent import Latent, innovation_correlation
from dft_bench.detections.model import (
    QUANTILE_LEVELS,
    ClassModel,
    DetectorModel,
    lifetime_bin,
)
from dft_bench.detections.sources import DETECTED_CLASSES
from dft_data.geometry import points_in_boxes, wrap_angle
from dft_data.kitti import (
    TrackingRoot,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
)
from dft_data.kitti.calib import Calib

_LEVELS = np.asarray(QUANTILE_LEVELS)
#: Ground height (m, lidar frame) of free false positives in frames without a scan (KITTI's sensor height).
GROUND_Z = -1.73
#: Free false positives on scan structure: points this far (m) above the ground, outside every labelled box.
STRUCTURE_CLEARANCE = 0.4


def _from_latent(z: NDArray[np.float64] | float, quantiles: NDArray[np.float64]) -> NDArray[np.float64]:
    """Values of latent normals through the marginal given by quantiles at QUANTILE_LEVELS."""
    return np.interp(ndtr(z), _LEVELS, quantiles)


class _Out:
    """Detections collected for a sequence: lidar boxes, scores, classes, frames."""

    def __init__(self) -> None:
        self.boxes: list[NDArray[np.float64]] = []
        self.scores: list[float] = []
        self.classes: list[str] = []
        self.frames: list[int] = []

    def add(self, box: NDArray[np.float64], score: float, cls: str, frame: int) -> None:
        self.boxes.append(box)
        self.scores.append(score)
        self.classes.append(cls)
        self.frames.append(frame)


def _apply_errors(gt: NDArray[np.float64], e: NDArray[np.float64], flip: bool) -> NDArray[np.float64]:
    """A detected box from its labelled box (7,) and errors (7,) (``fit.box_errors``)."""
    az = np.arctan2(gt[1], gt[0])
    c, s = np.cos(az), np.sin(az)
    d = gt.copy()
    d[3:6] = gt[3:6] * np.exp(e[3:6])
    two = np.vstack([gt, d])
    radial = e[0] + 0.5 * float(np.diff(ray_extent(two, np.full(2, gt[6])))[0])
    d[0] += c * radial - s * e[1]
    d[1] += s * radial + c * e[1]
    d[2] += e[2]
    d[6] = float(wrap_angle(gt[6] + e[6] + np.pi * flip))
    return d


def _simulate_track(
    rng: np.random.Generator,
    cm: ClassModel,
    cls: str,
    frames: NDArray[np.int64],
    boxes: NDArray[np.float64],
    cells: NDArray[np.int64],
    p_hit: Callable[[int, bool, int], float],  # row, continues the previous frame, run age (fit.run_age)
    hidden: float,
    latent: tuple[NDArray[np.float64], NDArray[np.float64]],
    out: _Out,
) -> None:
    """One labelled track (rows sorted by frame): chain, errors, flips and scores; ``latent`` is the class's
    :func:`_latent_params`."""
    n = len(frames)
    u = rng.random((n, 2))
    eps = rng.standard_normal((n, 2, 9))
    if rng.random() < hidden:
        return
    err_q = np.asarray(cm.errors.quantiles)
    score_q = np.asarray(cm.score.quantiles)
    memory, mix = latent
    sigma = cm.errors.scale_sigma
    rbin = cells[:, 0]
    qbin = quality_bin(cells[:, 0], cells[:, 1], cells[:, 2], two_faces(boxes))
    err_rows = row_quantiles(err_q, qbin % QUALITY_LEVELS, np.hypot(boxes[:, 0], boxes[:, 1]), cm.range_edges)
    lat = Latent(memory, eps[0], mix)
    det = flip = False
    age = 0
    for i in range(n):
        cont = i > 0 and frames[i] == frames[i - 1] + 1
        if cont:
            lat.step(eps[i])
        elif i > 0:
            lat = Latent(memory, eps[i], mix)
        z = lat.value
        z[:7] = ndtri(np.clip(mixture_cdf(z[:7] * np.exp(sigma * z[8]), sigma), 1e-9, 1 - 1e-9))
        if not cont:
            age = 0
        elif det:
            age = age - 1 if age < 0 else -1
        else:
            age = age + 1 if age > 0 else 1
        det = bool(u[i, 0] < p_hit(i, cont, age))
        flip_p = cm.errors.flip_stay if (cont and flip) else cm.errors.flip_start[rbin[i]]
        flip = bool(u[i, 1] < flip_p)
        if det:
            e = np.array([_from_latent(z[j], err_rows[i, j]) for j in range(7)])
            out.add(
                _apply_errors(boxes[i], e, flip),
                float(_from_latent(z[7], score_q[qbin[i]])),
                cls,
                int(frames[i]),
            )


def _latent_params(cm: ClassModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Memories (9, 3) of a track's latents (7 error components, the score, the copula's scale) and the
    correlation (9, 9) of their innovations (:func:`dft_bench.detections.latent.innovation_correlation` for
    the error components, none for the others): one class's, the same for all its tracks."""
    memory = np.vstack([cm.errors.memory, [cm.score.memory], [cm.errors.scale_memory]])
    mix = np.eye(len(memory))
    mix[:7, :7] = innovation_correlation(np.asarray(cm.errors.correlation), memory[:7])
    return memory, mix


def _class_tracks(
    seed: int,
    seq: str,
    cm: ClassModel,
    cls: str,
    labels: pd.DataFrame,
    boxes: NDArray[np.float64],
    n_points: NDArray[np.float64] | None,
    out: _Out,
) -> None:
    """Detections of the class's labelled tracks and of its neighbour types' tracks."""
    ch = cm.detect
    load = np.asarray(ch.detectability_sigma, dtype=np.float64)
    tables = (ch.p_first, ch.p_stay, ch.p_recover)
    first, stay, rec = (conditional_logit(np.asarray(t), sk) for t, sk in zip(tables, load, strict=True))
    factor = np.asarray(ch.points_factor) if (n_points is not None and ch.points_factor) else None
    miss_f, rec_f = np.asarray(ch.miss_age_factor), np.asarray(ch.recover_age_factor)
    latent = _latent_params(cm)
    for stream, types in ((0, (cls,)), (1, cm.neighbour.types)):
        sel = np.nonzero(labels["type"].isin(list(types)).to_numpy())[0]
        if len(sel) == 0:
            continue
        tracks = labels["track_id"].to_numpy(np.int64)[sel]
        for tid in np.unique(tracks):
            rows = sel[tracks == tid]
            rows = rows[boxes[rows, 0] <= ch.max_forward]
            if len(rows) == 0:
                continue
            rows = rows[np.argsort(labels["frame"].to_numpy(np.int64)[rows], kind="stable")]
            fr = labels["frame"].to_numpy(np.int64)[rows]
            cells = cells_of(boxes[rows], labels.iloc[rows], cm.range_edges)
            b = boxes[rows]
            scale = np.ones(len(rows))
            if factor is not None and stream == 0:
                scale = factor[bin_index(n_points[rows], ch.points_edges)]  # type: ignore[index]

            near_end = np.minimum(frames_to_end(fr), len(ch.end_loss_factor))
            end_loss = np.r_[ch.end_loss_factor, 1.0][near_end]
            end_hit = np.r_[ch.end_hit_factor, 1.0][near_end]
            rng = np.random.default_rng([seed, int(seq), stream, int(tid)])
            shift = load * rng.standard_normal()

            def p_hit(
                i: int, cont: bool, age: int, cells=cells, scale=scale, stream=stream, shift=shift,
                end_loss=end_loss, end_hit=end_hit,
            ) -> float:
                if stream == 1:
                    nb = cm.neighbour
                    return nb.p_first if not cont else (nb.p_recover if age > 0 else nb.p_stay)
                r, o, t = cells[i]
                kind = START if not cont else (STAY if age < 0 else RECOVER)
                logit = (first, stay, rec)[kind][r, o, t] + shift[kind]
                return float(hit_probability(np.array([kind]), np.array([logit]), np.array([abs(age)]),
                                             scale[i : i + 1], miss_f, rec_f, end_loss[i : i + 1],
                                             end_hit[i : i + 1])[0])

            near = int(cells[:, 0].min())
            hidden = float(ch.p_hidden[near]) if stream == 0 else 0.0
            _simulate_track(rng, cm, cls, fr, b, cells, p_hit, hidden, latent, out)


def structure_points(points: NDArray[np.float32], gt_boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Scan points (K, 3) in the camera's view on structure above the ground, outside labelled boxes,
    with the ground height in the last column's place (K, 3: x, y, ground z)."""
    p = np.asarray(points[:, :3], dtype=np.float64)
    ground = float(np.percentile(p[:, 2], 5))
    ok = (p[:, 0] > 0) & (p[:, 2] > ground + STRUCTURE_CLEARANCE)
    ok &= np.abs(np.arctan2(p[:, 1], p[:, 0])) < np.radians(40.0)
    cand = np.nonzero(ok)[0]
    if len(gt_boxes) and len(cand):
        clear = np.hstack([gt_boxes[:, :3], gt_boxes[:, 3:6] + 2 * 0.5, gt_boxes[:, 6:]])  # 0.5 m every way
        cand = cand[points_in_boxes(p[cand], clear) < 0]
    return np.column_stack([p[cand, :2], np.full(len(cand), ground)])


def _false_positives(
    seed: int,
    seq: str,
    n_frames: int,
    cm: ClassModel,
    cls: str,
    labels: pd.DataFrame,
    boxes: NDArray[np.float64],
    structure: Callable[[int], NDArray[np.float64] | None],
    out: _Out,
) -> None:
    """False-positive tracks of one class over the sequence (births per frame, each followed to its end)."""
    fp = cm.fp
    frames = labels["frame"].to_numpy(np.int64)
    tids = labels["track_id"].to_numpy(np.int64)
    types = labels["type"].to_numpy(str)
    where = {(int(t), int(f)): i for i, (t, f) in enumerate(zip(tids, frames, strict=True))}
    life_p = np.asarray(fp.lifetime) / np.sum(fp.lifetime)
    pooled = (fp.offset_distance, fp.offset_bearing, fp.yaw_offset)
    score_q = np.asarray(fp.score.quantiles)
    memory = np.asarray(fp.score.memory)
    by_frame = {int(f): np.nonzero(frames == f)[0] for f in np.unique(frames)}
    for f in range(n_frames):
        rng = np.random.default_rng([seed, int(seq), 2, f, DETECTED_CLASSES.index(cls)])
        objs = by_frame.get(f, np.zeros(0, dtype=np.int64))
        rates = np.array([fp.birth_per_object.get(str(t), fp.birth_default) for t in types[objs]])
        n_anchor = rng.poisson(rates) if len(objs) else np.zeros(0, dtype=np.int64)
        anchors = np.repeat(objs, n_anchor)
        n_free = int(rng.poisson(fp.birth_free))
        for k in range(len(anchors) + n_free):
            life = int(rng.choice(len(life_p), p=life_p)) + 1
            u = rng.random(6)
            sign = 1.0 if u[5] < 0.5 else -1.0
            z_s = rng.standard_normal((life, 2, 1))
            jit = rng.normal(0.0, fp.jitter, (life, 2))
            dims = np.array([np.interp(u[2], _LEVELS, fp.size[j]) for j in range(3)])
            b_life = lifetime_bin(life)
            if k < len(anchors):
                own = fp.offset_by_type.get(str(types[anchors[k]]))
                tables = (own.distance, own.bearing, own.yaw) if own else pooled
                dist = np.interp(u[0], _LEVELS, tables[0])
                bearing = sign * np.interp(u[1], _LEVELS, tables[1])
                dyaw = np.interp(u[3], _LEVELS, tables[2])
                base = None
            else:
                base = free_anchor(structure(f), u, fp.free_range, fp.free_azimuth)
            lat = Latent(memory, z_s[0])
            last = boxes[anchors[k]] if k < len(anchors) else None
            for j in range(life):
                g = f + j
                if g >= n_frames:
                    break
                if j > 0:
                    lat.step(z_s[j])
                box = np.zeros(7)
                box[3:6] = dims
                if base is None:
                    i = where.get((int(tids[anchors[k]]), g))
                    if i is not None:
                        last = boxes[i]
                    ang = last[6] + bearing  # type: ignore[index]
                    box[0] = last[0] + dist * np.cos(ang) + jit[j, 0]  # type: ignore[index]
                    box[1] = last[1] + dist * np.sin(ang) + jit[j, 1]  # type: ignore[index]
                    box[2] = last[2] - 0.5 * last[5] + 0.5 * dims[2]  # type: ignore[index]
                    box[6] = float(wrap_angle(last[6] + dyaw))  # type: ignore[index]
                else:
                    box[:2] = base[:2] + jit[j]
                    box[2] = base[2] + 0.5 * dims[2]
                    box[6] = base[3]
                out.add(box, float(_from_latent(lat.value[0], score_q[b_life])), cls, g)


def free_anchor(
    structure: NDArray[np.float64] | None,
    u: NDArray[np.float64],
    ranges: Sequence[float],
    azimuths: Sequence[float],
) -> NDArray[np.float64]:
    """(x, y, ground z, yaw) of a free false positive: on scan structure in the fitted range span when the
    frame has a scan, else at the fitted range / azimuth quantiles."""
    yaw = (u[4] * 2.0 - 1.0) * np.pi
    if structure is not None and len(structure):
        r = np.hypot(structure[:, 0], structure[:, 1])
        ok = np.nonzero((r >= ranges[0]) & (r <= ranges[-1]))[0]
        pick = structure[ok[int(u[0] * len(ok))]] if len(ok) else structure[int(u[0] * len(structure))]
        return np.array([pick[0], pick[1], pick[2], yaw])
    r = np.interp(u[0], _LEVELS, ranges)
    az = np.interp(u[1], _LEVELS, azimuths)
    return np.array([r * np.cos(az), r * np.sin(az), GROUND_Z, yaw])


def simulate_sequence(
    root: TrackingRoot, seq: str, model: DetectorModel, seed: int, calib: Calib | None = None
) -> pd.DataFrame:
    """Simulated detections of one sequence as KITTI result rows (18 columns, camera frame, track id -1),
    sorted by frame."""
    calib = calib or root.calib(seq)
    labels = root.labels(seq)
    labels = labels[labels["type"] != "DontCare"].reset_index(drop=True)
    boxes = labels_to_lidar_boxes(labels, calib) if len(labels) else np.zeros((0, 7))
    n_frames = root.num_frames(seq)
    scans = set(root.scan_frames(seq)) if root.has_scans(seq) else set()
    frames = labels["frame"].to_numpy(np.int64)
    n_points = points_in_rows(root, seq, frames, boxes) if scans else None
    cache: dict[int, NDArray[np.float64] | None] = {}

    def structure(f: int) -> NDArray[np.float64] | None:
        if f not in scans:
            return None
        if f not in cache:
            cache.clear()
            cache[f] = structure_points(root.read_scan(seq, f), boxes[frames == f])
        return cache[f]

    out = _Out()
    for cls, cm in model.classes.items():
        _class_tracks(seed, seq, cm, cls, labels, boxes, n_points, out)
        _false_positives(seed, seq, n_frames, cm, cls, labels, boxes, structure, out)
    if not out.boxes:
        return lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
    order = np.argsort(np.asarray(out.frames), kind="stable")
    return lidar_boxes_to_labels(
        np.asarray(out.boxes)[order],
        calib,
        [out.classes[i] for i in order],
        frames=np.asarray(out.frames)[order],
        scores=np.asarray(out.scores)[order],
    )

