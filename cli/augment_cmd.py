"""`dft augment`: paired-frame augmented samples from a KITTI tracking root and a GT database."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, input_errors
from dft_cli.options import (
    OverwriteOption,
    SchedulerOption,
    SeqmapOption,
    SeqsOption,
    SplitOption,
    WorkersOption,
    choose_sequences,
    refuse_inside_inputs,
    sequences_given,
)
from dft_cli.progress import job_progress

from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_data.augment.config import AugmentConfig


def _config(
    config_file: Path | None,
    placement: str | None,
    motion: str | None,
    occlusion: bool | None,
    flip: bool,
    rotation: bool,
    scaling: bool,
) -> AugmentConfig:
    from dft_data.augment.config import AugmentConfig, GTSampling, RandomFlip, RandomRotation, RandomScaling

    try:
        if config_file is not None:
            try:
                cfg = AugmentConfig.from_dict(json.loads(config_file.read_text()))
            except (OSError, json.JSONDecodeError) as e:
                raise DftInputError(config_file, f"cannot read the augmentation config: {e}") from None
        else:
            cfg = AugmentConfig()
        steps = []
        for s in cfg.steps:
            if isinstance(s, GTSampling):
                changes = {
                    k: v
                    for k, v in (("placement", placement), ("motion", motion), ("occlusion", occlusion))
                    if v is not None
                }
                s = dataclasses.replace(s, **changes)
            if (
                (isinstance(s, RandomFlip) and not flip)
                or (isinstance(s, RandomRotation) and not rotation)
                or (isinstance(s, RandomScaling) and not scaling)
            ):
                continue
            steps.append(s)
        return AugmentConfig(steps=tuple(steps))
    except ValueError as e:
        raise DftInputError(config_file or "options", str(e)) from None


def augment(
    root: Annotated[
        Path, typer.Argument(help="KITTI tracking root (scans, labels, calib; oxts for ego motion).")
    ],
    gtdb_dir: Annotated[Path, typer.Argument(metavar="GTDB", help="GT database folder from `dft gtdb`.")],
    out: Annotated[Path, typer.Argument(
        help="Output folder: OUT/NNNNNN.npz and OUT/manifest.json (not inside ROOT or GTDB)."
    )],
    pairs: Annotated[int, typer.Option(min=0, help="Augmented pairs to write.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed: same inputs and seed give byte-identical files.")] = 0,
    preview: Annotated[Path | None, typer.Option(
        help="Folder for BEV PNGs of the first pairs (not inside ROOT or GTDB)."
    )] = None,
    preview_count: Annotated[int, typer.Option(min=0, help="How many pairs get a preview.")] = 4,
    flow_dir: Annotated[
        Path | None, typer.Option(help="`dft flow` output to read labels from (default: computed).")
    ] = None,
    split: SplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    config: Annotated[
        Path | None, typer.Option(help='JSON config {"steps": [{"name": ..., ...}, ...]}.')
    ] = None,
    placement: Annotated[
        str | None, typer.Option(help="original (the database box; default) or azimuth (turned about z).")
    ] = None,
    motion: Annotated[
        str | None, typer.Option(help="random (config ranges) or database (real track motion).")
    ] = None,
    occlusion: Annotated[
        bool | None, typer.Option(help="Occlusion-aware pasting through a range image.")
    ] = None,
    flip: Annotated[bool, typer.Option(help="Global random flip along x.")] = True,
    rotation: Annotated[bool, typer.Option(help="Global random rotation about z.")] = True,
    scaling: Annotated[bool, typer.Option(help="Global random scaling.")] = True,
    workers: WorkersOption = 1,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Paired-frame augmented samples: GT objects pasted into both frames with exact flow, then global
    flip / rotation / scaling (same bytes on any number of workers or a Dask cluster). Pairs are drawn from
    the chosen sequences; without --split / --seqs / --seqmap: every sequence of ROOT. A rerun with the
    same options resumes; other options are refused unless --overwrite."""
    from dft_data.augment.run import AugmentRun, run_augment
    from dft_data.gtdb import GTDatabase
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        cfg = _config(config, placement, motion, occlusion, flip, rotation, scaling)
        inputs = {"ROOT": root, "GTDB": gtdb_dir}
        refuse_inside_inputs(out, inputs, "OUT")
        if preview is not None:
            refuse_inside_inputs(preview, inputs, "--preview")
        tr = TrackingRoot(root)
        sequences = None
        if sequences_given(split, seqs, seqmap):
            sequences = tuple(choose_sequences(tr, split, seqs, seqmap))
        db = GTDatabase.open(gtdb_dir)
        run = AugmentRun(pairs=pairs, seed=seed, augment=cfg, flow_dir=flow_dir, sequences=sequences,
                         preview=preview, n_preview=preview_count)
        try:
            with job_progress("augment", progress) as bar:
                result = run_augment(tr, db, out, run, workers=workers, scheduler=scheduler,
                                     overwrite=overwrite, progress=bar)
        except ValueError as e:
            if isinstance(e, DftInputError):
                raise
            raise DftInputError(gtdb_dir, str(e)) from None
    c = result.manifest["counts"]
    console.print(
        f"{result.ran} pairs written to {out} ({result.skipped} already there); {c['pairs']} pairs with "
        f"{c['pasted']} pasted objects in all"
        + (f"; previews in {preview}" if preview is not None else "")
    )


def register(app: typer.Typer) -> None:
    app.command("augment")(augment)
