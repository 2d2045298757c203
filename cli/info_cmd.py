"""`dft info ROOT`: validate a KITTI tracking (or object) root and print its summary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from dft_data.atomic import write_json
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.validate import (
    ObjectReport,
    RootReport,
    frame_ranges,
    validate_object_root,
    validate_tracking_root,
)

_STYLE = {"error": "bold red", "mismatch": "yellow", "note": "cyan"}
_PLURAL = {"error": "errors", "mismatch": "mismatches", "note": "notes"}


def _sequence_table(report: RootReport) -> Table:
    table = Table(title="Sequences", show_footer=True)
    seqs = report.sequences
    total = {
        "frames": sum(s.frames for s in seqs), "scans": sum(s.scans for s in seqs),
        "missing": sum(len(s.missing_scans) for s in seqs), "rows": sum(s.label_rows for s in seqs),
        "tracks": sum(s.tracks for s in seqs),
    }
    table.add_column("seq", footer=f"{len(seqs)}")
    table.add_column("frames", justify="right", footer=f"{total['frames']:,}")
    table.add_column("scans", justify="right", footer=f"{total['scans']:,}")
    table.add_column("missing scans", footer=f"{total['missing']:,}")
    table.add_column("oxts", justify="right")
    table.add_column("calib")
    table.add_column("label rows", justify="right", footer=f"{total['rows']:,}")
    table.add_column("tracks", justify="right", footer=f"{total['tracks']:,}")
    checked = sum(s.boxes_checked for s in seqs)
    table.add_column("boxes with points", justify="right",
                     footer=f"{sum(s.boxes_with_points for s in seqs):,}/{checked:,}" if checked else "-")
    for s in seqs:
        table.add_row(
            s.seq, f"{s.frames:,}", f"{s.scans:,}", frame_ranges(s.missing_scans) or "-",
            "-" if s.oxts_frames is None else f"{s.oxts_frames:,}", "yes" if s.has_calib else "no",
            f"{s.label_rows:,}", f"{s.tracks:,}",
            f"{s.boxes_with_points:,}/{s.boxes_checked:,}" if s.boxes_checked else "-",
        )
    return table


def _class_table(report: RootReport) -> Table:
    rows: dict[str, int] = {}
    tracks: dict[str, int] = {}
    seqs: dict[str, int] = {}
    for s in report.sequences:
        for name, n in s.class_rows.items():
            rows[name] = rows.get(name, 0) + n
            seqs[name] = seqs.get(name, 0) + 1
        for name, n in s.class_tracks.items():
            tracks[name] = tracks.get(name, 0) + n
    table = Table(title="Labelled rows per class", show_footer=True)
    table.add_column("class", footer="all")
    table.add_column("rows", justify="right", footer=f"{sum(rows.values()):,}")
    table.add_column("tracks", justify="right", footer=f"{sum(tracks.values()):,}")
    table.add_column("sequences", justify="right")
    for name in sorted(rows, key=lambda k: (-rows[k], k)):
        table.add_row(name, f"{rows[name]:,}", f"{tracks.get(name, 0):,}" if name != "DontCare" else "-",
                      f"{seqs[name]}")
    return table


def _object_tables(report: ObjectReport) -> list[Table]:
    summary = Table(title="Object frames")
    for name in ("frames", "scans", "label files", "calib files", "label rows", "boxes with points"):
        summary.add_column(name, justify="right")
    boxes = f"{report.boxes_with_points:,}/{report.boxes_checked:,}" if report.boxes_checked else "-"
    summary.add_row(f"{report.frames:,}", f"{report.scans:,}", f"{report.label_files:,}",
                    f"{report.calib_files:,}", f"{report.label_rows:,}", boxes)
    classes = Table(title="Labelled rows per class", show_footer=True)
    classes.add_column("class", footer="all")
    classes.add_column("rows", justify="right", footer=f"{report.label_rows:,}")
    for name, n in sorted(report.class_rows.items(), key=lambda kv: (-kv[1], kv[0])):
        classes.add_row(name, f"{n:,}")
    return [summary, classes] if report.label_rows else [summary]


def _is_object_root(root: Path, subset: str) -> bool:
    """An object root has ``label_2`` (and no ``label_02``) under ``root/subset`` or ``root``."""
    bases = (root / subset, root)
    return any((base / "label_2").is_dir() and not (base / "label_02").is_dir() for base in bases)


def _progress(enabled: bool) -> Progress:
    columns = (TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn())
    return Progress(*columns, console=console, transient=True, disable=not (enabled and console.is_terminal))


def info(
    root: Annotated[Path, typer.Argument(help="KITTI tracking or object root (ROOT/<subset>/... or flat).")],
    subset: Annotated[str, typer.Option(help="training or testing (nested layout only).")] = "training",
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the report as JSON.")] = None,
    box_check_frames: Annotated[int, typer.Option(
        help="Labelled frames (per sequence) whose scan points are checked in their boxes (0 off, -1 all)."
    )] = 10,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Validate a root (malformed files, missing scans, scan / label / calib / oxts mismatches, labelled boxes
    without scan points) and print a summary. Exit code 2 when a file is malformed, 1 when parts disagree,
    0 otherwise."""
    with input_errors():
        report: RootReport | ObjectReport
        if _is_object_root(root, subset):
            objects = ObjectRoot(root, subset=subset)
            with _progress(progress) as bar:
                task = bar.add_task("checking frames", total=len(objects.frames()))
                report = validate_object_root(objects, on_frame=lambda _f: bar.advance(task),
                                              box_check_frames=box_check_frames)
            tables = _object_tables(report)
            kind = "object"
        else:
            tracking = TrackingRoot(root, subset=subset)
            with _progress(progress) as bar:
                task = bar.add_task("checking sequences", total=len(tracking.sequences()))
                report = validate_tracking_root(tracking, on_sequence=lambda _seq: bar.advance(task),
                                                box_check_frames=box_check_frames)
            tables = [_sequence_table(report)] if report.sequences else []
            if any(s.label_rows for s in report.sequences):
                tables.append(_class_table(report))
            kind = "tracking"
        layout = f"nested ({subset}/)" if report.nested else "flat (folders directly under the root)"
        console.print(f"KITTI {kind} root [bold]{report.root}[/], layout {layout}", highlight=False,
                      soft_wrap=True)
        for table in tables:
            console.print(table)
        for p in report.problems:
            console.print(f"[{_STYLE[p.severity]}]{p.severity}[/]: {p.where()}: {p.message}", highlight=False,
                          soft_wrap=True)
        counts = ", ".join(f"{report.count(s)} {s if report.count(s) == 1 else _PLURAL[s]}" for s in _PLURAL)
        verdict = "clean" if report.exit_code == 0 else "problems found"
        console.print(f"{verdict}: {counts}")
        if json_out is not None:
            write_json(json_out, report.to_json())
    if report.exit_code:
        raise typer.Exit(code=report.exit_code)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
