"""`dft flow-check`: how good are flow labels?

Without simulator truth: per object, the residual of ``p + flow`` (points of the object at t-1) against
the points of frame t inside the object's box at t, the mean nearest-neighbour distance (scipy cKDTree).
With simulator truth (``ROOT/training/sim_flow/SSSS/FFFFFF.npz``, consecutive pairs only) the metrics of
the scene-flow papers (FlowNet3D, PointPWC-Net) over the points the labels call valid:
EPE3D (mean end-point error, m), AccStrict (EPE < 5 cm or relative error < 5 %), AccRelax (10 cm / 10 %)
and outliers (EPE > 30 cm or relative > 10 %), overall, per class, for moving vs static points (true
motion in the world above ``moving_threshold_m``) and binned by the object's yaw change between the two
lidar frames (the rotation a label has to reproduce, ego rotation included).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from dft_data.errors import DftInputError
from dft_data.flow.labels import METHODS, FlowLabels
from dft_data.flow.pairs import pair_labels
from dft_data.flow.pipeline import FlowConfig, read_flow_npz, read_manifest
from dft_data.flow.tracklets import SequenceBoxes, sequence_boxes
from dft_data.geometry import SE3, points_in_boxes, wrap_angle
from dft_data.kitti.root import TrackingRoot

HIST_BIN_M = 0.001
HIST_BINS = 2000  # 1 mm bins up to 2 m, then one overflow bin: medians to the millimetre
METRIC_COLUMNS = ["source", "group", "value", "points", "epe3d", "epe_median", "acc_strict", "acc_relax",
                  "outliers"]
OBJECT_COLUMNS = ["source", "seq", "frame", "frame_to", "track_id", "class", "yaw_change_deg", "points",
                  "target_points", "residual_m", "epe3d"]


@dataclass(frozen=True)
class CheckConfig:
    """yaw_bins_deg: edges of the |yaw change| bins (deg); moving_threshold_m: world motion between the
    frames above which a point counts as moving; residual_margin_m: growth of the boxes' length and width
    (m each side) that picks frame t's points of an object."""

    yaw_bins_deg: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 180.0)
    moving_threshold_m: float = 0.05
    residual_margin_m: float = 0.05


def point_errors(flow: NDArray[np.floating], truth: NDArray[np.floating]) -> tuple[NDArray, NDArray]:
    """EPE (N,) and relative error (N,) = EPE / (|truth| + 1e-4), as in FlowNet3D's evaluation."""
    epe = np.linalg.norm(np.asarray(flow, np.float64) - np.asarray(truth, np.float64), axis=1)
    return epe, epe / (np.linalg.norm(np.asarray(truth, np.float64), axis=1) + 1e-4)


def scene_flow_metrics(flow: NDArray[np.floating], truth: NDArray[np.floating]) -> dict[str, float]:
    """EPE3D, AccStrict, AccRelax and outlier rate of flow (N, 3) against truth (N, 3), plain numpy."""
    epe, rel = point_errors(flow, truth)
    if len(epe) == 0:
        return {"points": 0, "epe3d": np.nan, "acc_strict": np.nan, "acc_relax": np.nan, "outliers": np.nan}
    return {
        "points": len(epe),
        "epe3d": float(epe.mean()),
        "acc_strict": float(np.mean((epe < 0.05) | (rel < 0.05))),
        "acc_relax": float(np.mean((epe < 0.1) | (rel < 0.1))),
        "outliers": float(np.mean((epe > 0.3) | (rel > 0.1))),
    }


@dataclass
class _Acc:
    """Sums of one group; the EPE histogram gives the median."""

    n: int = 0
    epe: float = 0.0
    strict: int = 0
    relax: int = 0
    outliers: int = 0
    hist: NDArray[np.int64] = field(default_factory=lambda: np.zeros(HIST_BINS + 1, dtype=np.int64))

    def add(self, epe: NDArray[np.float64], rel: NDArray[np.float64]) -> None:
        self.n += len(epe)
        self.epe += float(epe.sum())
        self.strict += int(((epe < 0.05) | (rel < 0.05)).sum())
        self.relax += int(((epe < 0.1) | (rel < 0.1)).sum())
        self.outliers += int(((epe > 0.3) | (rel > 0.1)).sum())
        self.hist += np.bincount(np.minimum((epe / HIST_BIN_M).astype(np.int64), HIST_BINS),
                                 minlength=HIST_BINS + 1)

    def row(self) -> dict[str, float]:
        if self.n == 0:
            return {"points": 0, "epe3d": np.nan, "epe_median": np.nan, "acc_strict": np.nan,
                    "acc_relax": np.nan, "outliers": np.nan}
        k = int(np.searchsorted(np.cumsum(self.hist), (self.n + 1) / 2))
        return {"points": self.n, "epe3d": self.epe / self.n, "epe_median": (k + 0.5) * HIST_BIN_M,
                "acc_strict": self.strict / self.n, "acc_relax": self.relax / self.n,
                "outliers": self.outliers / self.n}


@dataclass(frozen=True)
class CheckResult:
    """metrics: one row per (source, group, value) with METRIC_COLUMNS (empty without truth);
    objects: one row per labelled object and pair with OBJECT_COLUMNS; has_truth: sim_flow was found."""

    metrics: pd.DataFrame
    objects: pd.DataFrame
    has_truth: bool


@dataclass(frozen=True)
class _Source:
    name: str
    flow_dir: Path
    config: FlowConfig
    ego_known: dict[str, bool]
    stored: bool  # labels read from flow_dir, else computed with config (the --compare partner)


def _sources(flow_dirs: Sequence[Path], compare: bool) -> list[_Source]:
    out: list[_Source] = []
    for d in flow_dirs:
        man = read_manifest(Path(d))
        if man is None:
            raise DftInputError(Path(d) / "manifest.json", "no flow manifest: is this a `dft flow` output?")
        try:
            config = FlowConfig.from_options(man["options"])
            ego_known = {str(k): bool(v) for k, v in man["ego_known"].items()}
        except (KeyError, TypeError, ValueError) as e:
            raise DftInputError(Path(d) / "manifest.json", f"malformed flow manifest: {e}") from e
        names = {s.name for s in out}
        name = config.method if config.method not in names else f"{config.method} ({Path(d).name})"
        out.append(_Source(name, Path(d), config, ego_known, stored=True))
        if compare:
            other = next(m for m in METHODS if m != config.method)
            cfg = dataclasses.replace(config, method=other)
            out.append(_Source(f"{other} (computed)" if other in names | {name} else other, Path(d), cfg,
                               ego_known, stored=False))
    return out


def _yaw_label(edges: Sequence[float], i: int) -> str:
    return f"{edges[i]:g}-{edges[i + 1]:g} deg"


def check_flow(
    root: TrackingRoot | str | Path,
    flow_dirs: Sequence[str | Path],
    compare: bool = False,
    sequences: Sequence[str] | None = None,
    config: CheckConfig = CheckConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> CheckResult:
    """Check the labels in each of ``flow_dirs`` (`dft flow` outputs) against ``root``; ``compare`` adds
    the other method, computed on the fly with the same options. ``progress(done, total)`` is called
    before the first pair and after each one."""
    root = root if isinstance(root, TrackingRoot) else TrackingRoot(root)
    sources = _sources([Path(d) for d in flow_dirs], compare)
    truth_dir = root.base / "sim_flow"
    has_truth = truth_dir.is_dir()
    edges = config.yaw_bins_deg
    accs: dict[tuple[str, str, str], _Acc] = {}
    objects: list[dict] = []

    work = []
    for src in sources:
        seqs = sorted(src.ego_known) if sequences is None else sorted(set(sequences) & set(src.ego_known))
        for seq in seqs:
            frames = sorted(int(p.stem) for p in (src.flow_dir / seq).glob("[0-9]" * 6 + ".npz"))
            work.extend((src, seq, f) for f in frames)
    boxes_cache: dict[tuple[str, tuple[str, ...]], SequenceBoxes] = {}
    if progress is not None:
        progress(0, len(work))
    for done, (src, seq, tm1) in enumerate(work, start=1):
        key = (seq, src.config.classes)
        if key not in boxes_cache:
            boxes_cache[key] = sequence_boxes(root.labels(seq), root.calib(seq), src.config.classes,
                                              root.label_path(seq))
        _check_pair(root, src, seq, tm1, boxes_cache[key], truth_dir if has_truth else None, config,
                    accs, objects)
        if progress is not None:
            progress(done, len(work))

    rows = [{"source": s, "group": g, "value": v, **a.row()} for (s, g, v), a in accs.items()]
    metrics = _sorted_metrics(pd.DataFrame(rows, columns=METRIC_COLUMNS), [s.name for s in sources], edges)
    objects_df = pd.DataFrame(objects, columns=OBJECT_COLUMNS)
    return CheckResult(metrics=metrics, objects=objects_df, has_truth=has_truth)


def _sorted_metrics(metrics: pd.DataFrame, sources: list[str], edges: Sequence[float]) -> pd.DataFrame:
    """Rows by source, then all / class / motion / yaw, yaw bins in increasing order."""
    if metrics.empty:
        return metrics
    group_rank = {"all": 0, "class": 1, "motion": 2, "yaw": 3}
    yaw_rank = {_yaw_label(edges, i): i for i in range(len(edges) - 1)}
    keys = pd.DataFrame({
        "_s": metrics["source"].map({s: i for i, s in enumerate(sources)}),
        "_g": metrics["group"].map(group_rank),
        "_v": [yaw_rank.get(v, 0) for v in metrics["value"]],
        "value": metrics["value"],
    })
    order = keys.sort_values(["_s", "_g", "_v", "value"]).index
    return metrics.loc[order].reset_index(drop=True)


def _check_pair(root: TrackingRoot, src: _Source, seq: str, tm1: int, boxes: SequenceBoxes,
                truth_dir: Path | None, config: CheckConfig, accs: dict[tuple[str, str, str], _Acc],
                objects: list[dict]) -> None:
    """Add one pair's points to the group sums ``accs`` and its objects' rows to ``objects``."""

    def acc(group: str, value: str) -> _Acc:
        return accs.setdefault((src.name, group, value), _Acc())

    path = src.flow_dir / seq / f"{tm1:06d}.npz"
    stored = read_flow_npz(path)
    t = stored["frame_to"]
    p1 = np.asarray(root.read_scan(seq, tm1))
    if stored["flow"].shape[0] != len(p1):
        raise DftInputError(path, f"{stored['flow'].shape[0]} labels for a scan of {len(p1)} points")
    ego = SE3.from_matrix(stored["lidar_t_SE3_lidar_tm1"]) if src.ego_known.get(seq, False) else None
    if src.stored:
        labels = FlowLabels(stored["flow"], stored["valid"], stored["track_id"])
    else:
        labels = pair_labels(p1, boxes, tm1, t, ego, src.config)
    b0, b1 = boxes.at(tm1), boxes.at(t)
    row_t = {int(k): j for j, k in enumerate(b1.track_ids)}
    cls_of = {int(k): str(c) for k, c in zip(b0.track_ids, b0.classes, strict=True)}
    yaw_of = {int(k): float(np.rad2deg(abs(wrap_angle(b1.boxes[row_t[int(k)], 6] - b0.boxes[j, 6]))))
              for j, k in enumerate(b0.track_ids) if int(k) in row_t}

    truth, truth_valid = None, np.zeros(0, dtype=bool)
    tpath = None if truth_dir is None else truth_dir / seq / f"{tm1:06d}.npz"
    if tpath is not None and t == tm1 + 1 and tpath.is_file():
        with np.load(tpath, allow_pickle=False) as z:
            truth = z["flow"].astype(np.float64)
            truth_valid = z["valid"].astype(bool) if "valid" in z.files else np.ones(len(truth), dtype=bool)
        if truth.shape != (len(p1), 3) or truth_valid.shape != (len(p1),):
            raise DftInputError(tpath, f"truth flow {truth.shape} for a scan of {len(p1)} points")
    if truth is not None:
        v = labels.valid & truth_valid
        epe, rel = point_errors(labels.flow[v], truth[v])
        tid = labels.track_id[v]
        acc("all", "all").add(epe, rel)
        for k in np.unique(tid):
            sel = tid == k
            name = "background" if k < 0 else cls_of.get(int(k), "unknown")
            acc("class", name).add(epe[sel], rel[sel])
        if ego is not None:
            p = p1[v, :3].astype(np.float64)
            ego_flow = ego.transform_from(p) - p
            moving = np.linalg.norm(truth[v] - ego_flow, axis=1) > config.moving_threshold_m
            acc("motion", "moving").add(epe[moving], rel[moving])
            acc("motion", "static").add(epe[~moving], rel[~moving])
        yaw = np.array([yaw_of.get(int(k), np.nan) for k in tid]) if len(tid) else np.zeros(0)
        edges = np.asarray(config.yaw_bins_deg)
        b = np.digitize(yaw, edges[1:-1])
        for i in range(len(edges) - 1):
            sel = (b == i) & np.isfinite(yaw)
            if sel.any():
                acc("yaw", _yaw_label(config.yaw_bins_deg, i)).add(epe[sel], rel[sel])

    if not yaw_of:
        return
    p2 = np.asarray(root.read_scan(seq, t))[:, :3].astype(np.float64)
    in_t = points_in_boxes(p2, b1.boxes, config.residual_margin_m)
    moved = p1[:, :3].astype(np.float64) + labels.flow
    for k, yaw in yaw_of.items():
        mine = (labels.track_id == k) & labels.valid
        target = p2[in_t == row_t[k]]
        if not mine.any():
            continue
        residual = float(cKDTree(target).query(moved[mine])[0].mean()) if len(target) else np.nan
        epe = np.nan
        if truth is not None and (mine & truth_valid).any():
            both = mine & truth_valid
            epe = float(point_errors(labels.flow[both], truth[both])[0].mean())
        objects.append({"source": src.name, "seq": seq, "frame": tm1, "frame_to": t, "track_id": k,
                        "class": cls_of[k], "yaw_change_deg": yaw, "points": int(mine.sum()),
                        "target_points": len(target), "residual_m": residual, "epe3d": epe})


def summarise_objects(objects: pd.DataFrame, config: CheckConfig = CheckConfig()) -> pd.DataFrame:
    """Per source: residual (and EPE3D where truth exists) by yaw-change bin, mean and median over objects."""
    if objects.empty:
        return pd.DataFrame(columns=["source", "yaw_bin", "objects", "yaw_mean_deg", "residual_mean",
                                     "residual_median", "epe3d_mean"])
    edges = np.asarray(config.yaw_bins_deg)
    b = np.digitize(objects["yaw_change_deg"].to_numpy(), edges[1:-1])
    df = objects.assign(_bin=b)
    rows = []
    for (src, i), g in df.groupby(["source", "_bin"], sort=False):
        rows.append({"source": src, "yaw_bin": _yaw_label(config.yaw_bins_deg, int(i)), "_bin": int(i),
                     "objects": len(g), "yaw_mean_deg": g["yaw_change_deg"].mean(),
                     "residual_mean": g["residual_m"].mean(),
                     "residual_median": g["residual_m"].median(), "epe3d_mean": g["epe3d"].mean()})
    out = pd.DataFrame(rows)
    src_rank = {s: i for i, s in enumerate(dict.fromkeys(objects["source"]))}
    out = out.assign(_s=out["source"].map(src_rank)).sort_values(["_s", "_bin"])
    return out.drop(columns=["_s", "_bin"]).reset_index(drop=True)
