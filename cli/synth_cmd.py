"""`dft synth OUT`: a synthetic KITTI tracking root (or a replay of real label_02 tracklets)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors
from dft_cli.options import OverwriteOption, SchedulerOption, SeqsOption, WorkersOption
from dft_cli.progress import job_progress

from dft_data import synth_defaults as D
from dft_data.errors import DftInputError


def _named_sequences(seqs: str, first_seq: int | None, num_seqs: int | None) -> tuple[int, int]:
    """(first sequence, count) of ``--seqs``, which must name consecutive sequences (``16,17,18``)."""
    from dft_data.kitti.splits import resolve_sequences

    names = [int(s) for s in resolve_sequences(None, seqs)]
    if names != list(range(names[0], names[0] + len(names))):
        raise DftInputError("--seqs", f"a synthetic root's sequences are consecutive; got {seqs!r}")
    if first_seq is not None and first_seq != names[0] or num_seqs is not None and num_seqs != len(names):
        raise DftInputError("--seqs", "give either --seqs or --first-seq / --num-seqs, not both")
    return names[0], len(names)


def synth(
    out: Annotated[Path, typer.Argument(help="Output KITTI tracking root.")],
    num_seqs: Annotated[
        int | None,
        typer.Option(min=1, help=f"How many sequences (default {D.N_SEQS}; with --from-labels: all of DIR)."),
    ] = None,
    seqs: SeqsOption = None,
    frames: Annotated[
        int | None,
        typer.Option(min=2, help=f"Frames a sequence (default {D.N_FRAMES}; with --from-labels: all)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same bytes.")] = 0,
    first_seq: Annotated[
        int | None, typer.Option(min=0, help="Number of the first sequence (e.g. 16 -> 0016..; default 0).")
    ] = None,
    workers: WorkersOption = 1,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    azimuth_step: Annotated[
        float, typer.Option(help="Lidar azimuth step in deg (HDL-64E at 10 Hz: 0.17).")
    ] = D.AZIMUTH_STEP_DEG,
    moving_cars: Annotated[
        int | None, typer.Option(min=0, help="Moving cars a sequence (default: drawn per sequence).")
    ] = D.N_MOVING_CARS,
    parked_cars: Annotated[
        int | None, typer.Option(min=0, help="Parked cars and vans a sequence (default: drawn).")
    ] = D.N_PARKED_CARS,
    pedestrians: Annotated[
        int | None, typer.Option(min=0, help="Pedestrians a sequence (default: drawn).")
    ] = D.N_PEDESTRIANS,
    cyclists: Annotated[
        int | None, typer.Option(min=0, help="Cyclists a sequence (default: drawn).")
    ] = D.N_CYCLISTS,
    range_noise: Annotated[float, typer.Option(help="Range noise sigma (m).")] = D.RANGE_NOISE_M,
    dropout: Annotated[float, typer.Option(help="Base share of rays without return.")] = D.DROPOUT,
    from_labels: Annotated[
        Path | None,
        typer.Option(help="Replay real label_02 files of this folder (calib/ and oxts/ beside it)."),
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Synthesise a KITTI tracking root: velodyne, label_02, calib, oxts, sim_flow truth, seqmap, manifest.

    Sequences: --num-seqs N from --first-seq K (0000.. by default), or --seqs naming consecutive ones
    (16,17 -> 0016, 0017). With --from-labels, --seqs picks the label files to replay (default: all).

    A rerun with the same options resumes (finished sequences and frames are kept); other options are
    refused unless --overwrite.

    Example: dft synth /tmp/synth --num-seqs 2 --frames 30 --seed 7
    """
    from dft_data.synth import SynthConfig, synthesize
    from dft_data.synth.writer import replay_labels

    with input_errors():
        replay_seqs = None
        if from_labels is not None:
            if first_seq is not None:
                raise DftInputError("--first-seq", "replayed sequences keep their names: use --seqs")
            if seqs is not None:
                from dft_data.kitti.splits import resolve_sequences

                replay_seqs = resolve_sequences(None, seqs)
            first = 0
        elif seqs is not None:
            first, num_seqs = _named_sequences(seqs, first_seq, num_seqs)
        else:
            first = first_seq or 0
        try:
            config = SynthConfig(
                n_seqs=num_seqs or D.N_SEQS,
                n_frames=frames or D.N_FRAMES,
                first_seq=first,
                n_moving_cars=moving_cars,
                n_parked_cars=parked_cars,
                n_pedestrians=pedestrians,
                n_cyclists=cyclists,
                azimuth_step_deg=azimuth_step,
                range_noise_m=range_noise,
                dropout=dropout,
            )
        except ValueError as e:
            raise DftInputError("options", str(e)) from None
        with job_progress("synth sequences", progress) as bar:
            if from_labels is not None:
                root = replay_labels(out, from_labels, config, seed, max_seqs=num_seqs, max_frames=frames,
                                     sequences=replay_seqs, workers=workers, scheduler=scheduler,
                                     overwrite=overwrite, progress=bar)
            else:
                root = synthesize(out, config, seed, workers=workers, scheduler=scheduler,
                                  overwrite=overwrite, progress=bar)
        console.print(f"wrote {root}")


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
