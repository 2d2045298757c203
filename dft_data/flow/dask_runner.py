"""The per-pair jobs of `dft flow` on a Dask cluster (the optional extra ``detflowtrack[dask]``).

Every job is submitted as one task; results come back as they complete. The workers read the scans and
write the npz files themselves, so the root and OUT must be on storage they share.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")


def dask_runner(
    scheduler: str, fn: Callable[[J], R]
) -> Callable[[Sequence[J]], Iterator[tuple[int, R]]]:
    """A runner mapping ``fn`` over jobs on the Dask scheduler at ``scheduler`` (``tcp://HOST:PORT``)."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError as e:  # the optional extra is missing
        raise RuntimeError("--scheduler needs dask.distributed: pip install 'detflowtrack[dask]'") from e

    def run(jobs: Sequence[J]) -> Iterator[tuple[int, R]]:
        if not jobs:
            return
        with Client(scheduler, set_as_default=False) as client:
            futures = client.map(fn, list(jobs), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            try:
                for fut in as_completed(futures, loop=client.loop):
                    yield index[fut.key], fut.result()
            finally:  # on an error (or Ctrl-C) drop the tasks still queued
                client.cancel(futures)

    return run
