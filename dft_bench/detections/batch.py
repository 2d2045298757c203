"""`dft simdets ROOT OUT`: simulated detections of many sequences, one unit of :mod:`dft_data.jobs` per
sequence.

A unit simulates one sequence (:func:`~dft_bench.detections.simulator.simulate_sequence`, whose random
streams depend only on the seed, the sequence and the track) and writes ``OUT/SSSS.txt`` (KITTI results)
and, with ``ab3dmot``, ``OUT/ab3dmot/SSSS.txt`` (AB3DMOT csv), so the files are the same bytes whichever
process or Dask worker writes them. ``OUT/manifest.json`` holds the options (seed, the model's digest,
ab3dmot), the inputs and the detections per sequence and class; the rerun rule is the job layer's.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dft_bench.detections.model import DetectorModel, bundled_model, model_to_dict
from dft_bench.detections.simulator import simulate_sequence
from dft_bench.detections.sources import DETECTED_CLASSES
from dft_data.jobs import Job, Progress, Record, Unit, run_job
from dft_data.kitti import TrackingRoot, write_ab3dmot_detections, write_tracking_labels

MANIFEST_VERSION = 1
#: Expected seconds of one sequence (labels read, tracks simulated, structure points from the scans),
#: for the pool threshold of :func:`dft_data.jobs.pool_size`.
SEQUENCE_SECONDS = 0.5


@dataclass(frozen=True)
class SimulateJob:
    """What a worker needs to simulate one sequence."""

    root: str
    subset: str
    out: str
    seq: str
    model: DetectorModel
    seed: int
    ab3dmot: bool


# The root of the run in progress, per process: a worker opens it at its first sequence;
# write_simulated_detections puts the caller's own root here, so a serial run opens nothing again.
_ROOTS: dict[tuple[str, str], TrackingRoot] = {}


def _root(job: SimulateJob) -> TrackingRoot:
    key = (job.root, job.subset)
    found = _ROOTS.get(key)
    if found is None:
        found = TrackingRoot(job.root, job.subset)
        _ROOTS.clear()
        _ROOTS[key] = found
    return found


def simulate_unit(job: SimulateJob) -> Record:
    """Simulate and write one sequence; returns its frames and detections per class."""
    root = _root(job)
    df = simulate_sequence(root, job.seq, job.model, job.seed)
    out = Path(job.out)
    write_tracking_labels(out / f"{job.seq}.txt", df)
    if job.ab3dmot:
        write_ab3dmot_detections(out / "ab3dmot" / f"{job.seq}.txt", df[df["type"].isin(DETECTED_CLASSES)])
    classes = df["type"].value_counts()
    return {"frames": root.num_frames(job.seq),
            "detections": {str(k): int(v) for k, v in sorted(classes.items())}}


def model_digest(model: DetectorModel) -> str:
    """SHA-256 of the model's canonical JSON (the manifest's record of which model simulated)."""
    return hashlib.sha256(json.dumps(model_to_dict(model), sort_keys=True).encode()).hexdigest()


def _summary(records: Mapping[str, Record]) -> dict[str, Any]:
    by_class: Counter[str] = Counter()
    for r in records.values():
        by_class.update(r["detections"])
    return {"counts": {"sequences": len(records), "frames": sum(r["frames"] for r in records.values()),
                       "detections": dict(sorted(by_class.items()))}}


def simulate_job(
    root: TrackingRoot, out: str | Path, sequences: Sequence[str], model: DetectorModel, seed: int,
    ab3dmot: bool,
) -> Job:
    """The job layer's description of simulating ``sequences`` of ``root`` into ``out``."""
    out = Path(out)
    sequences = list(dict.fromkeys(sequences))
    where = str(root.path.resolve())
    units = [
        Unit(seq, (f"{seq}.txt", *((f"ab3dmot/{seq}.txt",) if ab3dmot else ())),
             SimulateJob(where, root.subset, str(out.resolve()), seq, model, int(seed), ab3dmot))
        for seq in sequences
    ]
    return Job(
        command="simdets", method="simulate",
        options={"seed": int(seed), "model": model_digest(model), "ab3dmot": bool(ab3dmot)},
        inputs={"root": where, "subset": root.subset, "sequences": list(sequences)},
        out=out, units=units, fn=simulate_unit, summarise=_summary, unit_seconds=SEQUENCE_SECONDS,
        version=MANIFEST_VERSION,
    )


def write_simulated_detections(
    root: TrackingRoot,
    out: str | Path,
    sequences: Sequence[str],
    model: DetectorModel | None = None,
    seed: int = 0,
    ab3dmot: bool = True,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> list[Path]:
    """Write ``OUT/SSSS.txt`` (KITTI results) and, with ``ab3dmot``, ``OUT/ab3dmot/SSSS.txt`` (AB3DMOT csv)
    for each sequence (``model`` None: the bundled one) and ``OUT/manifest.json``; returns the KITTI result
    paths. ``workers`` > 1 uses a process pool when the job is big enough; ``scheduler``
    (``tcp://HOST:PORT``) sends the sequences to a Dask cluster. The rerun rule, ``overwrite`` and
    ``progress(done, total)`` (sequences) are :func:`dft_data.jobs.run_job`'s."""
    job = simulate_job(root, out, sequences, model or bundled_model(), seed, ab3dmot)
    _ROOTS.clear()
    _ROOTS[(job.inputs["root"], root.subset)] = root
    run_job(job, workers=workers, scheduler=scheduler, overwrite=overwrite, progress=progress)
    return [job.out / f"{seq}.txt" for seq in sequences]
