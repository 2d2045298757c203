"""`dft augment`: paired-frame augmented samples from a KITTI tracking root and a GT database."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors

from dft_data.augment.config import AugmentConfig, GTSampling, RandomFlip, RandomRotation, RandomScaling
from dft_data.augment.run import run_augment
from dft_data.errors import DftInputError
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import resolve_sequences


def _config(
    config_file: Path | None,
    placement: str | None,
    motion: str | None,
    occlusion: bool | None,
    flip: bool,
    rotation: bool,
    scaling: bool,
) -> AugmentConfig:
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
    out: Annotated[Path, typer.Argument(help="Output folder: OUT/NNNNNN.npz and OUT/manifest.json.")],
    pairs: Annotated[int, typer.Option(min=0, help="Augmented pairs to write.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed: same inputs and seed give byte-identical files.")] = 0,
    preview: Annotated[Path | None, typer.Option(help="Folder for BEV PNGs of the first pairs.")] = None,
    preview_count: Annotated[int, typer.Option(min=0, help="How many pairs get a preview.")] = 4,
    flow_dir: Annotated[
        Path | None, typer.Option(help="`dft flow` output to read labels from (default: computed).")
    ] = None,
    split: Annotated[str | None, typer.Option(help="Named split to draw pairs from (default: all).")] = None,
    seqs: Annotated[str | None, typer.Option(help="Sequences, e.g. '0,3' (overrides --split).")] = None,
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
    workers: Annotated[int, typer.Option(min=1, help="Processes writing samples.")] = 1,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Paired-frame augmented samples: GT objects pasted into both frames with exact flow, then global
    flip / rotation / scaling (resumable; same bytes on any number of workers)."""
    with input_errors():
        cfg = _config(config, placement, motion, occlusion, flip, rotation, scaling)
        sequences = None
        if split is not None or seqs is not None:
            sequences = resolve_sequences(split, seqs, available=TrackingRoot(root).sequences())
        try:
            manifest = run_augment(
                root,
                gtdb_dir,
                out,
                pairs,
                seed,
                cfg,
                flow_dir=flow_dir,
                sequences=sequences,
                workers=workers,
                preview=preview,
                n_preview=preview_count,
                progress=progress,
            )
        except ValueError as e:
            if isinstance(e, DftInputError):
                raise
            raise DftInputError(gtdb_dir, str(e)) from None
    c = manifest["counts"]
    console.print(
        f"{c['written']} pairs written to {out} ({c['skipped']} already there), {c['pasted']} objects pasted"
        + (f"; previews in {preview}" if preview is not None else "")
    )


def register(app: typer.Typer) -> None:
    app.command("augment")(augment)
