"""`dft eval`: HOTA / CLEAR / Identity (and sAMOTA) of trackers on KITTI tracking, 2D, BEV or 3D IoU."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from dft_cli.common import console, err_console, input_errors
from dft_cli.options import SeqmapOption, SeqsOption, choose_sequences, sequences_given, split_option
from dft_cli.progress import phase_progress

from dft_bench.constants import DEFAULT_METRICS, SIMS
from dft_data.errors import DftInputError

if TYPE_CHECKING:
    from dft_data.kitti.root import TrackingRoot

EvalSplitOption = split_option(
    "the root's evaluate_tracking.seqmap.training, else the labelled sequences with result files"
)


def _names(text: str) -> tuple[str, ...]:
    """A comma / space separated list."""
    return tuple(t for t in text.replace(",", " ").split() if t)


def _labelled_root(gt_root: Path, subset: str) -> TrackingRoot:
    """The ground-truth root; a testing root (``--subset testing``, a ``testing`` folder without labels, or
    a root with only ``testing/``) is refused in one line: it has no labels to score against."""
    from dft_data.kitti.root import TrackingRoot

    if subset not in ("training", "testing"):
        raise DftInputError("--subset", f"must be training or testing, got {subset!r}")
    only_testing = (gt_root / "testing").is_dir() and not (gt_root / "training").is_dir()
    if subset == "testing" or (only_testing and not (gt_root / "label_02").is_dir()):
        raise DftInputError(gt_root, "no ground truth in a testing root; use dft export-kitti")
    root = TrackingRoot(gt_root)
    if root.base.name == "testing" and not any(map(root.has_labels, root.sequences())):
        raise DftInputError(gt_root, "no ground truth in a testing root; use dft export-kitti")
    return root


def eval_command(
    gt_root: Annotated[Path, typer.Argument(help="KITTI tracking root: label_02 (+ calib for bev / 3d).")],
    trackers_dir: Annotated[Path, typer.Argument(
        help="Tracker results: <tracker>/data/SSSS.txt (TrackEval), data/SSSS.txt, SSSS.txt or AB3DMOT's "
        "data_0/SSSS.txt.")],
    split: EvalSplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    allow_missing: Annotated[bool, typer.Option(
        "--allow-missing", help="Count a scored sequence without a result file as empty (else an error).",
    )] = False,
    subset: Annotated[
        str, typer.Option(help="training (labelled) or testing (refused: no labels).")
    ] = "training",
    sim: Annotated[str, typer.Option(help="Similarity: 2d (official KITTI), bev or 3d IoU.")] = "2d",
    classes: Annotated[str, typer.Option(help="Classes: car, pedestrian, cyclist.")] = "car,pedestrian",
    metrics: Annotated[
        str, typer.Option(help="Metric families: hota, clear, identity, samota.")
    ] = ",".join(DEFAULT_METRICS),
    trackers: Annotated[str | None, typer.Option(help="Trackers to score (default: all there).")] = None,
    json_file: Annotated[Path | None, typer.Option("--json", help="Write the SPEC JSON here.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write CSV tables, PNG plots and report.md here.")] = None,
    distractor_iou: Annotated[
        float | None, typer.Option(help="Distractor match threshold (default 0.5 in 2d, 0.25 in bev / 3d).")
    ] = None,
    clear_iou: Annotated[float, typer.Option(help="CLEAR / Identity match threshold.")] = 0.5,
    samota_protocol: Annotated[
        str, typer.Option(help="sAMOTA protocol: ab3dmot (AB3DMOT's evaluate.py) or dft (docs/eval.md).")
    ] = "ab3dmot",
    samota_sim: Annotated[
        str, typer.Option(help="sAMOTA overlap: 3d (camera-frame 3D IoU) or 2d (image boxes).")
    ] = "3d",
    samota_iou: Annotated[
        float | None, typer.Option(help="sAMOTA match threshold (default: 0.25 in 3d, 0.5 in 2d).")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Score every tracker in TRACKERS_DIR against the ground truth in GT_ROOT, side by side.

    The sequences scored are TrackEval's: --seqs, --seqmap or --split when given, else the root's
    evaluate_tracking.seqmap.training (TrackEval's default), else the labelled sequences that have result
    files. A scored sequence without a result file is an error unless --allow-missing."""
    from dft_cli.eval_tables import print_summary, print_warnings

    from dft_bench.eval.config import EvalConfig
    from dft_bench.eval.report import write_reports, write_summary_json
    from dft_bench.eval.runner import evaluate

    with input_errors():
        root = _labelled_root(gt_root, subset)
        if sim not in SIMS:
            raise DftInputError("--sim", f"must be one of {', '.join(SIMS)}, got {sim!r}")
        try:
            cfg = EvalConfig(
                sim=sim,
                classes=tuple(c.lower() for c in _names(classes)),
                metrics=tuple(m.lower() for m in _names(metrics)),
                distractor_iou=distractor_iou,
                clear_iou=clear_iou,
                samota_protocol=samota_protocol.lower(),
                samota_sim=samota_sim.lower(),
                samota_iou=samota_iou,
            )
        except ValueError as e:
            raise DftInputError("options", str(e)) from None
        sequences = None
        if sequences_given(split, seqs, seqmap):
            labelled = [s for s in root.sequences() if root.has_labels(s)]
            sequences = choose_sequences(root, split, seqs, seqmap, available=labelled)
        chosen = list(_names(trackers)) if trackers else None
        with phase_progress(progress) as bar:
            result = evaluate(gt_root, trackers_dir, sequences, trackers=chosen, config=cfg, progress=bar,
                              allow_missing=allow_missing)
        if json_file is not None:
            write_summary_json(result, json_file)
        if out is not None:
            write_reports(result, out)
    err_console.print(result.scope, highlight=False)
    print_warnings(result, err_console)
    print_summary(result, console)


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
