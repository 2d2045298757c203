"""`dft eval`: HOTA / CLEAR / Identity (and sAMOTA) of trackers on KITTI tracking, 2D, BEV or 3D IoU."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, err_console, input_errors

from dft_bench.eval.config import DEFAULT_METRICS, SIMS, EvalConfig
from dft_bench.eval.report import print_summary, print_warnings, write_reports, write_summary_json
from dft_bench.eval.runner import evaluate
from dft_data.errors import DftInputError
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import resolve_sequences


def _names(text: str) -> tuple[str, ...]:
    """A comma / space separated list."""
    return tuple(t for t in text.replace(",", " ").split() if t)


def eval_command(
    gt_root: Annotated[Path, typer.Argument(help="KITTI tracking root: label_02 (+ calib for bev / 3d).")],
    trackers_dir: Annotated[Path, typer.Argument(help="Folder of trackers: <tracker>/data/SSSS.txt.")],
    split: Annotated[
        str | None, typer.Option(help="Named split (paper, ab3dmot, all, *-train); default: all labelled.")
    ] = None,
    seqs: Annotated[str | None, typer.Option(help="Sequences, e.g. '16,17' (overrides --split).")] = None,
    sim: Annotated[str, typer.Option(help="Similarity: 2d (official KITTI), bev or 3d IoU.")] = "2d",
    classes: Annotated[str, typer.Option(help="Classes: car, pedestrian, cyclist.")] = "car,pedestrian",
    metrics: Annotated[
        str, typer.Option(help="Metric families: hota, clear, identity, samota.")
    ] = ",".join(DEFAULT_METRICS),
    trackers: Annotated[str | None, typer.Option(help="Trackers to score (default: all there).")] = None,
    json_file: Annotated[Path | None, typer.Option("--json", help="Write the SPEC JSON here.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write CSV tables, PNG plots and report.md here.")] = None,
    distractor_iou: Annotated[
        float | None, typer.Option(help="Distractor match threshold (default 0.5 in 2d, 0.25 in bev / 3d).")
    ] = None,
    clear_iou: Annotated[float, typer.Option(help="CLEAR / Identity match threshold.")] = 0.5,
    samota_iou: Annotated[float, typer.Option(help="sAMOTA 3D IoU threshold.")] = 0.25,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Score every tracker in TRACKERS_DIR against the ground truth in GT_ROOT, side by side."""
    with input_errors():
        if sim not in SIMS:
            raise DftInputError("--sim", f"must be one of {', '.join(SIMS)}, got {sim!r}")
        try:
            cfg = EvalConfig(
                sim=sim,
                classes=tuple(c.lower() for c in _names(classes)),
                metrics=tuple(m.lower() for m in _names(metrics)),
                distractor_iou=distractor_iou,
                clear_iou=clear_iou,
                samota_iou=samota_iou,
            )
        except ValueError as e:
            raise DftInputError("options", str(e)) from None
        sequences = None
        if split is not None or seqs is not None:
            root = TrackingRoot(gt_root)
            labelled = [s for s in root.sequences() if root.has_labels(s)]
            sequences = resolve_sequences(split, seqs, available=labelled)
        chosen = list(_names(trackers)) if trackers else None
        result = evaluate(gt_root, trackers_dir, sequences, trackers=chosen, config=cfg, progress=progress)
        if json_file is not None:
            write_summary_json(result, json_file)
        if out is not None:
            write_reports(result, out)
    print_warnings(result, err_console)
    print_summary(result, console)


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
