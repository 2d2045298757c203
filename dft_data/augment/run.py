"""`dft augment`: augmented pairs of a tracking root written as ``OUT/NNNNNN.npz``.

Sample ``k`` augments the source pair ``pairs[k]`` (drawn once from ``seed``) with its own Generator
``default_rng([seed, k])``, so the files are byte-identical whatever the number of workers. The manifest
(``OUT/manifest.json``: options, inputs and the source pair of each sample) is written before the first
sample and again at the end; a rerun with the same options skips the samples already written.
"""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dft_data.atomic import write_json
from dft_data.augment.augmentor import PairAugmentor
from dft_data.augment.config import AugmentConfig
from dft_data.augment.io import sample_path, write_augmented
from dft_data.augment.preview import save_preview
from dft_data.augment.sample import AugmentedPair
from dft_data.errors import DftInputError
from dft_data.flow.pairs import load_pair
from dft_data.gtdb.database import GTDatabase
from dft_data.kitti.root import TrackingRoot

MANIFEST_VERSION = 1
MANIFEST_NAME = "manifest.json"


def root_pairs(root: TrackingRoot, sequences: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """Every (sequence, frame t-1) whose frames t-1 and t both have a scan, in a labelled sequence."""
    out: list[tuple[str, int]] = []
    for seq in sequences if sequences is not None else root.sequences():
        if not (root.has_labels(seq) and root.has_calib(seq)):
            continue
        frames = set(root.scan_frames(seq))
        out += [(seq, f) for f in sorted(frames) if f + 1 in frames]
    return out


def choose_pairs(available: Sequence[tuple[str, int]], n: int, seed: int) -> list[tuple[str, int]]:
    """``n`` source pairs: successive random permutations of ``available`` (each pair once per round)."""
    if not available:
        return []
    rng = np.random.default_rng([int(seed), 0])
    order: list[int] = []
    while len(order) < n:
        order += rng.permutation(len(available)).tolist()
    return [available[i] for i in order[:n]]


@dataclass(frozen=True)
class AugmentJob:
    """Everything a worker needs to produce sample ``index``."""

    root: str
    gtdb: str
    out: str
    config: dict[str, Any]
    flow_dir: str | None
    seed: int
    index: int
    seq: str
    frame_tm1: int
    preview: str | None


# The root and augmentor of the run in progress, per process (a worker builds them at its first job;
# run_augment resets it, so a new run never sees a stale root or database).
_WORKER_CACHE: dict[tuple[str, str], tuple[TrackingRoot, PairAugmentor]] = {}


def _augmentor(job: AugmentJob) -> tuple[TrackingRoot, PairAugmentor]:
    key = (job.root, json.dumps([job.gtdb, job.config], sort_keys=True))
    if key not in _WORKER_CACHE:
        _WORKER_CACHE.clear()
        db = GTDatabase.open(job.gtdb)
        _WORKER_CACHE[key] = (TrackingRoot(job.root), PairAugmentor(AugmentConfig.from_dict(job.config), db))
    return _WORKER_CACHE[key]


def augment_job(job: AugmentJob) -> dict[str, int]:
    """Produce and write one sample; returns its counts (points, boxes, pasted objects)."""
    root, aug = _augmentor(job)
    pair = load_pair(root, job.seq, job.frame_tm1, Path(job.flow_dir) if job.flow_dir else None)
    sample: AugmentedPair = aug.augment(pair, np.random.default_rng([job.seed, job.index]))
    write_augmented(sample_path(job.out, job.index), sample)
    if job.preview is not None:
        save_preview(
            Path(job.preview) / f"{job.index:06d}.png",
            sample,
            title=f"sample {job.index:06d}: seq {job.seq} frames {job.frame_tm1}->{job.frame_tm1 + 1}",
        )
    pasted = 0 if sample.pasted1 is None else int(sample.pasted1.sum())
    return {"points1": len(sample.points1), "boxes1": len(sample.boxes1), "pasted": pasted}


def _run(jobs: Sequence[AugmentJob], workers: int) -> Iterator[tuple[int, dict[str, int]]]:
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            yield i, augment_job(job)
        return
    ctx = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(augment_job, job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


def _read_manifest(out: Path) -> dict[str, Any] | None:
    path = out / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DftInputError(path, f"unreadable manifest: {e}") from e
    return data if isinstance(data, dict) else None


def run_augment(
    root: str | Path,
    gtdb: str | Path,
    out: str | Path,
    n_pairs: int,
    seed: int,
    config: AugmentConfig | None = None,
    flow_dir: str | Path | None = None,
    sequences: Sequence[str] | None = None,
    workers: int = 1,
    preview: str | Path | None = None,
    n_preview: int = 4,
    progress: bool = True,
) -> dict[str, Any]:
    """Write ``n_pairs`` augmented pairs of ``root`` (objects from the database ``gtdb``) into ``out``;
    the first ``n_preview`` also get a BEV PNG in ``preview``. Returns the final manifest."""
    if n_pairs < 0 or workers < 1:
        raise ValueError("pairs must be >= 0 and workers >= 1")
    config = config or AugmentConfig()
    troot = TrackingRoot(root)
    # Built here to fail early on a bad database or config; serial runs reuse it.
    key = (str(root), json.dumps([str(gtdb), config.to_dict()], sort_keys=True))
    _WORKER_CACHE.clear()
    _WORKER_CACHE[key] = (troot, PairAugmentor(config, GTDatabase.open(gtdb)))
    available = root_pairs(troot, sequences)
    if not available and n_pairs:
        raise DftInputError(troot.path, "no frame pair with both scans in a labelled sequence")
    chosen = choose_pairs(available, n_pairs, seed)
    if flow_dir is not None:
        for seq, f in sorted(set(chosen)):
            path = Path(flow_dir) / seq / f"{f:06d}.npz"
            if not path.is_file():
                raise DftInputError(path, f"no flow labels for sequence {seq} frame {f}")
    out = Path(out)
    options = {
        "seed": int(seed),
        "pairs": int(n_pairs),
        "config": config.to_dict(),
        "flow_dir": None if flow_dir is None else str(Path(flow_dir).resolve()),
        "sequences": None if sequences is None else sorted(sequences),
    }
    options = json.loads(json.dumps(options))  # the form it has when read back
    inputs = {"root": str(Path(root).resolve()), "gtdb": str(Path(gtdb).resolve())}
    samples = [{"index": k, "seq": s, "frame_tm1": f, "frame_t": f + 1} for k, (s, f) in enumerate(chosen)]
    old = _read_manifest(out)
    resume = old is not None and old.get("version") == MANIFEST_VERSION and old.get("options") == options
    manifest: dict[str, Any] = {
        "version": MANIFEST_VERSION,
        "options": options,
        "inputs": inputs,
        "samples": samples,
        "complete": False,
    }
    write_json(out / MANIFEST_NAME, manifest)
    jobs = [
        AugmentJob(
            str(root),
            str(gtdb),
            str(out),
            options["config"],
            None if flow_dir is None else str(flow_dir),
            int(seed),
            k,
            s,
            f,
            str(preview) if preview is not None and k < n_preview else None,
        )
        for k, (s, f) in enumerate(chosen)
    ]
    pending = [j for j in jobs if not (resume and sample_path(out, j.index).is_file())]
    counts = {"written": 0, "skipped": len(jobs) - len(pending), "pasted": 0, "points1": 0}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task(f"augment ({counts['skipped']} done before)", total=len(pending))
        for _, result in _run(pending, workers):
            counts["written"] += 1
            counts["pasted"] += result["pasted"]
            counts["points1"] += result["points1"]
            bar.advance(task)
    manifest = {**manifest, "complete": True, "counts": counts}
    write_json(out / MANIFEST_NAME, manifest)
    return manifest
