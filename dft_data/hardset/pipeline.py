"""A hard set on disk: read a KITTI tracking root, perturb every target of every frame, write a complete root.

Output ``OUT/training/{velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt, oxts/SSSS.txt}`` plus
``OUT/perturbations.csv`` and ``OUT/manifest.json``. Perturbations are drawn from
``numpy.random.default_rng([seed, int(seq), frame])`` in the parent process (cheap: labels only), so
the files are byte-identical for any number of scan workers. Every file is written atomically; a rerun
into the same OUT with the same options and inputs skips the scans already written.
"""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dft_data.atomic import write_bytes, write_json, write_text
from dft_data.errors import DftInputError
from dft_data.hardset.config import HardsetConfig
from dft_data.hardset.labels import rewrite_labels
from dft_data.hardset.perturb import move_points, perturb_frame
from dft_data.kitti.labels import labels_to_lidar_boxes, write_tracking_labels
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import normalise_sequence
from dft_data.kitti.velodyne import POINT_BYTES, read_velodyne, write_velodyne

MANIFEST_VERSION = 1
CSV_COLUMNS = ("seq", "frame", "track_id", "dx_m", "dy_m", "dyaw_deg")
_COUNT_KEYS = ("frames", "targets", "redraws", "halvings", "reduced", "unmoved", "left_image")


@dataclass(frozen=True)
class ScanJob:
    """One scan to rewrite: boxes_old / boxes_new (M, 7) are every labelled box of the frame (lidar)."""

    seq: str
    frame: int
    src: Path
    dst: Path
    boxes_old: NDArray[np.float64]
    boxes_new: NDArray[np.float64]
    margin: float


@dataclass(frozen=True)
class SequencePlan:
    """The label side of one sequence: rewritten labels, CSV rows, counts and the scans to rewrite."""

    seq: str
    labels: pd.DataFrame
    perturbations: pd.DataFrame
    counts: dict[str, int]
    jobs: list[ScanJob]


def plan_sequence(
    root: TrackingRoot, seq: str, config: HardsetConfig, seed: int, out_base: Path
) -> SequencePlan:
    """Perturb the targets of every labelled frame of ``seq`` and plan its scans (no scan is read)."""
    labels = root.labels(seq)
    calib = root.calib(seq)
    box_rows = np.flatnonzero(labels["type"].to_numpy() != "DontCare")
    boxed = labels.iloc[box_rows]
    boxes = labels_to_lidar_boxes(boxed, calib)
    targets = np.array([config.is_target(t) for t in boxed["type"]], dtype=bool)
    frames = boxed["frame"].to_numpy()
    new_boxes = boxes.copy()
    pert = np.zeros((len(boxes), 3))
    counts = dict.fromkeys(_COUNT_KEYS, 0)
    order = np.argsort(frames, kind="stable")
    uniq, starts = np.unique(frames[order], return_index=True)
    frame_rows: dict[int, NDArray[np.int64]] = {}
    for f, sel in zip(uniq.tolist(), np.split(order, starts[1:]), strict=True):
        sel = np.sort(sel)
        frame_rows[f] = sel
        rng = np.random.default_rng([seed, int(seq), f])
        fp = perturb_frame(boxes[sel], targets[sel], rng, config)
        new_boxes[sel] = fp.boxes
        pert[sel] = fp.perturbations
        counts["redraws"] += fp.redraws
        counts["halvings"] += fp.halvings
        counts["reduced"] += int(fp.reduced.sum())
        counts["unmoved"] += int(fp.unmoved.sum())
    counts["frames"] = len(uniq)
    counts["targets"] = int(targets.sum())
    moved = np.flatnonzero(np.any(new_boxes != boxes, axis=1))
    new_labels, counts["left_image"] = rewrite_labels(
        labels, calib, box_rows[moved], boxes[moved], new_boxes[moved]
    )
    t_rows = np.flatnonzero(targets)
    t_rows = t_rows[np.lexsort((t_rows, frames[t_rows]))]
    table = pd.DataFrame(
        {
            "seq": seq,
            "frame": frames[t_rows],
            "track_id": boxed["track_id"].to_numpy()[t_rows],
            "dx_m": pert[t_rows, 0],
            "dy_m": pert[t_rows, 1],
            "dyaw_deg": np.degrees(pert[t_rows, 2]),
        },
        columns=list(CSV_COLUMNS),
    )
    jobs = []
    empty = np.zeros((0, 7))
    src_dir, dst_dir = str(root.velodyne_dir(seq)), str(out_base / "velodyne" / seq)
    for f in root.scan_frames(seq):
        sel = frame_rows.get(f)
        jobs.append(
            ScanJob(
                seq, f, Path(f"{src_dir}/{f:06d}.bin"), Path(f"{dst_dir}/{f:06d}.bin"),
                boxes[sel] if sel is not None else empty, new_boxes[sel] if sel is not None else empty,
                config.box_margin,
            )
        )
    return SequencePlan(seq, new_labels, table, counts, jobs)


def rewrite_scan(job: ScanJob) -> None:
    """Read one scan, move its objects' points with their boxes and write it atomically."""
    moved = move_points(read_velodyne(job.src), job.boxes_old, job.boxes_new, job.margin)
    write_velodyne(job.dst, moved.points)


def rewrite_scan_in_worker(job: ScanJob) -> tuple[str, str, int | None] | None:
    """:func:`rewrite_scan` in a pool worker: bad input comes back as ``(path, message, line)``, since the
    exception itself does not survive pickling; None on success."""
    try:
        rewrite_scan(job)
    except DftInputError as e:
        return str(e.path), e.message, e.line
    return None


def format_perturbations(tables: Iterable[pd.DataFrame]) -> str:
    """``perturbations.csv`` text: header, then one row per target and frame (9 decimals)."""
    lines = [",".join(CSV_COLUMNS)]
    for t in tables:
        for seq, frame, tid, dx, dy, dyaw in t.itertuples(index=False):
            lines.append(f"{seq},{frame},{tid},{dx:.9f},{dy:.9f},{dyaw:.9f}")
    return "\n".join(lines) + "\n"


def read_perturbations(path: str | Path) -> pd.DataFrame:
    """``perturbations.csv`` as a DataFrame (seq str, frame / track_id int64, the rest float64)."""
    path = Path(path)
    try:
        df = pd.read_csv(path, dtype={"seq": str, "frame": np.int64, "track_id": np.int64})
    except (OSError, ValueError) as e:
        raise DftInputError(path, f"cannot read perturbations: {e}") from e
    if tuple(df.columns) != CSV_COLUMNS:
        raise DftInputError(path, f"expected columns {', '.join(CSV_COLUMNS)}", 1)
    return df


def _scan_points(path: Path) -> int:
    return path.stat().st_size // POINT_BYTES


def _check_resume(manifest_path: Path, head: dict[str, Any]) -> bool:
    """True when OUT holds (part of) this very hard set; an OUT made otherwise is an error."""
    if not manifest_path.is_file():
        return False
    try:
        old = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as e:
        raise DftInputError(manifest_path, f"existing manifest is unreadable: {e}") from e
    if not isinstance(old, dict) or any(old.get(k) != v for k, v in head.items()):
        raise DftInputError(
            manifest_path,
            "OUT holds a hard set made with other options or inputs; choose a new OUT or remove it",
        )
    return True


def _progress(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        disable=not enabled,
    )


def make_hardset(
    root: str | Path,
    out: str | Path,
    sequences: Iterable[str],
    config: HardsetConfig,
    seed: int,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Write the hard set of ``sequences`` of the tracking root ``root`` to ``out``; returns the manifest.

    A root with labels and calib but no scans gives a label-only hard set (labels, calib, oxts if any,
    perturbations.csv, manifest). ``workers`` processes rewrite the scans; the output does not depend on it.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    tr = TrackingRoot(root)
    out = Path(out)
    if out.resolve() == tr.path.resolve() or out.resolve() == tr.base.resolve():
        raise DftInputError(out, "OUT must differ from ROOT")
    seqs = sorted({normalise_sequence(s) for s in sequences})
    if not seqs:
        raise DftInputError(tr.path, "no sequences to perturb")
    base = out / "training"
    head = {
        "version": MANIFEST_VERSION,
        "method": config.dist,
        "options": {**config.as_dict(), "seed": int(seed)},
        "inputs": {"root": str(tr.path.resolve()), "sequences": seqs},
    }
    manifest_path = out / "manifest.json"
    resuming = _check_resume(manifest_path, head)

    plans: list[SequencePlan] = []
    with _progress(progress) as bar:
        task = bar.add_task("perturbing labels", total=len(seqs))
        for seq in seqs:
            plans.append(plan_sequence(tr, seq, config, seed, base))
            bar.advance(task)
        write_json(manifest_path, {**head, "complete": False})  # after parsing: bad input writes nothing
        for p in plans:
            write_tracking_labels(base / "label_02" / f"{p.seq}.txt", p.labels)
            write_bytes(base / "calib" / f"{p.seq}.txt", tr.calib_path(p.seq).read_bytes())
            if tr.has_oxts(p.seq):
                write_bytes(base / "oxts" / f"{p.seq}.txt", tr.oxts_path(p.seq).read_bytes())
        write_text(out / "perturbations.csv", format_perturbations(p.perturbations for p in plans))

        jobs = [j for p in plans for j in p.jobs]
        todo = [j for j in jobs if not (resuming and j.dst.is_file())]
        task = bar.add_task("moving points", total=len(jobs), completed=len(jobs) - len(todo))
        if workers == 1 or len(todo) <= 1:
            for j in todo:
                rewrite_scan(j)
                bar.advance(task)
        else:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload([__name__])  # workers fork with numpy / numba already imported
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                for fut in as_completed([pool.submit(rewrite_scan_in_worker, j) for j in todo]):
                    error = fut.result()
                    if error is not None:
                        pool.shutdown(cancel_futures=True)
                        raise DftInputError(*error)
                    bar.advance(task)

    manifest = {**head, "complete": True, "sequences": {}, "counts": {}}
    total: dict[str, int] = {}
    for p in plans:
        points_in = sum(_scan_points(j.src) for j in p.jobs)
        points_out = sum(_scan_points(j.dst) for j in p.jobs)
        entry: dict[str, Any] = {
            **p.counts,
            "scans": len(p.jobs),
            "label_only": not tr.has_scans(p.seq),
            "missing_scans": tr.missing_scans(p.seq),
            "has_oxts": tr.has_oxts(p.seq),
            "points_in": points_in,
            "points_out": points_out,
            "points_removed": points_in - points_out,
            "label_rows": len(p.labels),
        }
        manifest["sequences"][p.seq] = entry
        for k, v in entry.items():
            if isinstance(v, int) and not isinstance(v, bool):
                total[k] = total.get(k, 0) + v
    manifest["counts"] = total
    write_json(manifest_path, manifest)
    return manifest
