"""`dft hardset`: the paper's hard validation set (random per-object translation and yaw every frame)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import input_errors, print_table
from dft_cli.options import (
    OverwriteOption,
    SchedulerOption,
    SeqmapOption,
    SeqsOption,
    SplitOption,
    WorkersOption,
    choose_sequences,
    refuse_inside_inputs,
)
from dft_cli.progress import job_progress
from rich.table import Table

from dft_data.errors import DftInputError
from dft_data.flow.constants import DEFAULT_BOX_MARGIN


def hardset(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root (with scans, or labels + calib only).")],
    out: Annotated[
        Path, typer.Argument(help="Output folder: a complete KITTI tracking root (not inside ROOT).")
    ],
    split: SplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    max_trans: Annotated[float, typer.Option(help="uniform: largest translation (m).")] = 0.5,
    max_yaw_deg: Annotated[float, typer.Option(help="uniform: largest |yaw| (deg).")] = 20.0,
    dist: Annotated[str, typer.Option(help="uniform (the paper's text) or gaussian (the authors' code).")] = (
        "uniform"
    ),
    sigma_trans: Annotated[float, typer.Option(help="gaussian: std of dx and dy (m).")] = 0.5,
    sigma_yaw_deg: Annotated[float, typer.Option(help="gaussian: std of the yaw (deg).")] = 10.0,
    clip_sigmas: Annotated[
        float | None, typer.Option(help="gaussian: redraw values beyond this many std (default: no clip).")
    ] = None,
    box_margin: Annotated[
        float, typer.Option(help="Grows the boxes (m) for the points that move with them and those cleared.")
    ] = DEFAULT_BOX_MARGIN,
    classes: Annotated[
        str | None, typer.Option(help="Types to perturb, e.g. 'Car,Pedestrian' (default: all but DontCare).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same bytes.")] = 0,
    workers: WorkersOption = 1,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Perturb every target of every frame, move its points with it and write a KITTI tracking root.

    Without --split / --seqs / --seqmap: every sequence of ROOT (the paper's hard set: --split paper).
    """
    from dft_data.hardset import DISTRIBUTIONS, HardsetConfig, make_hardset
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        if dist not in DISTRIBUTIONS:
            raise DftInputError("--dist", f"must be one of {', '.join(DISTRIBUTIONS)}, got {dist!r}")
        try:
            config = HardsetConfig(
                max_trans=max_trans,
                max_yaw_deg=max_yaw_deg,
                dist=dist,
                sigma_trans=sigma_trans,
                sigma_yaw_deg=sigma_yaw_deg,
                clip_sigmas=clip_sigmas,
                box_margin=box_margin,
                classes=tuple(classes.split(",")) if classes is not None else None,
            )
        except ValueError as e:
            raise DftInputError("options", str(e)) from None
        refuse_inside_inputs(out, {"ROOT": root}, "OUT")
        tr = TrackingRoot(root)
        sequences = choose_sequences(tr, split, seqs, seqmap)
        with job_progress("moving points", progress) as bar:
            manifest = make_hardset(tr, out, config, sequences=sequences, seed=seed, workers=workers,
                                    scheduler=scheduler, overwrite=overwrite, progress=bar)
    table = Table(title=f"hard set {out} ({dist}, seed {seed})")
    cols = ("frames", "targets", "redraws", "reduced", "unmoved", "scans", "points_removed")
    table.add_column("seq")
    for c in cols:
        table.add_column(c.replace("points_", ""), justify="right")
    for seq, entry in manifest["sequences"].items():
        table.add_row(seq, *(str(entry[c]) for c in cols))
    table.add_row("all", *(str(manifest["counts"][c]) for c in cols), style="bold")
    print_table(table)


def register(app: typer.Typer) -> None:
    app.command("hardset")(hardset)
