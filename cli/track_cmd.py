"""`dft track`: run a bundled tracker on detections."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, input_errors
from dft_cli.options import SeqmapOption, SeqsOption, choose_sequences, sequences_given, split_option
from dft_cli.progress import job_progress

from dft_bench.constants import FLOW_SOURCES, TRACKERS
from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_bench.trackers.runner import TrackerSpec

TrackSplitOption = split_option("every sequence of ROOT that has a detection file in DETS")


def track(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root (calib; scans for flow trackers).")],
    dets: Annotated[Path, typer.Argument(help="Detections: DETS/SSSS.txt, KITTI results or AB3DMOT csv.")],
    out: Annotated[Path, typer.Argument(help="Output: OUT/<tracker>/data/SSSS.txt (TrackEval layout).")],
    tracker: Annotated[
        str, typer.Option(help=f"Tracker: {', '.join(TRACKERS)} (a key such as ab3dmot@updated works too).")
    ] = "ab3dmot",
    flow: Annotated[
        str | None, typer.Option(help=f"Flow source (flow trackers need one): {', '.join(FLOW_SOURCES)}.")
    ] = None,
    report: Annotated[
        str,
        typer.Option(
            help="ab3dmot only: report 'all' live tracks, coasting ones included (AB3DMOT), or only those "
            "'updated' this frame (key ab3dmot@updated)."
        ),
    ] = "all",
    split: TrackSplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    min_score: Annotated[
        float | None,
        typer.Option(
            help="Drop detections scoring below this. Default: none dropped for ab3dmot (as AB3DMOT), "
            "0 for the flow trackers."
        ),
    ] = None,
    subset: Annotated[
        str, typer.Option(help="The root's subset: training, or testing (no labels; then dft export-kitti).")
    ] = "training",
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Track every frame of the chosen sequences online and write KITTI result files.

    Without --split / --seqs / --seqmap: every sequence of ROOT that has a detection file in DETS.
    """
    from dft_bench.detections import has_sequence_detections
    from dft_bench.trackers.runner import run_tracker
    from dft_data.kitti.root import TrackingRoot

    with input_errors():
        spec = _spec(tracker, flow, report, min_score)
        if subset not in ("training", "testing"):
            raise DftInputError("--subset", f"must be training or testing, got {subset!r}")
        tr = TrackingRoot(root, subset=subset)
        if not dets.is_dir():
            raise DftInputError(dets, "detection folder missing")
        if sequences_given(split, seqs, seqmap):
            sequences = choose_sequences(tr, split, seqs, seqmap)
        else:
            sequences = [s for s in tr.sequences() if has_sequence_detections(dets, s)]
            if not sequences:
                raise DftInputError(dets, "no detection file SSSS.txt for any sequence of the root")
        if spec.flow is not None:
            for s in sequences:
                if not tr.scan_frames(s):
                    raise DftInputError(
                        tr.velodyne_dir(s), f"no scans: {spec.key} needs the point clouds of sequence {s}"
                    )
        with job_progress(spec.key, progress) as bar:
            summary = run_tracker(tr, dets, out, spec, sequences, progress=bar)
    console.print(
        f"{spec.key}: {len(sequences)} sequences, {summary.frames} frames, "
        f"{summary.fps:.0f} frames/s (tracking only) -> {summary.out_dir / 'data'}",
    )


def _spec(tracker: str, flow: str | None, report: str, min_score: float | None) -> TrackerSpec:
    """The tracker spec of the options (``--tracker`` may be a whole key such as ``ab3dmot@updated``);
    bad combinations become one DftInputError line."""
    from dft_bench.trackers.runner import TrackerSpec

    base, _, variant = tracker.partition("@")
    name, _, key_flow = base.partition("+")
    try:
        if flow is not None and key_flow and flow != key_flow:
            raise ValueError(f"--flow {flow} contradicts the tracker key {tracker}")
        if report not in ("all", "updated"):
            raise ValueError(f"unknown --report {report!r} (all, updated)")
        if report == "updated" and name != "ab3dmot":
            raise ValueError(f"--report is an ab3dmot option, {name} has none")
        variant = "updated" if report == "updated" else (variant or None)
        return TrackerSpec(name, flow or key_flow or None, min_score, variant)
    except ValueError as e:
        raise DftInputError("--tracker/--flow/--report", str(e)) from None


def register(app: typer.Typer) -> None:
    app.command("track")(track)
