"""`dft flow`: label every frame pair of a tracking root, one independent job per pair.

A job reads the scan of frame t-1, computes its labels (:func:`dft_data.flow.labels.compute_flow`) and
writes ``OUT/SSSS/FFFFFF.npz`` atomically; jobs run in this process, a process pool or a Dask cluster and
give byte-identical files whatever runs them. ``OUT/manifest.json`` records options, inputs, counts, the
ego-motion availability per sequence and the skipped pairs; it is written before the first job (so an
interrupted run resumes) and again at the end. A pair whose npz exists is skipped when the manifest's
options match.
"""

from __future__ import annotations

import json
import multiprocessing
import zipfile
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dft_data.atomic import write_json, write_npz
from dft_data.errors import DftInputError
from dft_data.flow.labels import DEFAULT_BOX_MARGIN, METHODS, FlowLabels, Method, compute_flow
from dft_data.flow.tracklets import DEFAULT_CLASSES, SequenceBoxes, resolve_classes, sequence_boxes
from dft_data.geometry import SE3
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import read_velodyne

MANIFEST_VERSION = 1
MANIFEST_NAME = "manifest.json"
COUNT_KEYS = ("points", "valid", "object_points", "object_valid")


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
class PairJob:
    """Everything one pair needs; plain arrays so it travels to a process pool or a Dask worker.

    boxes_*: (M, 7) lidar boxes of frames t-1 / t; exclude_tm1: (L, 7) boxes of unlabelled classes;
    lidar_t_SE3_lidar_tm1: (4, 4) or None when ego motion is unknown.
    """

    seq: str
    frame_tm1: int
    frame_t: int
    scan_path: str
    out_path: str
    boxes_tm1: NDArray[np.float64]
    track_ids_tm1: NDArray[np.int64]
    boxes_t: NDArray[np.float64]
    track_ids_t: NDArray[np.int64]
    exclude_tm1: NDArray[np.float64]
    lidar_t_SE3_lidar_tm1: NDArray[np.float64] | None
    method: Method
    box_margin: float
    ground_clearance: float = 0.0


@dataclass(frozen=True)
class SequencePlan:
    seq: str
    num_frames: int
    ego_known: bool
    jobs: list[PairJob] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)


def pair_counts(labels: FlowLabels) -> dict[str, int]:
    """Counts of one pair's labels (the manifest's ``counts``)."""
    obj = labels.track_id >= 0
    return {"points": int(labels.valid.shape[0]), "valid": int(labels.valid.sum()),
            "object_points": int(obj.sum()), "object_valid": int((obj & labels.valid).sum())}


def flow_npz_arrays(labels: FlowLabels, frame_t: int, method: str, ego: NDArray[np.float64] | None) -> dict:
    """The arrays of a flow npz in SPEC's format (identity ego transform when unknown)."""
    return {
        "flow": labels.flow.astype(np.float32),
        "valid": labels.valid.astype(bool),
        "track_id": labels.track_id.astype(np.int32),
        "frame_to": np.int64(frame_t),
        "method": np.str_(method),
        "lidar_t_SE3_lidar_tm1": np.eye(4) if ego is None else np.asarray(ego, dtype=np.float64),
    }


def job_labels(job: PairJob, points_tm1: NDArray[np.floating]) -> FlowLabels:
    """The labels of a job's pair for the points (N, >=3) of frame t-1."""
    ego = None if job.lidar_t_SE3_lidar_tm1 is None else SE3.from_matrix(job.lidar_t_SE3_lidar_tm1)
    return compute_flow(points_tm1, job.boxes_tm1, job.track_ids_tm1, job.boxes_t, job.track_ids_t, ego,
                        method=job.method, box_margin=job.box_margin, exclude_boxes_tm1=job.exclude_tm1,
                        ground_clearance=job.ground_clearance)


def label_pair(job: PairJob) -> dict[str, int]:
    """Run one job: read the scan of t-1, label it, write the npz atomically; returns its counts."""
    labels = job_labels(job, read_velodyne(job.scan_path))
    write_npz(job.out_path, **flow_npz_arrays(labels, job.frame_t, job.method, job.lidar_t_SE3_lidar_tm1))
    return pair_counts(labels)


PairResult = tuple[dict[str, int] | None, tuple[str, str, int | None] | None]


def label_pair_or_error(job: PairJob) -> PairResult:
    """:func:`label_pair` for runners in other processes: ``(counts, None)``, or ``(None, (path, message,
    line))`` for bad input, re-raised as :class:`DftInputError` by :func:`run_flow` (the exception itself
    does not survive pickling: its constructor takes the path and message apart)."""
    try:
        return label_pair(job), None
    except DftInputError as e:
        return None, (str(e.path), e.message, e.line)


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
    have = set(root.scan_frames(seq))
    pairs: list[tuple[int, int]] = []
    skipped: list[dict[str, Any]] = []
    for tm1 in range(0, n - stride):
        t = tm1 + stride
        missing = [f for f in (tm1, t) if f not in have]
        if missing:
            reason = "missing scan " + ", ".join(f"{f:06d}" for f in missing)
            skipped.append({"frame": tm1, "frame_to": t, "reason": reason})
        else:
            pairs.append((tm1, t))
    return n, pairs, skipped


def make_job(
    seq: str,
    tm1: int,
    t: int,
    boxes: SequenceBoxes,
    ego: NDArray[np.float64] | None,
    config: FlowConfig,
    scan_path: str = "",
    out_path: str = "",
) -> PairJob:
    """The job of pair (tm1, t) from the sequence's boxes and the ego motion (4, 4) or None."""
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
        ego = None if poses is None else ego_motion(poses, tm1, t).as_matrix()
        jobs.append(make_job(seq, tm1, t, boxes, ego, config, str(root.velodyne_path(seq, tm1)),
                             str(out / seq / f"{tm1:06d}.npz")))
    return SequencePlan(seq=seq, num_frames=n, ego_known=poses is not None, jobs=jobs, skipped=skipped)


def read_manifest(out: Path) -> dict[str, Any] | None:
    """OUT/manifest.json, or None when absent; unreadable JSON is a DftInputError."""
    path = out / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DftInputError(path, f"not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise DftInputError(path, "manifest is not a JSON object")
    return data


def _manifest(root: TrackingRoot, config: FlowConfig, seqs: dict[str, dict], complete: bool) -> dict:
    skipped = [{"seq": s, **p} for s in sorted(seqs) for p in seqs[s]["skipped"]]
    totals = {k: sum(seqs[s]["counts"][k] for s in seqs) for k in COUNT_KEYS}
    totals["pairs"] = sum(seqs[s]["pairs"] for s in seqs)
    totals["skipped_pairs"] = len(skipped)
    return {
        "version": MANIFEST_VERSION,
        "method": config.method,
        "options": config.options(),
        "inputs": {"root": str(root.path.resolve()), "subset": root.subset, "sequences": sorted(seqs)},
        "complete": complete,
        "counts": totals,
        "ego_known": {s: seqs[s]["ego_known"] for s in sorted(seqs)},
        "skipped_pairs": skipped,
        "sequences": {s: seqs[s] for s in sorted(seqs)},
    }


Runner = Callable[[Sequence[PairJob]], Iterator[tuple[int, PairResult]]]


def run_serial(jobs: Sequence[PairJob]) -> Iterator[tuple[int, PairResult]]:
    for i, job in enumerate(jobs):
        yield i, label_pair_or_error(job)


def process_pool_runner(workers: int) -> Runner:
    """Jobs on a pool of ``workers`` processes. Forkserver start (safe beside the progress thread) with this
    module preloaded, so each worker forks ready instead of importing numpy, pandas and numba again."""

    def run(jobs: Sequence[PairJob]) -> Iterator[tuple[int, PairResult]]:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        try:
            futures = {pool.submit(label_pair_or_error, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        finally:  # on an error (or Ctrl-C) do not label the pairs still queued
            pool.shutdown(wait=True, cancel_futures=True)

    return run


def run_flow(
    root: TrackingRoot | str | Path,
    out: str | Path,
    sequences: Sequence[str],
    config: FlowConfig,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Label every pair of ``sequences`` into ``out``; returns the manifest written to OUT/manifest.json.

    When no sequence has a pair of scans, :class:`DftInputError` is raised before anything is written.
    ``workers`` > 1 uses a process pool; ``scheduler`` (``tcp://HOST:PORT``) submits the jobs to a Dask
    cluster instead (``out`` and the root must then be on storage the workers share).
    """
    root = root if isinstance(root, TrackingRoot) else TrackingRoot(root)
    out = Path(out)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    old = read_manifest(out)
    resume = old is not None and old.get("version") == MANIFEST_VERSION
    resume = resume and old is not None and old.get("options") == config.options()

    plans = [plan_sequence(root, seq, out, config) for seq in sorted(set(sequences))]
    if not any(plan.jobs for plan in plans):
        skipped = sum(len(plan.skipped) for plan in plans)
        names = ", ".join(plan.seq for plan in plans) or "none"
        raise DftInputError(root.base / "velodyne", f"no frame pair with both scans in sequences {names}: "
                            f"nothing to label ({skipped} pair(s) skipped)")
    seqs: dict[str, dict] = {}
    if resume and old is not None and old.get("complete") is True and isinstance(old.get("sequences"), dict):
        seqs = dict(old["sequences"])
    for plan in plans:
        seqs[plan.seq] = {"ego_known": plan.ego_known, "frames": plan.num_frames, "pairs": len(plan.jobs),
                          "skipped": plan.skipped, "counts": dict.fromkeys(COUNT_KEYS, 0)}
    write_json(out / MANIFEST_NAME, _manifest(root, config, seqs, complete=False))

    jobs = [job for plan in plans for job in plan.jobs]
    counts: dict[int, dict[str, int]] = {}
    pending: list[int] = []
    for i, job in enumerate(jobs):
        if resume and Path(job.out_path).is_file():
            counts[i] = _counts_from_file(Path(job.out_path))
        else:
            pending.append(i)

    if scheduler is not None:
        from dft_data.flow.dask_runner import dask_runner

        runner: Runner = dask_runner(scheduler, label_pair_or_error)
    elif workers > 1 and len(pending) > 1:
        runner = process_pool_runner(min(workers, len(pending)))
    else:
        runner = run_serial
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task(f"flow ({len(jobs) - len(pending)} done before)", total=len(pending))
        for k, (result, error) in runner([jobs[i] for i in pending]):
            if error is not None:
                raise DftInputError(*error)
            counts[pending[k]] = result
            bar.advance(task)

    for i, job in enumerate(jobs):
        for key in COUNT_KEYS:
            seqs[job.seq]["counts"][key] += counts[i][key]
    manifest = _manifest(root, config, seqs, complete=True)
    write_json(out / MANIFEST_NAME, manifest)
    return manifest
