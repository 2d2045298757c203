"""Units in this process or on a local process pool.

Start method: ``spawn``, for every command. Spawned workers are direct children of the parent, so the
kernel's parent-death signal and the ``getppid`` watchdog (:func:`_worker_init`) see the parent itself
(forkserver workers are children of the fork server, and fork server, resource tracker and workers were
seen outliving a killed parent); spawn is safe beside the threads of a progress bar or a Dask client,
where fork is not; and it behaves the same on every platform. Its cost, a fresh interpreter importing the
unit's module (about 1 s), is paid only when the job is big enough to gain from it (:func:`pool_size`),
and hidden by the parent running units meanwhile (:func:`pool_runner`). Workers start with one BLAS /
OpenMP / numba thread each (:data:`SINGLE_THREAD_ENV`, as Dask's nanny does): the pool already fills the
cores, so more threads a worker would only oversubscribe them.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from dft_data.jobs.spec import Record

#: Serial seconds of work (units x expected seconds a unit) below which no pool is started: spawning
#: workers costs about 1 s of wall time, so on smaller jobs one process finishes first.
MIN_POOL_SECONDS = 3.0
#: Environment of the spawned workers, where the user has not set these variables.
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "NUMBA_NUM_THREADS": "1"}
#: Units submitted ahead per worker: enough to keep it busy, few enough to cancel on an error.
QUEUED_PER_WORKER = 2
_PR_SET_PDEATHSIG = 1
_WATCH_SECONDS = 0.5

#: Yields (index into the payloads, record) as units finish; raises the first unit's error.
Runner = Callable[[Callable[[Any], Record], Sequence[Any]], Iterator[tuple[int, Record]]]


def pool_size(workers: int, units: int, unit_seconds: float) -> int:
    """Processes worth using, this one included: 1 (no pool) when ``workers`` is 1, there is at most one
    unit or the serial work ``units * unit_seconds`` is under :data:`MIN_POOL_SECONDS`; else
    ``min(workers, units)``."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1 or units < 2 or units * unit_seconds < MIN_POOL_SECONDS:
        return 1
    return min(workers, units)


def run_here(fn: Callable[[Any], Record], payloads: Sequence[Any]) -> Iterator[tuple[int, Record]]:
    """The units one after another in this process."""
    for i, payload in enumerate(payloads):
        yield i, fn(payload)


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(_WATCH_SECONDS)


def _worker_init(parent: int) -> None:
    """End this worker when its parent ends: SIGKILL from the kernel on Linux (PR_SET_PDEATHSIG), and
    on any platform a daemon thread that exits once ``os.getppid()`` is no longer the parent."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """:data:`SINGLE_THREAD_ENV` in ``os.environ`` while workers are spawned (they copy it), then the
    parent's own environment back."""
    added = {k: v for k, v in SINGLE_THREAD_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _drain(pool: ProcessPoolExecutor, running: dict[Future[Record], int]) -> Iterator[tuple[int, Record]]:
    """After an error: cancel the queued units, let the running ones finish and yield their records."""
    pool.shutdown(wait=True, cancel_futures=True)
    for f, i in list(running.items()):
        if not f.cancelled() and f.exception() is None:
            yield i, f.result()


def pool_runner(workers: int) -> Runner:
    """A runner on ``workers`` processes: this one and ``workers - 1`` spawned ones, each fed
    :data:`QUEUED_PER_WORKER` units ahead from one queue.

    This process takes the next unit of the queue whenever it has nothing to collect, so it works from
    the start while the others spawn (a fresh interpreter each) and no core waits for it. On the first
    error no further unit is submitted, the queued ones are cancelled, the running ones finish (their
    records are yielded) and the error is raised as the unit raised it (:class:`dft_data.errors.
    DftInputError` pickles intact).
    """
    if workers < 2:
        raise ValueError(f"a pool needs workers >= 2, got {workers}")

    def run(fn: Callable[[Any], Record], payloads: Sequence[Any]) -> Iterator[tuple[int, Record]]:
        ctx = multiprocessing.get_context("spawn")
        spawned = workers - 1
        pool = ProcessPoolExecutor(max_workers=spawned, mp_context=ctx, initializer=_worker_init,
                                   initargs=(os.getpid(),))
        queue = deque(range(len(payloads)))
        running: dict[Future[Record], int] = {}

        def top_up() -> None:
            while queue and len(running) < QUEUED_PER_WORKER * spawned:
                i = queue.popleft()
                running[pool.submit(fn, payloads[i])] = i

        try:
            with _worker_environment():  # the first submits spawn the workers, which copy it
                top_up()
            while queue or running:
                done = sorted((f for f in running if f.done()), key=running.__getitem__)
                failed = [f for f in done if f.exception() is not None]
                for f in done:
                    i = running.pop(f)
                    if f.exception() is None:
                        yield i, f.result()
                if failed:
                    yield from _drain(pool, running)
                    raise failed[0].exception()  # type: ignore[misc]
                top_up()
                if queue:
                    i = queue.popleft()
                    try:
                        record = fn(payloads[i])
                    except BaseException:
                        yield from _drain(pool, running)
                        raise
                    yield i, record
                elif running:
                    wait(running, return_when=FIRST_COMPLETED)
        finally:  # Ctrl-C, an error or a consumer that stops: drop the units still queued
            pool.shutdown(wait=True, cancel_futures=True)

    return run
