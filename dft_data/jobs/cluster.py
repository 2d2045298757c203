"""Units on a Dask cluster (``--scheduler ADDRESS``; the optional extra ``detflowtrack[dask]``).

Every unit is one task; records come back as tasks finish. Workers read the inputs and write the outputs
themselves, so the inputs and OUT must be on storage every worker sees; the files are the same bytes as
a local run's because the same unit function writes them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any
from uuid import uuid4

from dft_data.jobs.local import Runner
from dft_data.jobs.spec import Record


def dask_runner(scheduler: str, name: str = "unit") -> Runner:
    """A runner submitting to the Dask scheduler at ``scheduler`` (``tcp://HOST:PORT``). On the first
    error the tasks not yet finished are cancelled and the error is raised as the task raised it."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError as e:  # the optional extra is missing
        raise RuntimeError("--scheduler needs dask.distributed: pip install 'detflowtrack[dask]'") from e

    def run(fn: Callable[[Any], Record], payloads: Sequence[Any]) -> Iterator[tuple[int, Record]]:
        if not payloads:
            return
        with Client(scheduler, set_as_default=False) as client:
            run_id = uuid4().hex[:8]
            keys = [f"{name}-{run_id}-{i}" for i in range(len(payloads))]
            futures = client.map(fn, list(payloads), key=keys, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            try:
                for fut in as_completed(futures, loop=client.loop):
                    yield index[fut.key], fut.result()
            finally:  # on an error (or Ctrl-C) drop the tasks still queued
                client.cancel(futures)

    return run
