"""`dft synth OUT`: a synthetic KITTI tracking root (or a replay of real label_02 tracklets)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors

from dft_data.errors import DftInputError
from dft_data.synth import SynthConfig, synthesize
from dft_data.synth.replay import replay_labels

_DEFAULTS = SynthConfig()


def synth(
    out: Annotated[Path, typer.Argument(help="Output KITTI tracking root.")],
    seqs: Annotated[
        int | None, typer.Option(min=1, help="Sequences (default 2; with --from-labels: all of DIR).")
    ] = None,
    frames: Annotated[
        int | None, typer.Option(min=2, help="Frames a sequence (default 30; with --from-labels: all).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same bytes.")] = 0,
    first_seq: Annotated[
        int, typer.Option(min=0, help="Number of the first sequence (e.g. 16 -> 0016..).")
    ] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Processes (one a sequence).")] = 1,
    azimuth_step: Annotated[
        float, typer.Option(help="Lidar azimuth step in deg (HDL-64E at 10 Hz: 0.17).")
    ] = _DEFAULTS.azimuth_step_deg,
    moving_cars: Annotated[
        int, typer.Option(min=0, help="Moving cars a sequence.")
    ] = _DEFAULTS.n_moving_cars,
    parked_cars: Annotated[
        int, typer.Option(min=0, help="Parked cars and vans a sequence.")
    ] = _DEFAULTS.n_parked_cars,
    pedestrians: Annotated[
        int, typer.Option(min=0, help="Pedestrians a sequence.")
    ] = _DEFAULTS.n_pedestrians,
    cyclists: Annotated[int, typer.Option(min=0, help="Cyclists a sequence.")] = _DEFAULTS.n_cyclists,
    range_noise: Annotated[float, typer.Option(help="Range noise sigma (m).")] = _DEFAULTS.range_noise_m,
    dropout: Annotated[float, typer.Option(help="Base share of rays without return.")] = _DEFAULTS.dropout,
    from_labels: Annotated[
        Path | None,
        typer.Option(help="Replay real label_02 files of this folder (calib/ and oxts/ beside it)."),
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Synthesise a KITTI tracking root: velodyne, label_02, calib, oxts, sim_flow truth, seqmap, manifest.

    Example: dft synth /tmp/synth --seqs 2 --frames 30 --seed 7
    """
    with input_errors():
        try:
            config = SynthConfig(
                n_seqs=seqs or 2,
                n_frames=frames or 30,
                first_seq=first_seq,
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
        if from_labels is not None:
            root = replay_labels(
                out,
                from_labels,
                config,
                seed,
                max_seqs=seqs,
                max_frames=frames,
                workers=workers,
                show_progress=progress,
            )
        else:
            root = synthesize(out, config, seed, workers=workers, show_progress=progress)
        console.print(f"wrote {root}")


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
