"""`dft info ROOT`: validate a KITTI tracking (or object) root and print its summary."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, err_console, input_errors, print_table, progress_bar
from dft_cli.options import SeqmapOption, SeqsOption, choose_sequences, split_option
from rich.markup import escape
from rich.table import Table

from dft_data.atomic import write_json

StatsSplitOption = split_option("every labelled sequence of ROOT (with --stats)")

if TYPE_CHECKING:
    from dft_data.kitti.root import TrackingRoot
    from dft_data.kitti.stats import RootStats
    from dft_data.kitti.validate import ObjectReport, RootReport

_STYLE = {"error": "bold red", "mismatch": "yellow", "note": "cyan"}
_PLURAL = {"error": "errors", "mismatch": "mismatches", "note": "notes"}


def _sequence_table(report: RootReport) -> Table:
    from dft_data.kitti.validate import frame_ranges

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


def _labelled(
    root: TrackingRoot, split: str | None, seqs: str | None, seqmap: Path | None = None
) -> list[str]:
    labelled = [s for s in root.sequences() if root.has_labels(s)]
    return choose_sequences(root, split, seqs, seqmap, available=labelled)


def _stats_tables(
    root: TrackingRoot, seqs: list[str], against: Path | None, ref_seqs: list[str]
) -> tuple[list[Table | str], dict]:
    """The label statistics tables (and lines) of ``seqs`` of ``root``, beside ``ref_seqs`` of the root
    ``against`` when given, and their JSON."""
    from dft_data.kitti.root import TrackingRoot
    from dft_data.kitti.stats import compare, per_frame_line, root_samples, stats_table, summarise

    samples = root_samples(root, seqs)
    comparison = None
    if against is not None:
        comparison = compare(samples, root_samples(TrackingRoot(against), ref_seqs))
        stats: RootStats = comparison.stats
    else:
        stats = summarise(samples)
    rows = stats_table(stats, comparison, name="root", ref_name="reference")
    table = Table(title=f"Label statistics ({', '.join(seqs)})")
    for col in rows.columns:
        table.add_column(col, justify="left" if col in ("class", "source") else "right")
    for rec in rows.itertuples(index=False):
        table.add_row(*map(str, rec))
    lines: list[Table | str] = [table, f"root: {per_frame_line(stats)}"]
    if comparison is not None:
        lines.append(f"reference ({', '.join(ref_seqs)}): {per_frame_line(comparison.reference)}")
        lines.append(f"KS objects per frame: {comparison.ks_per_frame:.3f}")
        return lines, comparison.to_json()
    return lines, stats.to_json()


def _is_object_root(root: Path, subset: str) -> bool:
    """An object root has ``label_2`` (and no ``label_02``) under ``root/subset`` or ``root``."""
    bases = (root / subset, root)
    return any((base / "label_2").is_dir() and not (base / "label_02").is_dir() for base in bases)


def info(
    root: Annotated[Path, typer.Argument(help="KITTI tracking or object root (ROOT/<subset>/... or flat).")],
    subset: Annotated[str, typer.Option(help="training or testing (nested layout only).")] = "training",
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the report as JSON.")] = None,
    box_check_frames: Annotated[int, typer.Option(
        help="Labelled frames (per sequence) whose scan points are checked in their boxes (0 off, -1 all)."
    )] = 10,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    stats: Annotated[bool, typer.Option(
        "--stats", help="Also print per-class label statistics (range, occlusion, truncation, speed, yaw)."
    )] = False,
    against: Annotated[Path | None, typer.Option(
        help="With --stats: a reference tracking root (e.g. real KITTI) shown beside, with KS distances."
    )] = None,
    split: StatsSplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    against_split: Annotated[str | None, typer.Option(
        help="Named split of the --against root; default all labelled."
    )] = None,
    against_seqs: Annotated[str | None, typer.Option(
        help="Sequences of the --against root (overrides --against-split)."
    )] = None,
) -> None:
    """Validate a root (malformed files, missing scans, scan / label / calib / oxts mismatches, labelled boxes
    without scan points) and print a summary. Exit code 2 when a file is malformed, 1 when parts disagree,
    0 otherwise. ``--stats`` adds the label statistics of a tracking root (lidar frame; speed and yaw change
    per consecutive frame pair of a track, 180-degree flips ignored), ``--against`` a reference beside it."""
    from dft_data.kitti.root import ObjectRoot, TrackingRoot
    from dft_data.kitti.validate import validate_object_root, validate_tracking_root

    with input_errors():
        extra: dict = {}
        report: RootReport | ObjectReport
        if _is_object_root(root, subset):
            objects = ObjectRoot(root, subset=subset)
            with progress_bar(progress) as bar:
                task = bar.add_task("checking frames", total=len(objects.frames()))
                report = validate_object_root(objects, on_frame=lambda _f: bar.advance(task),
                                              box_check_frames=box_check_frames)
            tables: list[Table | str] = list(_object_tables(report))
            kind = "object"
        else:
            tracking = TrackingRoot(root, subset=subset)
            with progress_bar(progress) as bar:
                task = bar.add_task("checking sequences", total=len(tracking.sequences()))
                report = validate_tracking_root(tracking, on_sequence=lambda _seq: bar.advance(task),
                                                box_check_frames=box_check_frames)
            tables = [_sequence_table(report)] if report.sequences else []
            if any(s.label_rows for s in report.sequences):
                tables.append(_class_table(report))
            if stats:
                ref = TrackingRoot(against) if against is not None else None
                ref_seqs = _labelled(ref, against_split, against_seqs) if ref is not None else []
                chosen = _labelled(tracking, split, seqs, seqmap)
                more, extra["stats"] = _stats_tables(tracking, chosen, against, ref_seqs)
                tables += more
            kind = "tracking"
        layout = f"nested ({subset}/)" if report.nested else "flat (folders directly under the root)"
        console.print(f"KITTI {kind} root [bold]{report.root}[/], layout {layout}", highlight=False)
        for table in tables:
            print_table(table)
        for p in report.problems:  # malformed files on stderr, like every command's errors
            out = err_console if p.severity == "error" else console
            out.print(f"[{_STYLE[p.severity]}]{p.severity}[/]: {escape(f'{p.where()}: {p.message}')}",
                      highlight=False)
        counts = ", ".join(f"{report.count(s)} {s if report.count(s) == 1 else _PLURAL[s]}" for s in _PLURAL)
        verdict = "clean" if report.exit_code == 0 else "problems found"
        console.print(f"{verdict}: {counts}")
        if json_out is not None:
            write_json(json_out, {**report.to_json(), **extra})
    if report.exit_code:
        raise typer.Exit(code=report.exit_code)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
