"""Label statistics of a KITTI tracking root, and how two roots compare.

Everything is computed from ``label_02`` rows and the calibration, in each frame's lidar frame (so ego
motion is part of the motion figures, as in the raw labels): the BEV range ``hypot(x, y)`` of the box
centre, objects per frame, occlusion and truncation level shares, and per consecutive frame pair of a
track the BEV displacement (as a speed, m/s) and the yaw change with 180-degree label flips ignored.
Two samples compare by the two-sample Kolmogorov-Smirnov distance ``sup |F_a - F_b|``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.geometry import wrap_angle
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.root import TrackingRoot

CLASSES = ("Car", "Pedestrian", "Cyclist")
QUANTILES = (0.5, 0.9, 0.99)
OCCLUSION_LEVELS = (0, 1, 2, 3)
TRUNCATION_LEVELS = (0, 1, 2)
FRAME_RATE_HZ = 10.0


def ks_distance(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    """Two-sample Kolmogorov-Smirnov distance ``sup_x |F_a(x) - F_b(x)|`` of samples a (N,) and b (M,)
    (empirical CDFs, right-continuous); 1.0 when exactly one sample is empty, 0.0 when both are."""
    a = np.sort(np.asarray(a, dtype=np.float64).ravel())
    b = np.sort(np.asarray(b, dtype=np.float64).ravel())
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else 1.0
    x = np.concatenate([a, b])
    fa = np.searchsorted(a, x, side="right") / len(a)
    fb = np.searchsorted(b, x, side="right") / len(b)
    return float(np.abs(fa - fb).max())


def yaw_change(yaw0: NDArray[np.floating], yaw1: NDArray[np.floating]) -> NDArray[np.float64]:
    """Absolute yaw change (N,) in radians, in [0, pi/2], between headings yaw0 and yaw1 (N,): a change
    near 180 degrees counts as a label flip, so ``d`` and ``pi - d`` are the same change."""
    d = np.abs(wrap_angle(np.asarray(yaw1, dtype=np.float64) - np.asarray(yaw0, dtype=np.float64)))
    return np.minimum(d, np.pi - d)


def object_table(labels: pd.DataFrame, calib: Calib, seq: str = "") -> pd.DataFrame:
    """One row per labelled Car / Pedestrian / Cyclist: ``seq frame track_id type occluded truncated``
    and its lidar box centre ``x y`` (m), ``range`` (m, BEV) and ``yaw`` (rad)."""
    obj = labels[labels["type"].isin(CLASSES)].reset_index(drop=True)
    boxes = labels_to_lidar_boxes(obj, calib) if len(obj) else np.zeros((0, 7))
    return pd.DataFrame(
        {
            "seq": np.full(len(obj), seq, dtype=object),
            "frame": obj["frame"].to_numpy(np.int64),
            "track_id": obj["track_id"].to_numpy(np.int64),
            "type": obj["type"].to_numpy(object),
            "occluded": obj["occluded"].to_numpy(np.int64),
            "truncated": obj["truncated"].to_numpy(np.float64),
            "x": boxes[:, 0],
            "y": boxes[:, 1],
            "range": np.hypot(boxes[:, 0], boxes[:, 1]),
            "yaw": boxes[:, 6],
        }
    )


_EMPTY_OBJECTS = pd.DataFrame(
    {
        c: pd.Series(dtype=object if c in ("seq", "type") else float)
        for c in ("seq", "frame", "track_id", "type", "occluded", "truncated", "x", "y", "range", "yaw")
    }
)


def motion_pairs(objects: pd.DataFrame, frame_rate_hz: float = FRAME_RATE_HZ) -> pd.DataFrame:
    """Per track and consecutive frame pair (t, t+1) of :func:`object_table` rows: ``type``, ``speed``
    (m/s, BEV displacement in the lidar frames times the frame rate) and ``yaw_change_deg`` (flips
    ignored). Gaps in a track (t to t+2 or later) make no pair."""
    cols = ["seq", "track_id", "frame", "type", "x", "y", "yaw"]
    o = objects[cols].sort_values(["seq", "track_id", "frame"], kind="stable").reset_index(drop=True)
    nxt = o.shift(-1)
    pair = (
        (nxt["seq"] == o["seq"]) & (nxt["track_id"] == o["track_id"]) & (nxt["frame"] == o["frame"] + 1)
    ).to_numpy(bool)
    a, b = o[pair], nxt[pair]
    step = np.hypot(
        b["x"].to_numpy(float) - a["x"].to_numpy(float), b["y"].to_numpy(float) - a["y"].to_numpy(float)
    )
    return pd.DataFrame(
        {
            "type": a["type"].to_numpy(object),
            "speed": step * frame_rate_hz,
            "yaw_change_deg": np.degrees(yaw_change(a["yaw"].to_numpy(float), b["yaw"].to_numpy(float))),
        }
    )


def objects_per_frame(objects: pd.DataFrame, frames: Mapping[str, int]) -> NDArray[np.int64]:
    """Labelled Car + Pedestrian + Cyclist count (N,) of every frame of the sequences ``frames`` (name ->
    frame count), frames without a labelled object included as zeros."""
    out = []
    for seq, n in frames.items():
        f = objects.loc[objects["seq"] == seq, "frame"].to_numpy(np.int64)
        out.append(np.bincount(f[(f >= 0) & (f < n)], minlength=n))
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class RootSamples:
    """The raw samples of a set of sequences: :func:`object_table` rows, :func:`motion_pairs` rows and
    objects per frame (N,)."""

    sequences: tuple[str, ...]
    objects: pd.DataFrame
    pairs: pd.DataFrame
    per_frame: NDArray[np.int64]

    def ranges(self, cls: str) -> NDArray[np.float64]:
        return self.objects.loc[self.objects["type"] == cls, "range"].to_numpy(np.float64)


def root_samples(root: TrackingRoot, sequences: Iterable[str]) -> RootSamples:
    """:class:`RootSamples` of ``sequences`` of ``root`` (labels and calib read)."""
    seqs = tuple(sequences)
    tables = [object_table(root.labels(s), root.calib(s), s) for s in seqs]
    objects = pd.concat(tables, ignore_index=True) if tables else _EMPTY_OBJECTS
    frames = {s: root.num_frames(s) for s in seqs}
    return RootSamples(seqs, objects, motion_pairs(objects), objects_per_frame(objects, frames))


def pool_samples(samples: Mapping[str, RootSamples]) -> RootSamples:
    """The samples of one or more roots as one (name -> samples), sequences renamed ``NAME/SSSS``."""
    if not samples:
        raise ValueError("pool_samples needs at least one root")
    objects = [s.objects.assign(seq=[f"{k}/{q}" for q in s.objects["seq"]]) for k, s in samples.items()]
    return RootSamples(
        tuple(f"{k}/{q}" for k, s in samples.items() for q in s.sequences),
        pd.concat(objects, ignore_index=True),
        pd.concat([s.pairs for s in samples.values()], ignore_index=True),
        np.concatenate([s.per_frame for s in samples.values()]),
    )


def _quantiles(x: NDArray[np.floating]) -> list[float | None]:
    return [float(q) for q in np.quantile(x, QUANTILES)] if len(x) else [None] * len(QUANTILES)


def _shares(levels: NDArray[np.integer], known: Sequence[int]) -> list[float]:
    n = max(len(levels), 1)
    return [float(np.count_nonzero(levels == k)) / n for k in known]


@dataclass(frozen=True)
class ClassStats:
    """One class's figures: rows (labelled boxes), tracks, range mean and quantiles (m), occlusion and
    truncation level shares, frame pairs, speed (m/s) and yaw change (deg) quantiles."""

    rows: int
    tracks: int
    range_mean: float | None
    range_q: list[float | None]
    occlusion: list[float]
    truncation: list[float]
    pairs: int
    speed_q: list[float | None]
    yaw_change_q: list[float | None]


@dataclass(frozen=True)
class RootStats:
    """Per-class :class:`ClassStats` and objects per frame (frames, mean, 90th percentile, max)."""

    sequences: tuple[str, ...]
    classes: dict[str, ClassStats]
    frames: int
    per_frame_mean: float
    per_frame_p90: float
    per_frame_max: int
    quantiles: tuple[float, ...] = field(default=QUANTILES)

    def to_json(self) -> dict:
        return {
            "sequences": list(self.sequences),
            "quantiles": list(self.quantiles),
            "objects_per_frame": {
                "frames": self.frames,
                "mean": self.per_frame_mean,
                "p90": self.per_frame_p90,
                "max": self.per_frame_max,
            },
            "classes": {k: vars(v) for k, v in self.classes.items()},
        }


def summarise(samples: RootSamples) -> RootStats:
    """:class:`RootStats` of the samples."""
    o, p = samples.objects, samples.pairs
    classes = {}
    for cls in CLASSES:
        oc = o[o["type"] == cls]
        pc = p[p["type"] == cls]
        r = oc["range"].to_numpy(np.float64)
        classes[cls] = ClassStats(
            rows=len(oc),
            tracks=int(oc[["seq", "track_id"]].drop_duplicates().shape[0]),
            range_mean=float(r.mean()) if len(r) else None,
            range_q=_quantiles(r),
            occlusion=_shares(oc["occluded"].to_numpy(np.int64), OCCLUSION_LEVELS),
            truncation=_shares(
                np.rint(oc["truncated"].to_numpy(np.float64)).astype(np.int64), TRUNCATION_LEVELS
            ),
            pairs=len(pc),
            speed_q=_quantiles(pc["speed"].to_numpy(np.float64)),
            yaw_change_q=_quantiles(pc["yaw_change_deg"].to_numpy(np.float64)),
        )
    n = samples.per_frame
    return RootStats(
        samples.sequences,
        classes,
        frames=len(n),
        per_frame_mean=float(n.mean()) if len(n) else 0.0,
        per_frame_p90=float(np.quantile(n, 0.9)) if len(n) else 0.0,
        per_frame_max=int(n.max()) if len(n) else 0,
    )


@dataclass(frozen=True)
class Comparison:
    """Statistics of a root and a reference, and per class the KS distances of range, speed and yaw
    change, plus the KS distance of objects per frame."""

    stats: RootStats
    reference: RootStats
    ks: dict[str, dict[str, float]]
    ks_per_frame: float

    def to_json(self) -> dict:
        return {
            "root": self.stats.to_json(),
            "reference": self.reference.to_json(),
            "ks": self.ks,
            "ks_objects_per_frame": self.ks_per_frame,
        }


def compare(samples: RootSamples, reference: RootSamples) -> Comparison:
    """:class:`Comparison` of two roots' samples."""
    ks = {}
    for cls in CLASSES:
        a = samples.pairs[samples.pairs["type"] == cls]
        b = reference.pairs[reference.pairs["type"] == cls]
        ks[cls] = {
            "range": ks_distance(samples.ranges(cls), reference.ranges(cls)),
            "speed": ks_distance(a["speed"].to_numpy(float), b["speed"].to_numpy(float)),
            "yaw_change": ks_distance(
                a["yaw_change_deg"].to_numpy(float), b["yaw_change_deg"].to_numpy(float)
            ),
        }
    return Comparison(
        summarise(samples), summarise(reference), ks, ks_distance(samples.per_frame, reference.per_frame)
    )


def _fmt_q(q: list[float | None], digits: int) -> str:
    return " / ".join("-" if v is None else f"{v:.{digits}f}" for v in q)


def _fmt_shares(shares: list[float]) -> str:
    return " / ".join(f"{100 * v:.0f}" for v in shares)


def stats_table(
    stats: RootStats, reference: Comparison | None = None, name: str = "root", ref_name: str = "reference"
) -> pd.DataFrame:
    """A printable table (one row per class and source, strings): rows, tracks, range / speed / yaw change
    quantiles (:data:`QUANTILES`), occlusion and truncation level shares (%), and with a comparison
    (``stats`` must be its ``stats``) the reference's row below each class and the KS distances."""
    sides = [(name, stats)] if reference is None else [(name, stats), (ref_name, reference.reference)]
    q = "/".join(f"p{100 * v:g}" for v in QUANTILES)
    out = []
    for cls in CLASSES:
        for source, st in sides:
            c = st.classes[cls]
            row = {
                "class": cls,
                "source": source,
                "rows": f"{c.rows:,}",
                "tracks": f"{c.tracks:,}",
                f"range {q} (m)": _fmt_q(c.range_q, 1),
                "occluded 0/1/2/3 (%)": _fmt_shares(c.occlusion),
                "truncated 0/1/2 (%)": _fmt_shares(c.truncation),
                f"speed {q} (m/s)": _fmt_q(c.speed_q, 2),
                f"yaw change {q} (deg)": _fmt_q(c.yaw_change_q, 2),
            }
            if reference is not None:
                ks = reference.ks[cls]
                first = source == name
                row["KS range"] = f"{ks['range']:.3f}" if first else ""
                row["KS speed"] = f"{ks['speed']:.3f}" if first else ""
                row["KS yaw change"] = f"{ks['yaw_change']:.3f}" if first else ""
            out.append(row)
    return pd.DataFrame(out)


def per_frame_line(stats: RootStats) -> str:
    """``frames, objects per frame mean / p90 / max`` as one line."""
    return (
        f"{stats.frames:,} frames, Car + Pedestrian + Cyclist per frame: mean {stats.per_frame_mean:.2f}, "
        f"p90 {stats.per_frame_p90:g}, max {stats.per_frame_max}"
    )
