"""`dft flow`, `dft flow-check`, `dft flow-show`: flow labels from tracklets, their quality, pictures."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import pandas as pd
import typer
from dft_cli.common import console, input_errors, print_table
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
from rich.table import Table

from dft_data.errors import DftInputError
from dft_data.flow.constants import DEFAULT_BOX_MARGIN, METHODS

if TYPE_CHECKING:
    from dft_data.flow.check import CheckResult
    from dft_data.flow.pipeline import FlowConfig
    from dft_data.kitti.root import TrackingRoot


def _config(method: str, classes: str | None, box_margin: float, stride: int, clearance: float) -> FlowConfig:
    from dft_data.flow.pipeline import FlowConfig

    if method not in METHODS:
        raise DftInputError("--method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    try:
        chosen = tuple(classes.split(",")) if classes else FlowConfig().classes
        return FlowConfig(method=method, classes=chosen, box_margin=box_margin, stride=stride,  # type: ignore[arg-type]
                          ground_clearance=clearance)
    except ValueError as e:
        raise DftInputError("options", str(e)) from None


def flow(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root: scans, labels (oxts for ego motion).")],
    out: Annotated[Path, typer.Argument(help="Output folder: OUT/SSSS/FFFFFF.npz and OUT/manifest.json.")],
    split: SplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    method: Annotated[
        str, typer.Option(help="transformation (the paper's) or translation (PointTrackNet's).")
    ] = "transformation",
    workers: WorkersOption = 1,
    classes: Annotated[
        str | None, typer.Option(help="Types labelled, e.g. 'Car,Pedestrian' (default: all but DontCare).")
    ] = None,
    box_margin: Annotated[
        float, typer.Option(help="Grows box length and width (m each side, not height) for point membership.")
    ] = DEFAULT_BOX_MARGIN,
    stride: Annotated[int, typer.Option(min=1, help="Pairs (t-K, t).")] = 1,
    ground_clearance: Annotated[
        float, typer.Option(help="Points lower than this (m) above a box's bottom get valid False (0: off).")
    ] = 0.0,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Scene-flow labels of every frame pair from the tracklets (resumable; same bytes on any workers).

    Without --split / --seqs / --seqmap: every sequence of ROOT.
    """
    from dft_data.flow.pipeline import run_flow
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        config = _config(method, classes, box_margin, stride, ground_clearance)
        refuse_inside_inputs(out, {"ROOT": root}, "OUT")
        tr = TrackingRoot(root)
        sequences = choose_sequences(tr, split, seqs, seqmap)
        with job_progress("flow", progress) as bar:
            manifest = run_flow(tr, out, config, sequences=sequences, workers=workers, scheduler=scheduler,
                                overwrite=overwrite, progress=bar)
    table = Table(title=f"flow labels {out} ({config.method}, margin {config.box_margin} m, stride {stride})")
    columns = ("seq", "ego motion", "pairs", "skipped", "points", "valid %", "object pts", "object valid %")
    for c in columns:
        table.add_column(c, justify="left" if c == "seq" else "right")
    for seq, e in manifest["sequences"].items():
        c = e["counts"]
        table.add_row(
            seq, "oxts" if e["ego_known"] else "unknown", str(e["pairs"]), str(len(e["skipped"])),
            str(c["points"]), f"{100 * c['valid'] / max(c['points'], 1):.1f}", str(c["object_points"]),
            f"{100 * c['object_valid'] / max(c['object_points'], 1):.1f}",
        )
    print_table(table)
    for s in manifest["skipped_pairs"]:
        console.print(f"skipped {s['seq']} {s['frame']:06d} -> {s['frame_to']:06d}: {s['reason']}")


def _table(df: pd.DataFrame, title: str) -> Table:
    table = Table(title=title)
    for c in df.columns:
        table.add_column(str(c), justify="right" if pd.api.types.is_numeric_dtype(df[c]) else "left")
    for row in df.itertuples(index=False):
        table.add_row(*(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row))
    return table


def _write_check(result: CheckResult, out: Path) -> list[Path]:
    from dft_data.atomic import write_text
    from dft_data.flow.plots import plot_error_vs_yaw

    paths = [out / "flow_check_metrics.csv", out / "flow_check_objects.csv"]
    write_text(paths[0], result.metrics.to_csv(index=False, float_format="%.6g"))
    write_text(paths[1], result.objects.to_csv(index=False, float_format="%.6g"))
    return paths + plot_error_vs_yaw(result, out / "flow_check_yaw")


def flow_check(
    root: Annotated[Path, typer.Argument(help="The KITTI tracking root the labels were made from.")],
    flow_dirs: Annotated[list[Path], typer.Argument(help="One or more `dft flow` output folders.")],
    compare: Annotated[
        bool, typer.Option(help="Also check the other method, computed with the same options.")
    ] = False,
    split: SplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    out: Annotated[Path | None, typer.Option(
        help="Folder for flow_check_{metrics,objects}.csv and flow_check_yaw.{pdf,png} (default: print the "
        "tables only, write nothing); not inside ROOT or a FLOW_DIR.",
    )] = None,
    plots: Annotated[Path | None, typer.Option(
        help="Also write BEV figures (PDF + PNG) of the first pairs here; not inside ROOT or a FLOW_DIR.",
    )] = None,
    plot_pairs: Annotated[int, typer.Option(min=1, help="How many pairs --plots draws.")] = 3,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Label quality: EPE3D / AccStrict / AccRelax / outliers against simulator truth (sim_flow), and per
    object the nearest-neighbour residual of p + flow against frame t's in-box points, as tables; with
    --out also as CSVs and a figure. Without --split / --seqs / --seqmap: every sequence in the FLOW_DIRs."""
    from dft_data.flow.check import check_flow, summarise_objects
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        names = ["FLOW_DIR"] if len(flow_dirs) == 1 else [f"FLOW_DIR {i + 1}" for i in range(len(flow_dirs))]
        inputs = {"ROOT": root, **dict(zip(names, flow_dirs, strict=True))}
        for option, folder in (("--out", out), ("--plots", plots)):
            if folder is not None:
                refuse_inside_inputs(folder, inputs, option)
        tr = TrackingRoot(root)
        chosen = sequences_given(split, seqs, seqmap)
        sequences = choose_sequences(tr, split, seqs, seqmap) if chosen else None
        with job_progress("flow-check", progress) as bar:
            result = check_flow(tr, flow_dirs, compare=compare, sequences=sequences, progress=bar)
        paths = _write_check(result, out) if out is not None else []
        if plots is not None:
            paths += _plot_first_pairs(tr, flow_dirs[0], plots, plot_pairs)
    if result.has_truth:
        print_table(_table(result.metrics, "flow labels against simulator truth (valid points)"))
    else:
        console.print("no simulator truth (ROOT/training/sim_flow): object residuals only")
    print_table(_table(summarise_objects(result.objects), "per object: NN residual of p + flow to frame t"))
    for p in paths:
        console.print(f"wrote {p}")
    if out is None:
        console.print("no files written: --out DIR writes the CSVs and the error-vs-yaw figure")


def _plot_first_pairs(root: TrackingRoot, flow_dir: Path, out: Path, count: int) -> list[Path]:
    from dft_data.flow.pairs import load_pair
    from dft_data.flow.pipeline import read_manifest
    from dft_data.flow.plots import plot_pair_bev

    manifest = read_manifest(flow_dir) or {}
    stride = int(manifest.get("options", {}).get("stride", 1))
    written: list[Path] = []
    for npz in sorted(flow_dir.glob("[0-9]" * 4 + "/" + "[0-9]" * 6 + ".npz"))[:count]:
        seq, frame = npz.parent.name, int(npz.stem)
        pair = load_pair(root, seq, frame, flow_dir=flow_dir, stride=stride)
        title = f"{flow_dir.name}: sequence {seq} frames {frame} -> {frame + stride}"
        written += plot_pair_bev(pair, out / f"{seq}_{frame:06d}_bev", title=title)
    return written


def flow_show(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root.")],
    seq: Annotated[str, typer.Argument(help="Sequence, e.g. 0 or 0016.")],
    frame: Annotated[int, typer.Argument(help="Frame t-1 of the pair.")],
    out: Annotated[Path, typer.Option(
        help="Folder for SSSS_FFFFFF_bev.pdf / .png and SSSS_FFFFFF.ply (required; not inside ROOT or "
        "--flow-dir).",
    )],
    flow_dir: Annotated[Path | None, typer.Option(help="Read the labels from this `dft flow` OUT.")] = None,
    method: Annotated[str, typer.Option(help="Without --flow-dir: transformation or translation.")] = (
        "transformation"
    ),
    stride: Annotated[int, typer.Option(min=1, help="Pair (t-K, t).")] = 1,
    extent: Annotated[
        float | None, typer.Option(help="Half width of the whole view (m; default: boxes + 5 m, <= 40 m).")
    ] = None,
) -> None:
    """A BEV figure of a pair (PDF + PNG: flow coloured by object type, a zoom on the busiest moving object)
    and a PLY coloured by flow magnitude."""
    from dft_data.flow.pairs import load_pair
    from dft_data.flow.plots import plot_pair_bev
    from dft_data.flow.ply import write_pair_ply
    from dft_data.kitti.splits import normalise_sequence

    with input_errors():
        if method not in METHODS:
            raise DftInputError("--method", f"must be one of {', '.join(METHODS)}, got {method!r}")
        refuse_inside_inputs(out, {"ROOT": root, "--flow-dir": flow_dir})
        s = normalise_sequence(seq)
        pair = load_pair(root, s, frame, flow_dir=flow_dir, stride=stride, method=method)  # type: ignore[arg-type]
        ply = out / f"{s}_{frame:06d}.ply"
        paths = plot_pair_bev(pair, out / f"{s}_{frame:06d}_bev", extent_m=extent,
                              title=f"sequence {s} frames {frame} -> {frame + stride}")
        write_pair_ply(ply, pair)
    for p in [*paths, ply]:
        console.print(f"wrote {p}")


def register(app: typer.Typer) -> None:
    app.command("flow")(flow)
    app.command("flow-check")(flow_check)
    app.command("flow-show")(flow_show)
