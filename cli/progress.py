"""The commands' progress bars, fed by the library's callbacks: ``progress(done, total)`` (the job layer,
flow-check), ``progress(phase, done, total)`` (eval) and the training loop's step callbacks."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from dft_cli.common import progress_bar
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn


@contextlib.contextmanager
def job_progress(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A ``progress(done, total)`` callback drawing :func:`dft_cli.common.progress_bar` while the block
    runs (units finished by an earlier run count as done)."""
    with progress_bar(enabled) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


@contextlib.contextmanager
def phase_progress(enabled: bool = True) -> Iterator[Callable[[str, int, int], None]]:
    """A ``progress(phase, done, total)`` callback (:class:`dft_bench.eval.runner.PhaseProgress`) drawing
    one bar per phase on :func:`dft_cli.common.progress_bar` while the block runs; a phase's bar goes
    when the phase is complete."""
    with progress_bar(enabled) as bar:
        tasks: dict[str, TaskID] = {}

        def update(phase: str, done: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total)
            bar.update(tasks[phase], completed=done, total=total)
            if done >= total:
                bar.remove_task(tasks.pop(phase))

        yield update


class TrainBar:
    """`dft train`'s bar (steps done / total, the last step's losses, time spent and left): feed it the
    ``progress(step, steps)`` and ``on_step(step, losses)`` callbacks of ``dft_bench.model.train.train``."""

    def __init__(self, enabled: bool = True) -> None:
        self.bar = Progress(
            TextColumn("train"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
            TextColumn("{task.fields[loss]}"), TimeElapsedColumn(), TimeRemainingColumn(),
            disable=not enabled,
        )
        self.task: TaskID | None = None

    def __enter__(self) -> TrainBar:
        self.bar.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.__exit__(None, None, None)

    def progress(self, step: int, steps: int) -> None:
        if self.task is None:
            self.task = self.bar.add_task("train", total=steps, completed=step, loss="")
        self.bar.update(self.task, completed=step, total=steps)

    def on_step(self, step: int, losses: dict[str, float]) -> None:
        if self.task is not None:
            self.bar.update(self.task, loss=" ".join(f"{k} {v:.3f}" for k, v in losses.items()))
