"""run_job: plan -> rerun rule -> skip what is finished -> run the rest -> record."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import Any

from dft_data.atomic import write_json
from dft_data.jobs.cluster import dask_runner
from dft_data.jobs.local import Runner, local_workers, pool_runner, run_here
from dft_data.jobs.manifest import (
    MANIFEST_NAME,
    identity,
    previous_outputs,
    read_manifest,
    remove_outputs,
    remove_stale_tmp,
    rerun_decision,
)
from dft_data.jobs.spec import Job, JobResult, Record, Unit

#: ``progress(done, total)``: units finished (earlier runs' included) out of the job's units.
Progress = Callable[[int, int], None]
#: While units run, the manifest (with the records so far) is rewritten at most this often (s).
FLUSH_SECONDS = 2.0


def _finished(job: Job, old: dict[str, Any] | None) -> dict[str, Record]:
    """Records of the units an earlier run finished: outputs on disk, and a record in its manifest or
    one rebuilt by ``job.recount``."""
    units = old.get("units") if old is not None else None
    saved = units if isinstance(units, dict) else {}
    done: dict[str, Record] = {}
    for unit in job.units:
        if not all((job.out / p).is_file() for p in unit.outputs):
            continue
        entry = saved.get(unit.key)
        if isinstance(entry, dict) and isinstance(entry.get("record"), dict):
            done[unit.key] = entry["record"]
        elif job.recount is not None:
            done[unit.key] = job.recount(unit)
    return done


def _manifest(job: Job, records: dict[str, Record], complete: bool) -> dict[str, Any]:
    """The manifest: the job's identity and counts, ``files`` (``prepare``'s), ``units`` (each finished
    unit's outputs and record) and ``pending`` (the outputs of every planned unit not finished yet), so
    that from the first write on it lists every file the job may write, for a later ``overwrite``."""
    by_key = {u.key: u for u in job.units}
    pending = sorted(p for u in job.units if u.key not in records for p in u.outputs)
    return {
        **job.summarise(records),
        **identity(job),
        "method": job.method,
        "complete": complete,
        "files": sorted(job.files),
        "units": {k: {"outputs": list(by_key[k].outputs), "record": r} for k, r in sorted(records.items())},
        "pending": pending,
    }


def _runner(job: Job, workers: int, scheduler: str | None, pending: int) -> Runner:
    if scheduler is not None:
        return dask_runner(scheduler, job.command)
    size, threads = local_workers(workers, pending, job.unit_seconds, job.threads)
    return run_here if size == 1 else pool_runner(size, threads=threads)


def _folders(job: Job, units: list[Unit]) -> set[Path]:
    return {job.out} | {(job.out / p).parent for u in units for p in u.outputs} | {
        (job.out / p).parent for p in job.files}


def run_job(
    job: Job,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> JobResult:
    """Run ``job`` into ``job.out`` and write OUT/manifest.json; returns what was done.

    The same options and inputs as OUT's manifest resume (finished units are skipped, the atomic
    writer's stale temporary files removed); others raise :class:`DftInputError` unless ``overwrite``,
    which first deletes every output the previous manifest lists (those of all its planned units,
    finished or not, and its files). The manifest is written before the first unit, every
    :data:`FLUSH_SECONDS` while units finish, on an error and at the end, with every finished unit's
    record, so counts cover the whole job across interrupted runs. ``workers`` > 1 uses worker threads
    (``job.threads``) or a spawned pool when the job is big enough (:func:`dft_data.jobs.local.
    local_workers`); ``scheduler`` sends the units to that
    Dask scheduler instead. The first error cancels the units not started and is raised.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    old = read_manifest(job.out)
    decision = rerun_decision(job, old, overwrite)
    if old is not None:
        if decision == "overwrite":
            remove_outputs(job.out, previous_outputs(job, old))
        remove_stale_tmp(job.out, _folders(job, list(job.units)))
    records = _finished(job, old) if decision == "resume" else {}
    skipped = len(records)
    manifest_path = job.out / MANIFEST_NAME
    write_json(manifest_path, _manifest(job, records, complete=False))
    if job.prepare is not None:
        job.prepare()
    todo = [u for u in job.units if u.key not in records]
    total = len(job.units)
    if progress is not None:
        progress(len(records), total)
    ran = 0
    flushed = time.monotonic()
    results: Iterator[tuple[int, Record]] | None = None
    try:
        if todo:
            results = _runner(job, workers, scheduler, len(todo))(job.fn, [u.payload for u in todo])
        for i, record in results or ():
            records[todo[i].key] = record
            ran += 1
            if progress is not None:
                progress(len(records), total)
            if time.monotonic() - flushed >= FLUSH_SECONDS:
                write_json(manifest_path, _manifest(job, records, complete=False))
                flushed = time.monotonic()
    except BaseException:
        if isinstance(results, Generator):
            results.close()  # shuts a pool down when the error came from this side (a progress callback)
        with contextlib.suppress(Exception):
            write_json(manifest_path, _manifest(job, records, complete=False))
        raise
    manifest = _manifest(job, records, complete=True)
    write_json(manifest_path, manifest)
    return JobResult(manifest=manifest, ran=ran, skipped=skipped, records=records)
