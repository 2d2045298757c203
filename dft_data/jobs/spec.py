"""What a batch command hands to :func:`dft_data.jobs.run_job`: its units and how to summarise them."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: A unit's record: what its function returns, JSON-ready (e.g. the counts of one flow pair).
Record = dict[str, Any]


@dataclass(frozen=True)
class Unit:
    """One unit of work. ``key``: stable and unique within the job (e.g. ``"0000/000003"``);
    ``outputs``: the files it writes, POSIX paths relative to OUT (the unit is finished when all exist
    and the manifest holds its record, or :attr:`Job.recount` rebuilds it); ``payload``: the small,
    picklable description handed to :attr:`Job.fn` (paths and numbers, no big arrays)."""

    key: str
    outputs: tuple[str, ...]
    payload: Any = None


@dataclass(frozen=True)
class Job:
    """A whole batch command.

    command: the CLI command (``"flow"``); method: the manifest's ``method``; options / inputs: JSON
    dicts written to the manifest (a rerun with other options or inputs is refused unless overwrite);
    out: OUT; units: the work; fn: a module-level function (so it pickles) run as ``fn(unit.payload)``
    in this process, a pool worker or a Dask worker, writing the unit's outputs atomically and returning
    its :data:`Record`; summarise: ``records by key -> manifest fields`` (at least ``counts``) over the
    records of every finished unit, this run's and earlier runs'; recount: optional ``Unit -> Record``
    from the unit's existing outputs (a unit finished by a run killed before its record was saved is
    then not redone); files: outputs written by ``prepare`` (relative to OUT), listed for
    ``--overwrite``; prepare: optional work in this process after the rerun check and before the units
    (e.g. label files); unit_seconds: the expected cost of one unit, which decides whether a process
    pool pays for its start-up (:func:`dft_data.jobs.local.pool_size`); threads: True when ``fn`` spends
    most of its time outside the GIL (numba ``nogil`` kernels, numpy on large arrays, file I/O) and is
    safe to run in several threads at once: up to :data:`dft_data.jobs.local.MAX_THREAD_WORKERS` local
    workers are then threads of this process (nothing to start or pickle) instead of spawned processes;
    version: the manifest version.
    """

    command: str
    method: str
    options: dict[str, Any]
    inputs: dict[str, Any]
    out: Path
    units: Sequence[Unit]
    fn: Callable[[Any], Record]
    summarise: Callable[[Mapping[str, Record]], dict[str, Any]]
    recount: Callable[[Unit], Record] | None = None
    files: tuple[str, ...] = ()
    prepare: Callable[[], None] | None = None
    unit_seconds: float = 0.05
    threads: bool = False
    version: int = 1

    def __post_init__(self) -> None:
        keys = [u.key for u in self.units]
        if len(set(keys)) != len(keys):
            raise ValueError(f"{self.command}: unit keys are not unique")
        object.__setattr__(self, "out", Path(self.out))


@dataclass(frozen=True)
class JobResult:
    """What :func:`dft_data.jobs.run_job` did: the manifest written, units run now and units skipped
    (finished by an earlier run)."""

    manifest: dict[str, Any]
    ran: int
    skipped: int
    records: dict[str, Record] = field(default_factory=dict)
