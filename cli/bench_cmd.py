"""`dft bench`: every bundled tracker on val and its hard set; `dft demo`: the embedded bench, briefly."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from dft_bench.bench import BenchConfig, BenchResult, full_config, run_bench


def _summary_table(result: BenchResult) -> Table:
    """Car / pedestrian HOTA on val and hard (the primary similarity) and frames per second."""
    table = Table(title=f"HOTA (%), {next(iter(result.by_sim))} similarity")
    classes = list(next(iter(next(iter(result.results.values())).values())))
    table.add_column("tracker", no_wrap=True)
    for ds in result.results:
        for c in classes:
            table.add_column(f"{ds} {c}", justify="right")
    table.add_column("frames/s", justify="right")
    for key in result.results["val"]:
        cells = [f"{result.results[ds][key][c]['HOTA']:.2f}" for ds in result.results for c in classes]
        table.add_row(key, *cells, f"{result.timings['val'][key]['fps']:.0f}")
    return table


def _run(
    out: Path,
    root: Path | None,
    config: BenchConfig,
    seed: int,
    split: str,
    seqs: str | None,
    dets: Path | None,
) -> BenchResult:
    with input_errors():
        bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console,
                       transient=True, disable=not console.is_terminal)
        with bar:
            result = run_bench(
                out, root, config, seed, split, seqs, dets,
                log=lambda line: console.print(f"[dim]{line}[/]", highlight=False), progress=bar,
            )
    return result


_ROOT_HELP = "KITTI tracking root (default: the embedded synthetic val)."
_DETS_HELP = "Detections of val (DETS/SSSS.txt, KITTI results or AB3DMOT csv); default simulated."


def bench(
    root: Annotated[Path | None, typer.Argument(help=_ROOT_HELP)] = None,
    out: Annotated[Path, typer.Option(help="Output folder (results, plots).")] = Path("bench"),
    full: Annotated[bool, typer.Option(help="A serious run: 5 x 150 frames, full lidar resolution.")] = False,
    dets: Annotated[Path | None, typer.Option(help=_DETS_HELP)] = None,
    split: Annotated[str, typer.Option(help="With ROOT: the named split evaluated.")] = "paper",
    seqs: Annotated[str | None, typer.Option(help="With ROOT: sequences, e.g. '16,17'.")] = None,
    seed: Annotated[int, typer.Option(help="Random seed (synthetic world, hard set, detections).")] = 0,
    model: Annotated[bool, typer.Option(help="Include detflowtrack+model (needs torch + weights).")] = True,
) -> None:
    """Run every tracker x flow source on val and on its hard set; write results.json / results.md / plots."""
    config = replace(full_config() if full else BenchConfig(), with_model=model)
    result = _run(out, root, config, seed, split, seqs, dets)
    console.print(_summary_table(result))
    for note in result.notes:
        console.print(f"note: {note}", highlight=False, soft_wrap=True)
    where = f"results: {out / 'results.json'}, {out / 'results.md'}, plots: {out / 'plots'}"
    console.print(where, soft_wrap=True)


def demo(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("dft-demo"),
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    model: Annotated[bool, typer.Option(help="Include detflowtrack+model (needs torch + weights).")] = True,
) -> None:
    """The embedded benchmark in a few minutes: a synthetic val, its hard set, every tracker, HOTA."""
    console.print("dft demo: synthetic KITTI val -> hard set -> simulated detections -> trackers -> HOTA")
    result = _run(out, None, replace(BenchConfig(), with_model=model), seed, "paper", None, None)
    console.print(_summary_table(result))
    res = result.results
    if "ab3dmot" in res["val"] and "detflowtrack+oracle" in res["val"]:
        for key in ("ab3dmot", "detflowtrack+oracle"):
            v, h = res["val"][key]["car"]["HOTA"], res["hard"][key]["car"]["HOTA"]
            console.print(f"{key}: car HOTA val {v:.2f} -> hard {h:.2f} ({h - v:+.2f})")
    for note in result.notes:
        console.print(f"note: {note}", highlight=False, soft_wrap=True)
    if not model:
        console.print("detflowtrack+model left out (--no-model)")
    console.print(f"full tables: {out / 'results.md'}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
    app.command("demo")(demo)
