"""`dft simdets`: simulated detections from labels (the default command), `dft simdets fit` (a detector
model from a real detector's output) and `dft simdets compare` (the realism report). The detection code
loads inside the commands, so that `dft --help` stays light."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import click
import typer
from dft_cli.common import console, input_errors, progress_bar
from dft_cli.options import (
    OverwriteOption,
    SchedulerOption,
    SeqmapOption,
    SeqsOption,
    WorkersOption,
    choose_sequences,
    refuse_inside_inputs,
    sequences_given,
    split_option,
)
from dft_cli.progress import job_progress
from typer.core import TyperGroup

from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_data.kitti.root import TrackingRoot

DEFAULT_COMMAND = "simulate"


class DefaultCommandGroup(TyperGroup):
    """A group that runs :data:`DEFAULT_COMMAND` when the first argument names no subcommand, so that
    ``dft simdets ROOT OUT`` and ``dft simdets fit ...`` both work."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = [DEFAULT_COMMAND, *args]
        return super().parse_args(ctx, args)


simdets_app = typer.Typer(
    cls=DefaultCommandGroup,
    no_args_is_help=True,
    help="Simulated detections (dft simdets ROOT OUT), fitting the simulator (fit), realism report "
    "(compare).",
)


@contextmanager
def _bar(enabled: bool, what: str, total: int) -> Iterator[Callable[[int], None]]:
    with progress_bar(enabled) as bar:
        task = bar.add_task(what, total=total)
        yield lambda n: bar.advance(task, n)


def _sequences(
    tr: TrackingRoot, split: str | None, seqs: str | None, seqmap: Path | None, among: list[str] | None = None
) -> list[str]:
    """The chosen sequences, else every labelled one (having detections, when ``among`` is given)."""
    labelled = [s for s in tr.sequences() if tr.has_labels(s) and (among is None or s in among)]
    if sequences_given(split, seqs, seqmap):
        return choose_sequences(tr, split, seqs, seqmap, available=labelled)
    if not labelled:
        raise DftInputError(tr.path, "no labelled sequence" + ("" if among is None else " with detections"))
    return labelled


def _dets_folder(dets: Path) -> list[str]:
    """The sequences a detection folder holds (any layout); a missing or empty folder is bad input."""
    from dft_bench.detections import detection_sequences

    if not dets.is_dir():
        raise DftInputError(dets, "detection folder missing")
    found = detection_sequences(dets)
    if not found:
        raise DftInputError(dets, "no detection file SSSS.txt (or per-class folders) in the folder")
    return found


def _command(*parts: Any) -> str:
    return " ".join(["dft", "simdets", *(str(p) for p in parts)])


LabelledSplit = split_option("every labelled sequence of ROOT")
WithDetsSplit = split_option("every labelled sequence with detections")
ProgressOpt = Annotated[bool, typer.Option(help="Show a progress bar.")]


@simdets_app.command(DEFAULT_COMMAND)
def simulate(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root with labels (scans optional).")],
    out: Annotated[Path, typer.Argument(help="Output: OUT/SSSS.txt (KITTI results), OUT/ab3dmot/SSSS.txt.")],
    model: Annotated[
        Path | None, typer.Option(help="Detector model JSON (default: the bundled one).")
    ] = None,
    split: LabelledSplit = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same bytes.")] = 0,
    workers: WorkersOption = 1,
    scheduler: SchedulerOption = None,
    overwrite: OverwriteOption = False,
    progress: ProgressOpt = True,
) -> None:
    """Simulate detections from the ground truth with a fitted detector model (the default command; the
    bundled PointRCNN model unless --model). A rerun with the same options resumes; other options (seed,
    model, sequences) are refused unless --overwrite."""
    from dft_bench.detections import bundled_model, load_model, write_simulated_detections
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        tr = TrackingRoot(root)
        sequences = _sequences(tr, split, seqs, seqmap)
        refuse_inside_inputs(out, {"ROOT": root}, "OUT")
        m = load_model(model) if model is not None else bundled_model()
        with job_progress("simulating sequences", progress) as bar:
            paths = write_simulated_detections(tr, out, sequences, m, seed, workers=workers,
                                               scheduler=scheduler, overwrite=overwrite, progress=bar)
    console.print(f"simulated detections of {len(paths)} sequences -> {out}")


@simdets_app.command("fit")
def fit(
    gt_root: Annotated[Path, typer.Argument(help="KITTI tracking root with the ground truth.")],
    dets: Annotated[Path, typer.Argument(help="Real detections: DETS/SSSS.txt or per-class folders.")],
    out: Annotated[Path, typer.Option("--out", help="The model JSON to write.")],
    split: WithDetsSplit = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    progress: ProgressOpt = True,
) -> None:
    """Fit the simulator to a real detector's output matched to the ground truth."""
    from dft_bench.detections import fit_model, save_model
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        tr = TrackingRoot(gt_root)
        sequences = _sequences(tr, split, seqs, seqmap, among=_dets_folder(dets))
        refuse_inside_inputs(out, {"GT_ROOT": gt_root, "DETS": dets})
        command = _command("fit", gt_root, dets, "--out", out, "--seqs", ",".join(sequences))
        with _bar(progress, "matching", len(sequences)) as advance:
            model = fit_model(tr, dets, sequences, command=command, advance=advance)
        save_model(model, out)
    counts = model.provenance["counts"]
    summary = ", ".join(f"{c} {v['true_positives']} TP / {v['false_positives']} FP"
                        for c, v in counts.items())
    console.print(f"fitted on {len(sequences)} sequences ({summary}) -> {out}")


@simdets_app.command("compare")
def compare(
    gt_root: Annotated[Path, typer.Argument(help="KITTI tracking root with the ground truth.")],
    real_dets: Annotated[Path, typer.Argument(help="Real detections (any layout).")],
    sim_dets: Annotated[Path, typer.Argument(help="Simulated detections of the same sequences.")],
    out: Annotated[
        Path, typer.Option("--out", help="Report folder: report.json, report.md, report.png/.pdf.")
    ],
    split: WithDetsSplit = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    progress: ProgressOpt = True,
) -> None:
    """Realism report: detection statistics side by side and the ab3dmot HOTA / DetA / AssA gap (TrackEval
    2D) of simulated against real detections (sequences: those both folders hold)."""
    from dft_bench.simdets_compare import compare as compare_detections
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        tr = TrackingRoot(gt_root)
        both = sorted(set(_dets_folder(real_dets)) & set(_dets_folder(sim_dets)))
        sequences = _sequences(tr, split, seqs, seqmap, among=both)
        refuse_inside_inputs(out, {"GT_ROOT": gt_root, "REAL_DETS": real_dets, "SIM_DETS": sim_dets})
        command = _command("compare", gt_root, real_dets, sim_dets, "--out", out,
                           "--seqs", ",".join(sequences))
        with _bar(progress, "comparing", 4) as advance:
            report = compare_detections(tr, real_dets, sim_dets, out, sequences, command, advance)
    for c, d in report["tracking"]["delta"].items():
        real = report["tracking"]["real"][c]
        console.print(
            f"{c}: real HOTA {real['HOTA']:.2f} DetA {real['DetA']:.2f} AssA {real['AssA']:.2f}; sim - real "
            f"{d['HOTA']:+.2f} / {d['DetA']:+.2f} / {d['AssA']:+.2f}",
        )
    console.print(f"report -> {out / 'report.md'}")


def register(app: typer.Typer) -> None:
    app.add_typer(simdets_app, name="simdets")
