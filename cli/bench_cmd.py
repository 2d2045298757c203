"""`dft bench`: every bundled tracker on val and its two hard sets; `dft demo`: the embedded bench, briefly.

Both write only into ``--out``, never into ROOT or DETS; without ``--out`` into ``dft/bench`` or
``dft/demo`` under the user's cache folder (``$XDG_CACHE_HOME``, else ``~/.cache``), not the current one."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, input_errors, print_table
from dft_cli.options import SeqmapOption, SeqsOption, split_option
from dft_cli.progress import phase_progress
from rich.table import Table

if TYPE_CHECKING:
    from dft_bench.bench import BenchConfig, BenchResult


def default_out(name: str) -> Path:
    """``<cache>/dft/<name>``: where bench and demo write when ``--out`` is not given."""
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "dft" / name


def _summary_table(result: BenchResult) -> Table:
    """Car / pedestrian HOTA on every set (the primary similarity) and frames per second."""
    table = Table(title=f"HOTA (%), {next(iter(result.by_sim))} similarity")
    classes = list(next(iter(next(iter(result.results.values())).values())))
    table.add_column("tracker", no_wrap=True)
    short = {"val": "val", "hard": "hard", "hard_gaussian": "gauss"}
    for ds in result.results:
        for c in classes:
            table.add_column(f"{short.get(ds, ds)} {c[:3]}", justify="right")
    table.add_column("fps", justify="right")
    for key in result.results["val"]:
        cells = [f"{result.results[ds][key][c]['HOTA']:.2f}" for ds in result.results for c in classes]
        fps = result.timings["val"][key]["fps"]
        table.add_row(key, *cells, f"{fps:.1f}" if fps < 10 else f"{fps:.0f}")
    return table


def _print_skipped(result: BenchResult) -> None:
    from dft_bench.bench_report import skipped_groups

    for why, keys in skipped_groups(result.skipped).items():
        console.print(f"n/a (not run): {', '.join(keys)}: {why}", highlight=False)


def _run(
    out: Path,
    root: Path | None,
    config: BenchConfig,
    seed: int,
    split: str | None,
    seqs: str | None,
    dets: Path | None,
    seqmap: Path | None = None,
) -> BenchResult:
    from dft_bench.bench import run_bench

    with input_errors():
        with phase_progress() as bar:
            result = run_bench(
                out, root, config, seed, split, seqs, dets, seqmap=seqmap, progress=bar,
                log=lambda line: console.print(f"[dim]{line}[/]", highlight=False),
            )
    return result


SplitOption = split_option("every labelled sequence of ROOT (the paper's split is --split paper)")
_ROOT_HELP = "KITTI tracking root (default: the embedded synthetic val)."
_SEED_HELP = "Random seed S (world, hard sets S and S+1, detections, bootstrap)."
_OUT_HELP = "Output folder (results, plots); not inside ROOT or DETS. Default: <cache>/dft/bench."
_DETS_HELP = "Detections of val (DETS/SSSS.txt, KITTI results or AB3DMOT csv); default simulated."


def bench(
    root: Annotated[Path | None, typer.Argument(help=_ROOT_HELP)] = None,
    out: Annotated[Path | None, typer.Option(help=_OUT_HELP)] = None,
    full: Annotated[bool, typer.Option(help="A serious run: 5 x 150 frames, full lidar resolution.")] = False,
    dets: Annotated[Path | None, typer.Option(help=_DETS_HELP)] = None,
    split: SplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    seed: Annotated[int, typer.Option(help=_SEED_HELP)] = 0,
    model: Annotated[bool, typer.Option(help="Include detflowtrack+model (needs torch + weights).")] = True,
) -> None:
    """Run every tracker x flow source on val and its two hard sets; write results.json (with 95%
    paired-bootstrap intervals), results.md, plots."""
    from dataclasses import replace

    from dft_bench.bench import BenchConfig, full_config

    out = out or default_out("bench")
    config = replace(full_config() if full else BenchConfig(), with_model=model)
    result = _run(out, root, config, seed, split, seqs, dets, seqmap)
    print_table(_summary_table(result))
    _print_skipped(result)
    where = f"results: {out / 'results.json'}, {out / 'results.md'}, plots: {out / 'plots'}"
    console.print(where)


def demo(
    out: Annotated[
        Path | None, typer.Option(help="Output folder (results, plots). Default: <cache>/dft/demo.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    model: Annotated[bool, typer.Option(help="Include detflowtrack+model (needs torch + weights).")] = True,
) -> None:
    """The embedded benchmark in a few minutes: a synthetic val, its two hard sets, every tracker, HOTA."""
    from dataclasses import replace

    from dft_bench.bench import BenchConfig

    out = out or default_out("demo")
    console.print("dft demo: synthetic KITTI val -> two hard sets -> simulated detections -> trackers -> "
                  "HOTA with 95% intervals")
    result = _run(out, None, replace(BenchConfig(), with_model=model), seed, None, None, None)
    print_table(_summary_table(result))
    res = result.results
    drops = next(iter(result.drops.values()), {})
    for key in ("ab3dmot", "detflowtrack+oracle"):
        if key not in res["val"] or not drops:
            continue
        changes = [f"{ds} {res[ds][key]['car']['HOTA']:.2f} ({d[key]['HOTA']:+.2f} "
                   f"[{d[key]['HOTA_ci'][0]:+.1f}, {d[key]['HOTA_ci'][1]:+.1f}])" for ds, d in drops.items()]
        console.print(f"{key}: car HOTA val {res['val'][key]['car']['HOTA']:.2f} -> {', '.join(changes)}",
                      highlight=False)
    _print_skipped(result)
    if not model:
        console.print("detflowtrack+model left out (--no-model)")
    console.print(f"full tables: {out / 'results.md'}")


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
    app.command("demo")(demo)
