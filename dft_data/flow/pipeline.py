"""`dft flow`: label every frame pair of a tracking root, one unit of :mod:`dft_data.jobs` per pair.

A unit reads the scan of frame t-1, computes its labels (:func:`dft_data.flow.labels.compute_flow`) and
writes ``OUT/SSSS/FFFFFF.npz`` atomically; units run in this process, a spawned process pool or a Dask
cluster and give byte-identical files whatever runs them. A unit's payload is a :class:`PairJob`: paths,
the few boxes of both frames and the ego motion (a few hundred bytes), so the parent sends little and the
worker reads the scan itself; the unit side lives in :mod:`dft_data.flow.pair_unit`, which a worker
imports without this module's planning imports (pandas, scipy). ``OUT/manifest.json`` records options,
inputs, counts over the whole job, the ego-motion availability per sequence, the skipped pairs and each
pair's counts; the rerun rule is the job layer's (same options and inputs resume, others need
``overwrite``).
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dft_data.errors import DftInputError
from dft_data.flow.labels import DEFAULT_BOX_MARGIN, METHODS, FlowLabels, Method
from dft_data.flow.pair_unit import PairJob, label_pair, pair_counts
from dft_data.flow.tracklets import DEFAULT_CLASSES, SequenceBoxes, resolve_classes, sequence_boxes
from dft_data.geometry import SE3
from dft_data.jobs import Job, Progress, Record, Unit, run_job
from dft_data.jobs import read_manifest as read_manifest  # re-exported for the readers of a flow OUT
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import TrackingRoot

MANIFEST_VERSION = 1
COUNT_KEYS = ("points", "valid", "object_points", "object_valid")
#: Expected seconds of one pair (an HDL-64E scan of ~120k points: read, label, write), for the process
#: pool threshold of :func:`dft_data.jobs.pool_size` (the pairs run on threads, which have none).
PAIR_SECONDS = 0.01


@dataclass(frozen=True)
class FlowConfig:
    """Options of a labelling run (all of them go into the manifest and decide resumption)."""

    method: Method = "transformation"
    classes: tuple[str, ...] = DEFAULT_CLASSES
    box_margin: float = DEFAULT_BOX_MARGIN
    stride: int = 1
    ground_clearance: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown flow method {self.method!r}; expected one of {METHODS}")
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if not self.box_margin >= 0.0:
            raise ValueError(f"box margin must be >= 0 m, got {self.box_margin}")
        if not self.ground_clearance >= 0.0:
            raise ValueError(f"ground clearance must be >= 0 m, got {self.ground_clearance}")
        object.__setattr__(self, "classes", resolve_classes(self.classes))
        object.__setattr__(self, "box_margin", float(self.box_margin))
        object.__setattr__(self, "ground_clearance", float(self.ground_clearance))

    def options(self) -> dict[str, Any]:
        return {"method": self.method, "classes": list(self.classes), "box_margin": self.box_margin,
                "stride": self.stride, "ground_clearance": self.ground_clearance}

    @staticmethod
    def from_options(options: dict[str, Any]) -> FlowConfig:
        """The config of a manifest's ``options`` (KeyError / TypeError / ValueError when malformed)."""
        return FlowConfig(method=options["method"], classes=tuple(options["classes"]),
                          box_margin=float(options["box_margin"]), stride=int(options["stride"]),
                          ground_clearance=float(options.get("ground_clearance", 0.0)))


@dataclass(frozen=True)
class SequencePlan:
    seq: str
    num_frames: int
    ego_known: bool
    jobs: list[PairJob] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)


def read_flow_npz(path: str | Path) -> dict[str, Any]:
    """A flow npz as plain arrays (``method`` as str, ``frame_to`` as int); malformed -> DftInputError."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DftInputError(path, f"not a readable flow npz: {e}") from e
    need = ("flow", "valid", "track_id", "frame_to", "method", "lidar_t_SE3_lidar_tm1")
    missing = [k for k in need if k not in data]
    if missing:
        raise DftInputError(path, f"flow npz lacks {', '.join(missing)}")
    n = data["flow"].shape[0]
    if data["flow"].shape != (n, 3) or data["valid"].shape != (n,) or data["track_id"].shape != (n,):
        raise DftInputError(path, "flow, valid and track_id shapes disagree")
    data["frame_to"] = int(data["frame_to"])
    data["method"] = str(data["method"])
    return data


def _counts_from_file(path: Path) -> dict[str, int]:
    d = read_flow_npz(path)
    return pair_counts(FlowLabels(d["flow"], d["valid"], d["track_id"]))


def sequence_pairs(
    root: TrackingRoot, seq: str, stride: int
) -> tuple[int, list[tuple[int, int]], list[dict[str, Any]]]:
    """Frame count, the pairs (t-stride, t) with both scans, and the skipped pairs with their reason."""
    n = root.num_frames(seq)
    pairs = [(tm1, tm1 + stride) for tm1 in root.scan_pairs(seq, stride)]
    have = set(root.scan_frames(seq))
    skipped: list[dict[str, Any]] = []
    for tm1 in sorted(set(range(0, n - stride)) - {p[0] for p in pairs}):
        missing = [f for f in (tm1, tm1 + stride) if f not in have]
        skipped.append({"frame": tm1, "frame_to": tm1 + stride,
                        "reason": "missing scan " + ", ".join(f"{f:06d}" for f in missing)})
    return n, pairs, skipped


def make_job(
    seq: str,
    tm1: int,
    t: int,
    boxes: SequenceBoxes,
    ego: SE3 | None,
    config: FlowConfig,
    scan_path: str = "",
    out_path: str = "",
) -> PairJob:
    """The job of pair (tm1, t) from the sequence's boxes and the ego motion (None when unknown)."""
    b0, b1 = boxes.at(tm1), boxes.at(t)
    return PairJob(
        seq=seq, frame_tm1=tm1, frame_t=t, scan_path=scan_path, out_path=out_path,
        boxes_tm1=b0.boxes, track_ids_tm1=b0.track_ids, boxes_t=b1.boxes, track_ids_t=b1.track_ids,
        exclude_tm1=boxes.excluded_at(tm1).boxes, lidar_t_SE3_lidar_tm1=ego,
        method=config.method, box_margin=config.box_margin, ground_clearance=config.ground_clearance,
    )


def plan_sequence(root: TrackingRoot, seq: str, out: Path, config: FlowConfig) -> SequencePlan:
    """The jobs of one sequence (labels, calib and poses read here, once)."""
    n, pairs, skipped = sequence_pairs(root, seq, config.stride)
    boxes = sequence_boxes(root.labels(seq), root.calib(seq), config.classes, root.label_path(seq))
    poses = root.lidar_poses(seq)
    if poses is not None and pairs and len(poses) <= pairs[-1][1]:
        raise DftInputError(root.oxts_path(seq), f"{len(poses)} oxts lines, frame {pairs[-1][1]} needs more")
    jobs = []
    for tm1, t in pairs:
        ego = None if poses is None else ego_motion(poses, tm1, t)
        jobs.append(make_job(seq, tm1, t, boxes, ego, config, str(root.velodyne_path(seq, tm1)),
                             str(out / seq / f"{tm1:06d}.npz")))
    return SequencePlan(seq=seq, num_frames=n, ego_known=poses is not None, jobs=jobs, skipped=skipped)


def _sequence_entry(plan: SequencePlan, records: Mapping[str, Record]) -> dict[str, Any]:
    counts = dict.fromkeys(COUNT_KEYS, 0)
    for job in plan.jobs:
        record = records.get(unit_key(job))
        for k in COUNT_KEYS:
            counts[k] += record[k] if record is not None else 0
    return {"ego_known": plan.ego_known, "frames": plan.num_frames, "pairs": len(plan.jobs),
            "skipped": plan.skipped, "counts": counts}


def _summary(plans: Sequence[SequencePlan], records: Mapping[str, Record]) -> dict[str, Any]:
    """The flow fields of the manifest: counts over every finished pair, ego motion, skipped pairs."""
    seqs = {p.seq: _sequence_entry(p, records) for p in plans}
    skipped = [{"seq": s, **p} for s in sorted(seqs) for p in seqs[s]["skipped"]]
    totals = {k: sum(seqs[s]["counts"][k] for s in seqs) for k in COUNT_KEYS}
    totals["pairs"] = sum(seqs[s]["pairs"] for s in seqs)
    totals["skipped_pairs"] = len(skipped)
    return {"counts": totals, "ego_known": {s: seqs[s]["ego_known"] for s in sorted(seqs)},
            "skipped_pairs": skipped, "sequences": seqs}


def unit_key(job: PairJob) -> str:
    """The job layer's key of a pair: ``SSSS/FFFFFF`` (frame t-1)."""
    return f"{job.seq}/{job.frame_tm1:06d}"


def _recount(unit: Unit) -> Record:
    return _counts_from_file(Path(unit.payload.out_path))


def flow_job(root: TrackingRoot, out: str | Path, config: FlowConfig,
             sequences: Sequence[str] | None = None) -> Job:
    """The job of labelling ``sequences`` (default: every sequence of ``root``) into ``out``.

    When no sequence has a pair of scans, :class:`DftInputError` is raised (before anything is written).
    """
    out = Path(out)
    chosen = root.sequences() if sequences is None else sequences
    plans = [plan_sequence(root, seq, out, config) for seq in sorted(set(chosen))]
    if not any(plan.jobs for plan in plans):
        skipped = sum(len(plan.skipped) for plan in plans)
        names = ", ".join(plan.seq for plan in plans) or "none"
        raise DftInputError(root.base / "velodyne", f"no frame pair with both scans in sequences {names}: "
                            f"nothing to label ({skipped} pair(s) skipped)")
    units = [Unit(unit_key(j), (f"{j.seq}/{j.frame_tm1:06d}.npz",), j) for p in plans for j in p.jobs]
    return Job(
        command="flow", method=config.method, options=config.options(),
        inputs={"root": str(root.path.resolve()), "subset": root.subset, "sequences": [p.seq for p in plans]},
        out=out, units=units, fn=label_pair, summarise=lambda records: _summary(plans, records),
        recount=_recount, unit_seconds=PAIR_SECONDS, threads=True, version=MANIFEST_VERSION,
    )


def run_flow(
    root: TrackingRoot,
    out: str | Path,
    config: FlowConfig,
    *,
    sequences: Sequence[str] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Label every pair of ``sequences`` (default: all of ``root``) into ``out``; returns the manifest
    written to OUT/manifest.json.

    ``workers`` > 1 labels pairs on that many threads (the kernels, numpy and the file I/O release the
    GIL, so threads need no start-up and nothing is pickled); ``scheduler`` (``tcp://HOST:PORT``)
    submits the pairs to a Dask cluster instead (the root and ``out`` must then be on storage the workers
    share). The rerun rule, ``overwrite`` and ``progress(done, total)`` are :func:`dft_data.jobs.run_job`'s.
    """
    job = flow_job(root, out, config, sequences)
    return run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress).manifest
