"""`dft track`: run a bundled tracker on detections; `dft simdets`: simulated detections from labels."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dft_bench.detections import SimulatorConfig, has_sequence_detections, write_simulated_detections
from dft_bench.trackers.flow_sources import FLOW_SOURCES
from dft_bench.trackers.runner import TRACKERS, TrackerSpec, run_tracker
from dft_data.errors import DftInputError
from dft_data.kitti import TrackingRoot, resolve_sequences


def _progress(enabled: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=console, transient=True, disable=not (enabled and console.is_terminal),
    )


def track(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root (calib; scans for flow trackers).")],
    dets: Annotated[Path, typer.Argument(help="Detections: DETS/SSSS.txt, KITTI results or AB3DMOT csv.")],
    out: Annotated[Path, typer.Argument(help="Output: OUT/<tracker>/data/SSSS.txt (TrackEval layout).")],
    tracker: Annotated[str, typer.Option(help=f"Tracker: {', '.join(TRACKERS)}.")] = "ab3dmot",
    flow: Annotated[
        str | None, typer.Option(help=f"Flow of the flow trackers: {', '.join(FLOW_SOURCES)} (oracle).")
    ] = None,
    split: Annotated[str | None, typer.Option(help="Named split (paper, ab3dmot, all).")] = None,
    seqs: Annotated[str | None, typer.Option(help="Sequences, e.g. '16,17' (overrides --split).")] = None,
    min_score: Annotated[float, typer.Option(help="Drop detections scoring below this.")] = 0.0,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Track every frame of the chosen sequences online and write KITTI result files.

    Without --split / --seqs: every sequence of ROOT that has a detection file in DETS.
    """
    with input_errors():
        if tracker in ("translation", "detflowtrack") and flow is None:
            flow = "oracle"
        try:
            spec = TrackerSpec(tracker, flow, min_score)
        except ValueError as e:
            raise DftInputError("--tracker/--flow", str(e)) from None
        tr = TrackingRoot(root)
        if not dets.is_dir():
            raise DftInputError(dets, "detection folder missing")
        if split is None and seqs is None:
            sequences = [s for s in tr.sequences() if has_sequence_detections(dets, s)]
            if not sequences:
                raise DftInputError(dets, "no detection file SSSS.txt for any sequence of the root")
        else:
            sequences = resolve_sequences(split, seqs, available=tr.sequences())
        total = sum(tr.num_frames(s) for s in sequences)
        with _progress(progress) as bar:
            task = bar.add_task(spec.key, total=total)
            summary = run_tracker(tr, dets, out, spec, sequences, progress=(bar, task))
    console.print(
        f"{spec.key}: {len(sequences)} sequences, {summary.frames} frames, "
        f"{summary.fps:.0f} frames/s (tracking only) -> {summary.out_dir / 'data'}",
        soft_wrap=True,
    )


def simdets(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root with labels (scans optional).")],
    out: Annotated[Path, typer.Argument(help="Output: OUT/SSSS.txt (KITTI results), OUT/ab3dmot/SSSS.txt.")],
    split: Annotated[str | None, typer.Option(help="Named split (paper, ab3dmot, all).")] = None,
    seqs: Annotated[str | None, typer.Option(help="Sequences, e.g. '16,17' (overrides --split).")] = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same bytes.")] = 0,
) -> None:
    """Simulate PointRCNN-like detections from the ground truth (default: every labelled sequence)."""
    with input_errors():
        tr = TrackingRoot(root)
        labelled = [s for s in tr.sequences() if tr.has_labels(s)]
        sequences = resolve_sequences(split, seqs, available=labelled) if (split or seqs) else labelled
        if not sequences:
            raise DftInputError(root, "no labelled sequence")
        paths = write_simulated_detections(tr, out, sequences, SimulatorConfig(), seed)
    console.print(f"simulated detections of {len(paths)} sequences -> {out}")


def register(app: typer.Typer) -> None:
    app.command("track")(track)
    app.command("simdets")(simdets)
