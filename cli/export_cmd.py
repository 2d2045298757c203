"""`dft export-kitti`: a checked KITTI tracking test-server submission (one SSSS.txt per sequence, zip)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, err_console, input_errors

from dft_bench.constants import SUBSETS


def export_kitti_command(
    tracker_dir: Annotated[
        Path, typer.Argument(help="Results: DIR/data/SSSS.txt, DIR/data_0/, DIR/SSSS.txt, DIR/<name>/data/.")
    ],
    out: Annotated[Path, typer.Argument(help="Submission folder: OUT/SSSS.txt for every sequence.")],
    root: Annotated[
        Path | None,
        typer.Option(help="KITTI root of the subset: frame counts, calib to re-project 2D boxes."),
    ] = None,
    subset: Annotated[str, typer.Option(help=f"Sequences to write: {' or '.join(SUBSETS)}.")] = "testing",
    tracker: Annotated[str | None, typer.Option(help="Tracker, when TRACKER_DIR holds several.")] = None,
    reproject: Annotated[
        bool, typer.Option(help="With --root: project the 2D boxes from the 3D boxes (else keep the file's).")
    ] = True,
    make_zip: Annotated[
        bool, typer.Option("--zip", help="Also write OUT.zip beside OUT (what KITTI takes).")
    ] = False,
) -> None:
    """Check a tracker's results as the KITTI server does and write the submission (see docs/kitti.md)."""
    from dft_bench.export_kitti import export_kitti

    with input_errors():
        s = export_kitti(tracker_dir, out, root=root, subset=subset, tracker=tracker, make_zip=make_zip,
                         reproject=reproject)
    for w in s.warnings:
        err_console.print(f"[yellow]warning:[/] {w}", highlight=False)
    with_rows = len(s.sequences) - len(s.empty)
    boxes = "2D boxes re-projected from 3D" if s.reprojected else "2D boxes as in the files"
    console.print(
        f"{s.tracker}: {len(s.sequences)} {subset} files ({with_rows} with results, {len(s.empty)} empty), "
        f"{s.rows} lines, {s.dropped} dropped as outside the image; {boxes} -> {s.out}"
        + (f" and {s.zip}" if s.zip else ""),
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.command("export-kitti")(export_kitti_command)
