"""A hard set on disk: read a KITTI tracking root, perturb every target of every frame, write a complete root.

Output ``OUT/training/{velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt, oxts/SSSS.txt}`` plus
``OUT/perturbations.csv`` and ``OUT/manifest.json``. Perturbations are drawn from
``numpy.random.default_rng([seed, int(seq), frame])`` in the parent process (cheap: labels only), so
the files are byte-identical for any number of scan workers, local or on Dask. Each scan is one unit of
:mod:`dft_data.jobs` (labels, calib, oxts and the CSV are written by the parent before the scans); every
file is written atomically, and the job layer's rerun rule applies: the same options and inputs skip the
scans already written, others are refused unless ``overwrite``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.atomic import write_bytes, write_text
from dft_data.errors import DftInputError
from dft_data.hardset.config import HardsetConfig
from dft_data.hardset.labels import rewrite_labels
from dft_data.hardset.perturb import move_points, perturb_frame
from dft_data.jobs import Job, Progress, Record, Unit, run_job
from dft_data.kitti.labels import labels_to_lidar_boxes, write_tracking_labels
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import normalise_sequence
from dft_data.kitti.velodyne import POINT_BYTES, read_velodyne, write_velodyne

MANIFEST_VERSION = 1
CSV_COLUMNS = ("seq", "frame", "track_id", "dx_m", "dy_m", "dyaw_deg")
_COUNT_KEYS = ("frames", "targets", "redraws", "halvings", "reduced", "unmoved", "left_image")
#: Expected seconds of one scan (read, move the object points, write), for the pool threshold.
SCAN_SECONDS = 0.02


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


def rewrite_scan(job: ScanJob) -> Record:
    """Read one scan, move its objects' points with their boxes and write it atomically; returns the
    points read and written (``points_in``, ``points_out``)."""
    points = read_velodyne(job.src)
    moved = move_points(points, job.boxes_old, job.boxes_new, job.margin)
    write_velodyne(job.dst, moved.points)
    return {"points_in": len(points), "points_out": len(moved.points)}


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


def _recount(unit: Unit) -> Record:
    return {"points_in": _scan_points(unit.payload.src), "points_out": _scan_points(unit.payload.dst)}


def _summary(
    tr: TrackingRoot, plans: Sequence[SequencePlan], records: Mapping[str, Record]
) -> dict[str, Any]:
    """The manifest's ``sequences`` and ``counts`` (over every scan finished so far)."""
    sequences: dict[str, dict[str, Any]] = {}
    total: dict[str, int] = {}
    for p in plans:
        done = [records[_key(j)] for j in p.jobs if _key(j) in records]
        points_in = sum(r["points_in"] for r in done)
        points_out = sum(r["points_out"] for r in done)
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
        sequences[p.seq] = entry
        for k, v in entry.items():
            if isinstance(v, int) and not isinstance(v, bool):
                total[k] = total.get(k, 0) + v
    return {"sequences": sequences, "counts": total}


def _key(job: ScanJob) -> str:
    return f"{job.seq}/{job.frame:06d}"


def _write_labels(tr: TrackingRoot, out: Path, plans: Sequence[SequencePlan]) -> None:
    base = out / "training"
    for p in plans:
        write_tracking_labels(base / "label_02" / f"{p.seq}.txt", p.labels)
        write_bytes(base / "calib" / f"{p.seq}.txt", tr.calib_path(p.seq).read_bytes())
        if tr.has_oxts(p.seq):
            write_bytes(base / "oxts" / f"{p.seq}.txt", tr.oxts_path(p.seq).read_bytes())
    write_text(out / "perturbations.csv", format_perturbations(p.perturbations for p in plans))


def hardset_job(
    tr: TrackingRoot, out: str | Path, config: HardsetConfig, sequences: Iterable[str] | None = None,
    seed: int = 0,
) -> Job:
    """The job of the hard set of ``sequences`` (default: all of ``tr``): labels perturbed here (bad input
    raises before anything is written), one unit per scan."""
    out = Path(out)
    if out.resolve() == tr.path.resolve() or out.resolve() == tr.base.resolve():
        raise DftInputError(out, "OUT must differ from ROOT")
    seqs = sorted({normalise_sequence(s) for s in (tr.sequences() if sequences is None else sequences)})
    if not seqs:
        raise DftInputError(tr.path, "no sequences to perturb")
    base = out / "training"
    plans = [plan_sequence(tr, seq, config, seed, base) for seq in seqs]
    files = ["perturbations.csv"]
    for p in plans:
        files += [f"training/label_02/{p.seq}.txt", f"training/calib/{p.seq}.txt"]
        files += [f"training/oxts/{p.seq}.txt"] if tr.has_oxts(p.seq) else []
    jobs = [j for p in plans for j in p.jobs]
    units = [Unit(_key(j), (f"training/velodyne/{j.seq}/{j.frame:06d}.bin",), j) for j in jobs]
    return Job(
        command="hardset", method=config.dist, options={**config.as_dict(), "seed": int(seed)},
        inputs={"root": str(tr.path.resolve()), "sequences": seqs}, out=out, units=units, fn=rewrite_scan,
        summarise=lambda records: _summary(tr, plans, records), recount=_recount, files=tuple(files),
        prepare=lambda: _write_labels(tr, out, plans), unit_seconds=SCAN_SECONDS, version=MANIFEST_VERSION,
    )


def make_hardset(
    root: TrackingRoot,
    out: str | Path,
    config: HardsetConfig,
    *,
    sequences: Iterable[str] | None = None,
    seed: int = 0,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Write the hard set of ``sequences`` (default: all) of the tracking root ``root`` to ``out``;
    returns the manifest.

    A root with labels and calib but no scans gives a label-only hard set (labels, calib, oxts if any,
    perturbations.csv, manifest). ``workers`` processes (or the Dask ``scheduler``) rewrite the scans;
    the output does not depend on them. Rerun rule, ``overwrite`` and ``progress(done, total)`` (scans)
    are :func:`dft_data.jobs.run_job`'s.
    """
    job = hardset_job(root, out, config, sequences, seed)
    return run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress).manifest
