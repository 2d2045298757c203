"""`dft gtdb`: build a GT database from a KITTI object or tracking root."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, input_errors, print_table
from dft_cli.options import OverwriteOption, SchedulerOption, WorkersOption, refuse_inside_inputs
from dft_cli.progress import job_progress
from rich.table import Table

from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_data.gtdb import GTDatabase


def _summary(db: GTDatabase, out: Path) -> None:
    table = Table(title=f"GT database {out} ({db.source})")
    for c in ("class", "difficulty", "objects", "points"):
        table.add_column(c, justify="left" if c in ("class", "difficulty") else "right")
    s = db.summary()
    for row in s.itertuples(index=False):
        table.add_row(str(row[0]), str(row[1]), str(row[2]), str(row[3]))
    table.add_row("all", "", str(int(s["objects"].sum())), str(int(s["points"].sum())), style="bold")
    print_table(table)
    if db.pairs is not None:
        tracks = db.pairs[["seq", "track_id"]].drop_duplicates().shape[0]
        console.print(f"{len(db.pairs)} consecutive-frame pairs of {tracks} tracks")
    for note in db.skipped:
        console.print(f"skipped {note}")


def gtdb(
    root: Annotated[
        Path, typer.Argument(help="KITTI object root (training/velodyne,label_2,calib) or tracking root.")
    ],
    out: Annotated[Path, typer.Argument(help="Database folder: objects.npz, points.npy, pairs.npz.")],
    source: Annotated[
        str, typer.Option(help="object (KITTI object dataset) or tracking (sequences).")
    ] = "object",
    workers: WorkersOption = 1,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Cut every labelled object (box-local points, label, box, KITTI difficulty) into a GT database.

    A rerun on the same root resumes (a finished database is kept); another root or source is refused
    unless --overwrite."""
    from dft_data.gtdb import SOURCES, build_gtdb
    from dft_data.kitti.root import ObjectRoot, TrackingRoot

    with input_errors():
        if source not in SOURCES:
            raise DftInputError("--source", f"must be one of {', '.join(SOURCES)}, got {source!r}")
        refuse_inside_inputs(out, {"ROOT": root}, "OUT")
        opened = TrackingRoot(root) if source == "tracking" else ObjectRoot(root)
        with job_progress(f"gtdb {source}", progress) as bar:
            db = build_gtdb(opened, out, workers=workers, scheduler=scheduler, overwrite=overwrite,
                            progress=bar)
    _summary(db, out)


def register(app: typer.Typer) -> None:
    app.command("gtdb")(gtdb)
