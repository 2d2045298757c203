"""Writing a simulated world as a KITTI tracking root, one unit of :mod:`dft_data.jobs` per sequence.

Layout: ``training/{velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt, oxts/SSSS.txt,
sim_flow/SSSS/FFFFFF.npz}``, ``evaluate_tracking.seqmap.training`` and ``manifest.json``. Every file is
written atomically. A unit builds its world in the process that runs it (this one, a spawned worker or a
Dask worker: the payload is a small :class:`SequenceJob`), so the files are the same bytes whatever runs
them. The rerun rule is the job layer's (same options resume, others need ``overwrite``); within an
unfinished sequence the finished frames are not rendered again: their label rows wait in
``.synth_partial/SSSS/FFFFFF.npz`` until the sequence's label file is written.
"""

from __future__ import annotations

import shutil
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dft_data import synth_defaults as D
from dft_data.atomic import write_npz
from dft_data.errors import DftInputError
from dft_data.jobs import Job, Progress, Record, Unit, read_manifest, run_job
from dft_data.jobs.manifest import identity
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import LABEL_COLUMNS, read_tracking_labels, write_tracking_labels
from dft_data.kitti.oxts import read_oxts, world_from_imu_to_oxts, write_oxts
from dft_data.kitti.splits import write_seqmap
from dft_data.kitti.velodyne import write_velodyne
from dft_data.synth.config import ORIGIN_LAT_LON_ALT, SynthConfig
from dft_data.synth.labels import frame_labels
from dft_data.synth.lidar import Scanner
from dft_data.synth.replay import build_replay_world, replay_sources
from dft_data.synth.truth import lidar_t_from_lidar_tm1, true_flow
from dft_data.synth.world import SequenceWorld, build_world

MANIFEST_VERSION = 2
PARTIAL_DIR = ".synth_partial"
SEQMAP = "evaluate_tracking.seqmap.training"
#: Expected seconds to render, label and write one frame at the HDL-64E azimuth step (the pool threshold
#: of :func:`dft_data.jobs.pool_size`; finer steps cost proportionally more rays).
FRAME_SECONDS = 0.15


@dataclass(frozen=True)
class SequenceJob:
    """What a worker needs to make one sequence: how to build its world and where to write it."""

    root: str
    seq: int
    config: SynthConfig
    seed: int
    n_frames: int
    replay: dict[str, Any] | None = None  # replay.build_replay_world keyword arguments


def _world(job: SequenceJob) -> SequenceWorld:
    if job.replay is not None:
        return build_replay_world(config=job.config, seed=job.seed, seq=job.seq, **job.replay)
    return build_world(job.config, job.seed, job.seq)


def _paths(root: Path, name: str, t: int) -> tuple[Path, Path, Path]:
    return (
        root / "training" / "velodyne" / name / f"{t:06d}.bin",
        root / "training" / "sim_flow" / name / f"{t:06d}.npz",
        root / PARTIAL_DIR / name / f"{t:06d}.npz",
    )


def sequence_outputs(job: SequenceJob) -> tuple[str, ...]:
    """The files of one sequence, relative to the root (the unit's outputs)."""
    name = f"{job.seq:04d}"
    scans = [f"training/velodyne/{name}/{t:06d}.bin" for t in range(job.n_frames)]
    flows = [f"training/sim_flow/{name}/{t:06d}.npz" for t in range(job.n_frames - 1)]
    tables = [f"training/{part}/{name}.txt" for part in ("calib", "oxts", "label_02")]
    return (*scans, *flows, *tables)


def _save_rows(path: Path, rows: pd.DataFrame) -> None:
    write_npz(
        path,
        **{c: (rows[c].to_numpy().astype(str) if c == "type" else rows[c].to_numpy()) for c in LABEL_COLUMNS},
    )


def _load_rows(path: Path) -> pd.DataFrame:
    with np.load(path, allow_pickle=False) as z:
        return pd.DataFrame({c: (z[c].astype(object) if c == "type" else z[c]) for c in LABEL_COLUMNS})


def write_sequence(job: SequenceJob) -> Record:
    """Make one sequence (frames an interrupted run finished are kept) and return its counts
    (:func:`written_counts`)."""
    root = Path(job.root)
    name = f"{job.seq:04d}"
    train = root / "training"
    world = _world(job)
    write_calib(train / "calib" / f"{name}.txt", world.calib, style="tracking")
    if world.ego_known:
        world_from_imu = world.world_from_lidar @ world.calib.lidar_SE3_imu.as_matrix()
        write_oxts(
            train / "oxts" / f"{name}.txt",
            world_from_imu_to_oxts(world_from_imu, *ORIGIN_LAT_LON_ALT, dt=job.config.dt),
        )
    scanner: Scanner | None = None
    frames: list[pd.DataFrame] = []
    last = world.n_frames - 1
    for t in range(world.n_frames):
        bin_path, flow_path, rows_path = _paths(root, name, t)
        if bin_path.exists() and rows_path.exists() and (t == last or flow_path.exists()):
            frames.append(_load_rows(rows_path))
            continue
        scanner = scanner or Scanner(world, job.config)
        scan = scanner.render(t, np.random.default_rng([job.seed, job.seq, t]))
        if world.fixed_labels is not None:
            rows = world.fixed_labels[world.fixed_labels["frame"] == t]
        else:
            rows = frame_labels(world, t, scan.hits, scan.expected, job.config)
        write_velodyne(bin_path, scan.points)
        if t < last:
            flow, valid = true_flow(world, t, scan.points, scan.track_id)
            write_npz(
                flow_path,
                flow=flow,
                valid=valid,
                track_id=scan.track_id,
                frame_to=np.int64(t + 1),
                method=np.str_("sim"),
                ego_known=np.bool_(world.ego_known),
                lidar_t_SE3_lidar_tm1=lidar_t_from_lidar_tm1(world, t, t + 1),
            )
        _save_rows(rows_path, rows)
        frames.append(rows)
    labels = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=LABEL_COLUMNS)
    write_tracking_labels(train / "label_02" / f"{name}.txt", labels)
    shutil.rmtree(root / PARTIAL_DIR / name, ignore_errors=True)
    return written_counts(root, name)


def written_counts(root: Path, name: str) -> Record:
    """Frames, points and label rows per class of a written sequence (its record in the manifest)."""
    train = root / "training"
    bins = sorted((train / "velodyne" / name).glob("*.bin"))
    labels = read_tracking_labels(train / "label_02" / f"{name}.txt")
    classes = labels["type"].value_counts()
    return {
        "frames": len(bins),
        "points": int(sum(p.stat().st_size for p in bins) // 16),
        "label_rows": {str(k): int(v) for k, v in sorted(classes.items())},
        "tracks": int(labels.loc[labels["track_id"] >= 0, "track_id"].nunique()),
    }


def _recount(unit: Unit) -> Record:
    job: SequenceJob = unit.payload
    return written_counts(Path(job.root), f"{job.seq:04d}")


def _summary(records: Mapping[str, Record]) -> dict[str, Any]:
    """The manifest's counts over the finished sequences."""
    rows: Counter[str] = Counter()
    for r in records.values():
        rows.update(r["label_rows"])
    return {
        "counts": {
            "sequences": len(records),
            "frames": sum(r["frames"] for r in records.values()),
            "points": sum(r["points"] for r in records.values()),
            "tracks": sum(r["tracks"] for r in records.values()),
            "label_rows": dict(sorted(rows.items())),
        }
    }


def synth_job(
    out: Path, jobs: Sequence[SequenceJob], method: str, options: dict[str, Any], inputs: dict[str, Any]
) -> Job:
    """The job layer's description of making ``jobs`` (one unit each, keyed by sequence name)."""
    units = [Unit(f"{j.seq:04d}", sequence_outputs(j), j) for j in jobs]
    coarser = (jobs[0].config.azimuth_step_deg if jobs else D.AZIMUTH_STEP_DEG) / D.AZIMUTH_STEP_DEG
    frames = max((j.n_frames for j in jobs), default=1)
    return Job(
        command="synth", method=method, options=options, inputs=inputs, out=out, units=units,
        fn=write_sequence, summarise=_summary, recount=_recount, files=(SEQMAP,),
        unit_seconds=FRAME_SECONDS * frames / coarser, version=MANIFEST_VERSION,
    )


def _sequence_dirs(out: Path) -> list[Path]:
    return [d for part in ("velodyne", "sim_flow") for d in sorted((out / "training" / part).glob("[0-9]*"))]


def run_synth_job(
    job: Job, *, workers: int, scheduler: str | None, overwrite: bool, progress: Progress | None
) -> Path:
    """Run the sequences, then write the seqmap of every sequence; returns the root."""
    if overwrite:  # rows of an unfinished sequence of the previous options must not be reused
        shutil.rmtree(job.out / PARTIAL_DIR, ignore_errors=True)
    result = run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)
    for parent in (job.out / PARTIAL_DIR, *_sequence_dirs(job.out)):  # emptied by the run or an overwrite
        if parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()
    write_seqmap(job.out / SEQMAP, {k: r["frames"] for k, r in sorted(result.records.items())})
    return job.out


def synthesize(
    out: str | Path,
    config: SynthConfig,
    seed: int = 0,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> Path:
    """Write a synthetic KITTI tracking root at ``out`` and return it. Byte-identical for the same config
    and seed whatever ``workers`` or ``scheduler`` (a Dask ``tcp://HOST:PORT``); the rerun rule,
    ``overwrite`` and ``progress(done, total)`` (sequences) are :func:`dft_data.jobs.run_job`'s."""
    job = _synthesize_job(Path(out), config, seed)
    return run_synth_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)


def _synthesize_job(out: Path, config: SynthConfig, seed: int) -> Job:
    jobs = [
        SequenceJob(str(out.resolve()), config.first_seq + i, config, int(seed), config.n_frames)
        for i in range(config.n_seqs)
    ]
    return synth_job(out, jobs, "synth", {**config.to_dict(), "seed": int(seed)}, {})


def finished_root(out: str | Path, config: SynthConfig, seed: int) -> bool:
    """Whether ``out`` holds a complete root of ``config`` and ``seed`` (its manifest says so), which
    :func:`synthesize` would leave as it is; another command's or other options' manifest is False."""
    job = _synthesize_job(Path(out), config, seed)
    old = read_manifest(job.out)
    if old is None or old.get("command") != "synth" or old.get("complete") is not True:
        return False
    return identity(job) == {k: old.get(k) for k in identity(job)} and set(old.get("units", {})) == {
        u.key for u in job.units}


def replay_labels(
    out: str | Path,
    label_dir: str | Path,
    config: SynthConfig,
    seed: int = 0,
    max_seqs: int | None = None,
    max_frames: int | None = None,
    *,
    sequences: Sequence[str] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> Path:
    """Render a KITTI tracking root at ``out`` for the real label files in ``label_dir`` (only
    ``sequences`` when given, else the first ``max_seqs``), at most ``max_frames`` frames each; returns
    ``out``. Running and rerunning as :func:`synthesize`."""
    out = Path(out)
    jobs = []
    for name, label, calib, oxts in replay_sources(Path(label_dir), max_seqs, sequences):
        # read every input here, so that bad files are reported before any worker starts
        labels = read_tracking_labels(label)
        n = int(labels["frame"].max()) + 1 if len(labels) else 1
        n = min(n, max_frames) if max_frames is not None else n
        read_calib(calib)
        if oxts is not None and len(read_oxts(oxts)) < n:
            raise DftInputError(oxts, f"has fewer oxts rows than the {n} frames of {label}")
        replay = {
            "label_path": str(label),
            "calib_path": str(calib),
            "oxts_path": None if oxts is None else str(oxts),
            "max_frames": max_frames,
        }
        jobs.append(SequenceJob(str(out.resolve()), int(name), config, int(seed), n, replay))
    options = {**config.to_dict(), "seed": int(seed), "max_frames": max_frames}
    inputs = {"labels": str(Path(label_dir).resolve()),
              "sequences": [str(Path(j.replay["label_path"]).resolve()) for j in jobs if j.replay]}
    job = synth_job(out, jobs, "replay", options, inputs)
    return run_synth_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)
