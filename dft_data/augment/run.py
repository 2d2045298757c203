"""`dft augment`: augmented pairs of a tracking root written as ``OUT/NNNNNN.npz``, one unit of
:mod:`dft_data.jobs` per sample.

Sample ``k`` augments the source pair ``pairs[k]`` (drawn once from ``seed``) with its own Generator
``default_rng([seed, k])``, so the files are byte-identical whatever runs them (this process, a spawned
pool, a Dask cluster). ``OUT/manifest.json`` holds the options, the inputs, the source pair of each
sample, each finished sample's counts and their sums over the whole job (earlier, interrupted runs
included); the rerun rule is the job layer's (same options resume, others need ``overwrite``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dft_data.augment.augmentor import PairAugmentor
from dft_data.augment.config import AugmentConfig
from dft_data.augment.io import sample_path, write_augmented
from dft_data.augment.preview import save_preview
from dft_data.errors import DftInputError
from dft_data.flow.pairs import FramePair, load_pair
from dft_data.gtdb.database import GTDatabase
from dft_data.jobs import Job, JobResult, Progress, Record, Unit, run_job
from dft_data.kitti.root import TrackingRoot

MANIFEST_VERSION = 2
#: Expected seconds of one sample (two scans read, objects pasted, one npz written), for the pool
#: threshold of :func:`dft_data.jobs.pool_size`.
SAMPLE_SECONDS = 0.2
COUNT_KEYS = ("points1", "boxes1", "pasted")


def root_pairs(root: TrackingRoot, sequences: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """Every (sequence, frame t-1) whose frames t-1 and t both have a scan, in a labelled sequence."""
    out: list[tuple[str, int]] = []
    for seq in sequences if sequences is not None else root.sequences():
        if not (root.has_labels(seq) and root.has_calib(seq)):
            continue
        out += [(seq, f) for f in root.scan_pairs(seq)]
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
class AugmentRun:
    """One `dft augment` run: how many pairs, the seed, the augmentation steps, where labels come from
    (``flow_dir``: a `dft flow` OUT; None: computed), which sequences (None: every labelled one) and
    previews (BEV PNG + PDF of the first ``n_preview`` samples into ``preview``)."""

    pairs: int = 100
    seed: int = 0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    flow_dir: Path | None = None
    sequences: tuple[str, ...] | None = None
    preview: Path | None = None
    n_preview: int = 4

    def __post_init__(self) -> None:
        if self.pairs < 0 or self.n_preview < 0:
            raise ValueError("pairs and preview count must be >= 0")

    def options(self) -> dict[str, Any]:
        """The manifest's options (a rerun with others is refused)."""
        return {
            "seed": int(self.seed),
            "pairs": int(self.pairs),
            "config": json.loads(json.dumps(self.augment.to_dict())),
            "flow_dir": None if self.flow_dir is None else str(Path(self.flow_dir).resolve()),
            "sequences": None if self.sequences is None else sorted(self.sequences),
        }


@dataclass(frozen=True)
class AugmentJob:
    """Everything a worker needs to produce sample ``index`` (paths and numbers only)."""

    root: str
    subset: str
    gtdb: str
    out: str
    config: dict[str, Any]
    flow_dir: str | None
    seed: int
    index: int
    seq: str
    frame_tm1: int
    preview: str | None


# The root and augmentor of the run in progress, per process: a worker builds them at its first sample;
# run_augment puts the caller's own root and database here, so a serial run opens nothing again.
_WORKER_CACHE: dict[str, tuple[TrackingRoot, PairAugmentor]] = {}


def _cache_key(root: str, subset: str, gtdb: str, config: dict[str, Any]) -> str:
    return json.dumps([root, subset, gtdb, config], sort_keys=True)


def _augmentor(job: AugmentJob) -> tuple[TrackingRoot, PairAugmentor]:
    key = _cache_key(job.root, job.subset, job.gtdb, job.config)
    found = _WORKER_CACHE.get(key)
    if found is None:
        aug = PairAugmentor(AugmentConfig.from_dict(job.config), GTDatabase.open(job.gtdb))
        found = (TrackingRoot(job.root, job.subset), aug)
        _WORKER_CACHE.clear()
        _WORKER_CACHE[key] = found
    return found


def augment_job(job: AugmentJob) -> Record:
    """Produce and write one sample; returns its counts (points and boxes of frame t-1, pasted objects)."""
    root, aug = _augmentor(job)
    pair = load_pair(root, job.seq, job.frame_tm1, Path(job.flow_dir) if job.flow_dir else None)
    sample: FramePair = aug.augment(pair, np.random.default_rng([job.seed, job.index]))
    write_augmented(sample_path(job.out, job.index), sample)
    if job.preview is not None:
        save_preview(
            Path(job.preview) / f"{job.index:06d}.png",
            sample,
            title=f"sample {job.index:06d}: seq {job.seq} frames {job.frame_tm1}->{job.frame_tm1 + 1}",
        )
    pasted = 0 if sample.pasted1 is None else int(sample.pasted1.sum())
    return {"points1": len(sample.points1), "boxes1": len(sample.boxes1), "pasted": pasted}


def _summary(samples: list[dict[str, Any]], records: Mapping[str, Record]) -> dict[str, Any]:
    """The manifest's counts over every finished sample, and the source pair of every sample."""
    counts = {k: sum(int(r[k]) for r in records.values()) for k in COUNT_KEYS}
    return {"counts": {"pairs": len(records), **counts}, "samples": samples}


def augment_job_of(root: TrackingRoot, gtdb: GTDatabase, out: str | Path, run: AugmentRun) -> Job:
    """The job layer's description of ``run`` (source pairs drawn and flow files checked here, before
    anything is written)."""
    available = root_pairs(root, run.sequences)
    if not available and run.pairs:
        raise DftInputError(root.path, "no frame pair with both scans in a labelled sequence")
    chosen = choose_pairs(available, run.pairs, run.seed)
    if run.flow_dir is not None:
        for seq, f in sorted(set(chosen)):
            path = Path(run.flow_dir) / seq / f"{f:06d}.npz"
            if not path.is_file():
                raise DftInputError(path, f"no flow labels for sequence {seq} frame {f}")
    out = Path(out)
    options = run.options()
    where = {"root": str(root.path.resolve()), "subset": root.subset, "gtdb": str(Path(gtdb.path).resolve())}
    units = [
        Unit(
            f"{k:06d}",
            (sample_path("", k).as_posix(),),
            AugmentJob(
                where["root"], root.subset, where["gtdb"], str(out.resolve()), options["config"],
                options["flow_dir"], int(run.seed), k, s, f,
                str(Path(run.preview).resolve()) if run.preview is not None and k < run.n_preview else None,
            ),
        )
        for k, (s, f) in enumerate(chosen)
    ]
    samples = [{"index": k, "seq": s, "frame_tm1": f, "frame_t": f + 1} for k, (s, f) in enumerate(chosen)]
    return Job(
        command="augment", method="augment", options=options, inputs=where, out=out, units=units,
        fn=augment_job, summarise=lambda records: _summary(samples, records), unit_seconds=SAMPLE_SECONDS,
        version=MANIFEST_VERSION,
    )


def run_augment(
    root: TrackingRoot,
    gtdb: GTDatabase,
    out: str | Path,
    run: AugmentRun,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> JobResult:
    """Write ``run.pairs`` augmented pairs of ``root`` (objects from ``gtdb``) into ``out``; returns what
    the job layer did (``.manifest``: the manifest written, ``.ran`` / ``.skipped``: samples written now /
    kept from an earlier run). A bad database for the config (e.g. real motion from an object database)
    raises ValueError before anything is written.

    ``workers`` > 1 uses a process pool when the job is big enough; ``scheduler`` (``tcp://HOST:PORT``)
    sends the samples to a Dask cluster (inputs and ``out`` on storage its workers share). The rerun rule,
    ``overwrite`` and ``progress(done, total)`` are :func:`dft_data.jobs.run_job`'s.
    """
    job = augment_job_of(root, gtdb, out, run)
    key = _cache_key(job.inputs["root"], root.subset, job.inputs["gtdb"], job.options["config"])
    _WORKER_CACHE.clear()
    _WORKER_CACHE[key] = (root, PairAugmentor(run.augment, gtdb))
    return run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)
