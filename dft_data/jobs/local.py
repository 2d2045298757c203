"""Units in this process, on local threads or on a local process pool.

Threads (``Job.threads``) for units that spend most of their time outside the GIL, such as a flow pair
(numba ``nogil`` kernels, numpy on whole scans, file I/O): nothing to start, nothing pickled, and they
end with the process. Processes otherwise.

Start method: ``spawn``, for every command. Spawned workers are direct children of the parent, so the
kernel's parent-death signal and the ``getppid`` watchdog (:func:`_worker_init`) see the parent itself
(forkserver workers are children of the fork server, and fork server, resource tracker and workers were
seen outliving a killed parent); spawn is safe beside the threads of a progress bar or a Dask client,
where fork is not; and it behaves the same on every platform. Its cost is a fresh interpreter importing
the modules of the unit function and its payload (not the parent's ``__main__``, see :func:`_main_hidden`:
for ``dft`` that would be the whole CLI). It is paid only when the job is big enough to gain from it
(:func:`pool_size`), and hidden by the parent running units meanwhile (:func:`pool_runner`). Workers
start with one BLAS / OpenMP / numba thread each (:data:`SINGLE_THREAD_ENV`, as Dask's nanny does): the
pool already fills the cores, so more threads a worker would only oversubscribe them.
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
import types
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Executor,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from typing import Any

from dft_data.jobs.spec import Record
from dft_data.memory import retain_freed_memory

#: Serial seconds of work (units x expected seconds a unit) below which no process pool is started: a
#: spawned worker takes 0.5-1 s to start (an interpreter importing numpy, numba and the unit's module), so
#: on smaller jobs one process finishes first. Threads start at once and are not held back.
MIN_POOL_SECONDS = 3.0
#: Most workers of a ``Job.threads`` job that run as threads; more run as processes. A flow pair holds the
#: GIL for about a fifth of its time (Python around the kernels, the npz's zip headers), so past about four
#: threads the GIL rather than the cores would set the pace.
MAX_THREAD_WORKERS = 4
#: Environment of the spawned workers, where the user has not set these variables.
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "NUMBA_NUM_THREADS": "1"}
#: Units submitted ahead per worker: enough to keep it busy while this process, which tops the queue up
#: between its own units, is inside one (with 2, a flow worker thread waited 3 % of the job), few enough to
#: cancel on an error.
QUEUED_PER_WORKER = 4
_PR_SET_PDEATHSIG = 1
_WATCH_SECONDS = 0.5

#: Yields (index into the payloads, record) as units finish; raises the first unit's error.
Runner = Callable[[Callable[[Any], Record], Sequence[Any]], Iterator[tuple[int, Record]]]


def pool_size(workers: int, units: int, unit_seconds: float, threads: bool = False) -> int:
    """Workers worth using, this process included: 1 (no pool) when ``workers`` is 1, there is at most one
    unit or, for processes, the serial work ``units * unit_seconds`` is under :data:`MIN_POOL_SECONDS`
    (threads start at no cost); else ``min(workers, units)``."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1 or units < 2 or (not threads and units * unit_seconds < MIN_POOL_SECONDS):
        return 1
    return min(workers, units)


def local_workers(workers: int, units: int, unit_seconds: float, threads: bool) -> tuple[int, bool]:
    """(workers worth using, whether they are threads): threads for a job whose units release the GIL
    (``threads``) when ``workers`` <= :data:`MAX_THREAD_WORKERS`, processes otherwise; how many is
    :func:`pool_size`'s answer."""
    on_threads = threads and workers <= MAX_THREAD_WORKERS
    return pool_size(workers, units, unit_seconds, threads=on_threads), on_threads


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
    on any platform a daemon thread that exits once ``os.getppid()`` is no longer the parent; keep freed
    memory for the next unit (:func:`dft_data.memory.retain_freed_memory`)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    retain_freed_memory()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()


def _uses_main(fn: Callable[[Any], Record], payloads: Sequence[Any]) -> bool:
    """Whether unpickling the units needs the parent's ``__main__`` (``fn`` or a payload's class is
    defined there, as in a script that runs a job on functions of its own)."""
    return getattr(fn, "__module__", None) == "__main__" or any(
        type(p).__module__ == "__main__" for p in payloads)


@contextlib.contextmanager
def _main_hidden() -> Iterator[None]:
    """An empty ``__main__`` while workers are spawned, so that multiprocessing names no main module to
    them and they do not re-import the parent's script: for ``dft`` that is the whole CLI (typer, rich
    and the command modules, about 0.5 s a worker), for a benchmark script its own imports."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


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


def _drain(pool: Executor, running: dict[Future[Record], int]) -> Iterator[tuple[int, Record]]:
    """After an error: cancel the queued units, let the running ones finish and yield their records."""
    pool.shutdown(wait=True, cancel_futures=True)
    for f, i in list(running.items()):
        if not f.cancelled() and f.exception() is None:
            yield i, f.result()


def _process_pool(spawned: int) -> Executor:
    """``spawned`` worker processes (started on the first submits) that end with this one."""
    return ProcessPoolExecutor(max_workers=spawned, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))


def pool_runner(workers: int, threads: bool = False) -> Runner:
    """A runner on ``workers`` workers: this process and ``workers - 1`` spawned ones (``threads``: this
    thread and ``workers - 1`` threads of this process), each fed :data:`QUEUED_PER_WORKER` units ahead
    from one queue.

    This process takes the next unit of the queue whenever it has nothing to collect, so it works from
    the start while the others spawn (a fresh interpreter each) and no core waits for it. On the first
    error no further unit is submitted, the queued ones are cancelled, the running ones finish (their
    records are yielded) and the error is raised as the unit raised it (:class:`dft_data.errors.
    DftInputError` pickles intact).

    Threads suit units that spend most of their time outside the GIL (numba ``nogil`` kernels, numpy on
    large arrays, file I/O): nothing starts, nothing is pickled and they end with the process.
    """
    if workers < 2:
        raise ValueError(f"a pool needs workers >= 2, got {workers}")

    def run(fn: Callable[[Any], Record], payloads: Sequence[Any]) -> Iterator[tuple[int, Record]]:
        others = workers - 1
        pool: Executor = (ThreadPoolExecutor(max_workers=others, thread_name_prefix="dft-unit") if threads
                          else _process_pool(others))
        queue = deque(range(len(payloads)))
        running: dict[Future[Record], int] = {}

        def top_up() -> None:
            while queue and len(running) < QUEUED_PER_WORKER * others:
                i = queue.popleft()
                running[pool.submit(fn, payloads[i])] = i

        try:
            if threads:
                top_up()
            else:
                # the first submits spawn the workers, which copy the environment and import only the
                # modules of fn and the payloads
                hide = contextlib.nullcontext() if _uses_main(fn, payloads) else _main_hidden()
                with _worker_environment(), hide:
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
