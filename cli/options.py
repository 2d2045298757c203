"""Options shared by the commands: which sequences (`--split`, `--seqs`, `--seqmap`) and where outputs go.

One rule everywhere: ``--seqs`` wins over ``--seqmap``, which wins over ``--split``; with none of them a
command works on its default sequences (most: every sequence of ROOT, :func:`choose_sequences`'s
``available``), which :func:`split_option` states in the help. Only light modules are imported here: the
KITTI readers load inside :func:`choose_sequences`, so that ``dft --help`` starts fast.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_data.kitti.root import TrackingRoot

#: The default of most commands, as :func:`split_option` words it.
EVERY_SEQUENCE = "every sequence of ROOT"


def split_option(default: str = EVERY_SEQUENCE) -> Any:
    """The ``--split`` option, its help ending "Without --split / --seqs / --seqmap: <default>." (the
    command's own default sequences)."""
    return Annotated[str | None, typer.Option(
        "--split", help="Named split: paper, ab3dmot (+ -train / -val), all, or NAME of a seqmap "
        "ROOT/evaluate_tracking.seqmap.NAME (the root's file wins over a built-in name). "
        f"Without --split / --seqs / --seqmap: {default}.",
    )]


SplitOption = split_option()
SeqsOption = Annotated[str | None, typer.Option(
    "--seqs", help="Sequences, e.g. '16,17' or '0016 0017' (over --seqmap and --split).",
)]
SeqmapOption = Annotated[Path | None, typer.Option(
    "--seqmap", help="A TrackEval seqmap file: its sequences, frame counts checked against ROOT "
    "(over --split).",
)]


def sequences_given(split: str | None, seqs: str | None, seqmap: Path | None) -> bool:
    """Whether any of ``--split`` / ``--seqs`` / ``--seqmap`` was given (else the command's default)."""
    return split is not None or seqs is not None or seqmap is not None


def choose_sequences(
    root: TrackingRoot | str | Path,
    split: str | None,
    seqs: str | None,
    seqmap: Path | None,
    available: Iterable[str] | None = None,
) -> list[str]:
    """The sequences a command works on, sorted: ``seqs``, else the ``seqmap`` file's rows, else the
    ``split`` name (built-in or a seqmap of the root), else all of ``available``. ``available`` is what
    the command can use (default: every sequence of ``root``, :meth:`TrackingRoot.sequences`); bad names,
    absent sequences and seqmap frame counts that disagree with the root raise :class:`DftInputError`."""
    from dft_data.kitti.root import TrackingRoot
    from dft_data.kitti.splits import resolve_sequences

    tr = root if isinstance(root, TrackingRoot) else TrackingRoot(root)
    return resolve_sequences(split, seqs, available=available, seqmap=seqmap, root=tr)


def refuse_inside_inputs(out: Path, inputs: Mapping[str, Path | None], option: str = "--out") -> None:
    """Raise :class:`DftInputError` when the output folder ``out`` is, or lies inside, one of ``inputs``
    (``{name: path}``, e.g. ``{"ROOT": root}``): a command never writes into its inputs."""
    from dft_data.atomic import is_within

    for name, path in inputs.items():
        if path is not None and is_within(out, path):
            raise DftInputError(option, f"{out} is inside the input {name} ({path}); "
                                "choose a folder outside the inputs")


#: The batch commands' shared options (every command on :mod:`dft_data.jobs`).
WorkersOption = Annotated[int, typer.Option(
    "--workers", min=1, help="Local workers running the units (threads for `dft flow`, else processes, "
    "started only when the job is big enough to gain from them; the files do not depend on it).",
)]
SchedulerOption = Annotated[str | None, typer.Option(
    "--scheduler", help="Dask scheduler tcp://HOST:PORT: run the units on that cluster instead (inputs "
    "and OUT on storage its workers share; same bytes as a local run).",
)]
OverwriteOption = Annotated[bool, typer.Option(
    "--overwrite", help="Replace an OUT written with other options (default: same options resume, "
    "other options are refused).",
)]
