"""Writing a simulated world as a KITTI tracking root.

Layout: ``training/{velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt, oxts/SSSS.txt,
sim_flow/SSSS/FFFFFF.npz}``, ``evaluate_tracking.seqmap.training`` and ``manifest.json``. Every file is
written atomically. A rerun skips finished frames: while a sequence is in progress its per-frame label
rows wait in ``.synth_partial/SSSS/FFFFFF.npz``; a frame whose scan, flow truth and rows exist is not
rendered again, and a sequence whose label file exists is skipped whole.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dft_data.atomic import write_json, write_npz
from dft_data.errors import DftInputError
from dft_data.kitti.calib import write_calib
from dft_data.kitti.labels import LABEL_COLUMNS, read_tracking_labels, write_tracking_labels
from dft_data.kitti.oxts import world_SE3_imu_to_oxts, write_oxts
from dft_data.kitti.splits import write_seqmap
from dft_data.kitti.velodyne import write_velodyne
from dft_data.synth.config import ORIGIN_LAT_LON_ALT, SynthConfig
from dft_data.synth.labels import frame_labels
from dft_data.synth.lidar import Scanner
from dft_data.synth.truth import lidar_t_SE3_lidar_tm1, true_flow
from dft_data.synth.world import SequenceWorld, build_world

MANIFEST_VERSION = 1
PARTIAL_DIR = ".synth_partial"
ProgressFn = Callable[[int], None]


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
        from dft_data.synth.replay import build_replay_world

        return build_replay_world(config=job.config, seed=job.seed, seq=job.seq, **job.replay)
    return build_world(job.config, job.seed, job.seq)


def _paths(root: Path, name: str, t: int) -> tuple[Path, Path, Path]:
    return (
        root / "training" / "velodyne" / name / f"{t:06d}.bin",
        root / "training" / "sim_flow" / name / f"{t:06d}.npz",
        root / PARTIAL_DIR / name / f"{t:06d}.npz",
    )


def _save_rows(path: Path, rows: pd.DataFrame) -> None:
    write_npz(
        path,
        **{c: (rows[c].to_numpy().astype(str) if c == "type" else rows[c].to_numpy()) for c in LABEL_COLUMNS},
    )


def _load_rows(path: Path) -> pd.DataFrame:
    with np.load(path, allow_pickle=False) as z:
        return pd.DataFrame({c: (z[c].astype(object) if c == "type" else z[c]) for c in LABEL_COLUMNS})


def write_sequence(job: SequenceJob, progress: ProgressFn | None = None) -> str:
    """Make one sequence (skipping finished frames) and return its name."""
    root = Path(job.root)
    name = f"{job.seq:04d}"
    train = root / "training"
    label_path = train / "label_02" / f"{name}.txt"
    if label_path.exists():
        if progress:
            progress(job.n_frames)
        return name
    world = _world(job)
    write_calib(train / "calib" / f"{name}.txt", world.calib, style="tracking")
    if world.ego_known:
        world_SE3_imu = world.world_SE3_lidar @ world.calib.lidar_SE3_imu.as_matrix()
        write_oxts(
            train / "oxts" / f"{name}.txt",
            world_SE3_imu_to_oxts(world_SE3_imu, *ORIGIN_LAT_LON_ALT, dt=job.config.dt),
        )
    scanner: Scanner | None = None
    frames: list[pd.DataFrame] = []
    last = world.n_frames - 1
    for t in range(world.n_frames):
        bin_path, flow_path, rows_path = _paths(root, name, t)
        if bin_path.exists() and rows_path.exists() and (t == last or flow_path.exists()):
            frames.append(_load_rows(rows_path))
        else:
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
                    lidar_t_SE3_lidar_tm1=lidar_t_SE3_lidar_tm1(world, t, t + 1),
                )
            _save_rows(rows_path, rows)
            frames.append(rows)
        if progress:
            progress(1)
    labels = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=LABEL_COLUMNS)
    write_tracking_labels(label_path, labels)
    shutil.rmtree(root / PARTIAL_DIR / name, ignore_errors=True)
    return name


def _run_job(job: SequenceJob, queue: Any) -> str:
    return write_sequence(job, (lambda n: queue.put(n)) if queue is not None else None)


def sequence_counts(root: Path, name: str) -> dict[str, Any]:
    """Frames, points and label rows per class of a written sequence (for the manifest)."""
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


def _claim(root: Path, manifest: dict[str, Any]) -> None:
    """Refuse a folder holding a root (finished or in progress) made with other options or seed, so a
    rerun never mixes two worlds; then note this run's options in the work folder."""
    wanted = json.loads(json.dumps(manifest, sort_keys=True))
    for path in (root / "manifest.json", root / PARTIAL_DIR / "manifest.json"):
        if path.exists():
            try:
                found = json.loads(path.read_text())
            except json.JSONDecodeError as e:
                raise DftInputError(path, f"unreadable manifest: {e.msg}", e.lineno) from None
            if {k: found.get(k) for k in wanted} != wanted:
                raise DftInputError(
                    path, "this folder holds a root made with other options or seed; write to a new folder"
                )
    write_json(root / PARTIAL_DIR / "manifest.json", wanted)


def run_jobs(
    root: Path, jobs: list[SequenceJob], workers: int, show_progress: bool, manifest: dict[str, Any]
) -> Path:
    """Make the sequences (one worker process per sequence when ``workers > 1``), then the seqmap and
    the manifest (``manifest`` gains the per-sequence counts)."""
    _claim(root, manifest)
    total = sum(job.n_frames for job in jobs)
    with Progress(
        TextColumn("synth"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not show_progress,
        transient=True,
    ) as bar:
        task = bar.add_task("frames", total=total)
        if workers <= 1 or len(jobs) <= 1:
            names = [write_sequence(job, lambda n: bar.advance(task, n)) for job in jobs]
        else:
            ctx = get_context("spawn")
            with (
                ctx.Manager() as manager,
                ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx) as pool,
            ):
                queue = manager.Queue()
                futures = [pool.submit(_run_job, job, queue) for job in jobs]
                pending = set(futures)
                while pending:
                    _, pending = wait(pending, timeout=0.1)
                    while not queue.empty():
                        bar.advance(task, queue.get())
                names = [f.result() for f in futures]
    partial = root / PARTIAL_DIR
    (partial / "manifest.json").unlink()
    if not any(partial.iterdir()):
        partial.rmdir()
    counts = {name: sequence_counts(root, name) for name in names}
    write_seqmap(root / "evaluate_tracking.seqmap.training", {n: c["frames"] for n, c in counts.items()})
    write_json(root / "manifest.json", {**manifest, "version": MANIFEST_VERSION, "sequences": counts})
    return root


def synthesize(
    out: Path, config: SynthConfig, seed: int, workers: int = 1, show_progress: bool = False
) -> Path:
    """Write a synthetic KITTI tracking root at ``out`` and return it. Byte-identical for the same config
    and seed whatever ``workers``."""
    out = Path(out)
    jobs = [
        SequenceJob(str(out), config.first_seq + i, config, int(seed), config.n_frames)
        for i in range(config.n_seqs)
    ]
    manifest = {"method": "synth", "seed": int(seed), "options": config.to_dict(), "inputs": None}
    return run_jobs(out, jobs, workers, show_progress, manifest)
