"""`dft train` and `dft model-eval`: the joint detection + scene-flow model (needs the `model` extra)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import typer
from dft_cli.common import console, input_errors, progress_bar
from dft_cli.options import SeqmapOption, SeqsOption, choose_sequences, sequences_given, split_option
from dft_cli.progress import TrainBar

from dft_data.errors import DftInputError

ModelSplitOption = split_option("the val sequences of the weights' run config")


def _require_torch() -> None:
    if importlib.util.find_spec("torch") is None:
        raise DftInputError("torch", "the model needs PyTorch: pip install detflowtrack[model]")


def train_cmd(
    config: Path = typer.Option(..., "--config", help="Run config JSON (model + train sections)."),
    out: Path = typer.Option(..., "--out", help="Run folder: config, checkpoints, history, weights."),
    stop_after: int = typer.Option(0, "--stop-after", help="End after N new steps (0: run to the end)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train the joint model on (augmented) frame pairs of a KITTI tracking root; resumes a stopped run."""
    with input_errors():
        _require_torch()
        from dft_bench.model.config import read_config
        from dft_bench.model.train import source_from_config, train

        cfg = read_config(config)
        source = source_from_config(cfg, config.resolve().parent)
        with TrainBar(progress) as bar:
            result = train(cfg, out, source, progress=bar.progress, stop_after=stop_after or None,
                           on_step=bar.on_step)
        last = result.history[-1] if len(result.history) else None
        summary = (
            ""
            if last is None
            else f"; last loss total {last[0]:.4f} seg {last[1]:.4f} box {last[2]:.4f} flow {last[3]:.4f}"
        )
        console.print(f"{result.steps_run} steps run in {out}{summary}")


def model_eval_cmd(
    root: Path = typer.Argument(..., help="KITTI tracking root to score on."),
    weights: Path = typer.Option(None, "--weights", help="weights.pt of `dft train` (default: bundled)."),
    config: Path = typer.Option(None, "--config", help="The config JSON of those weights."),
    split: ModelSplitOption = None,
    seqs: SeqsOption = None,
    seqmap: SeqmapOption = None,
    max_pairs: int = typer.Option(0, "--max-pairs", help="Score every k-th pair to keep at most N (0: all)."),
    icp: bool = typer.Option(True, "--icp/--no-icp", help="Also score the icp flow source."),
    json_out: Path = typer.Option(None, "--json", help="Write the scores as JSON."),
) -> None:
    """In-box flow EPE3D (beside the icp flow source) and detection AP of the model on frame pairs."""
    with input_errors():
        _require_torch()
        from dft_bench.model.api import load_bundled_model, load_model
        from dft_bench.model.data import RootPairs
        from dft_bench.model.evaluate import evaluate_pairs
        from dft_bench.model.train import validation_sequences
        from dft_bench.trackers import IcpFlow
        from dft_data.atomic import write_json
        from dft_data.kitti.root import TrackingRoot

        if (weights is None) != (config is None):
            raise DftInputError("--weights", "give --weights and --config together (or neither: bundled)")
        runner = load_bundled_model() if weights is None else load_model(weights, config)
        tr = TrackingRoot(root)
        if sequences_given(split, seqs, seqmap):
            chosen = choose_sequences(tr, split, seqs, seqmap)
        else:
            if runner.run_config is None:
                raise DftInputError("--seqs", "give --split, --seqs or --seqmap: the model has no run config")
            chosen = validation_sequences(runner.run_config, tr)
        pairs = RootPairs(tr, chosen, runner.cfg)
        if len(pairs) == 0:
            raise DftInputError(root, f"no frame pairs with scans in sequences {', '.join(chosen)}")
        step = max(1, -(-len(pairs) // max_pairs)) if max_pairs else 1
        chosen_pairs = range(0, len(pairs), step)
        with progress_bar() as bar:
            task = bar.add_task("evaluate", total=len(chosen_pairs))
            scores = evaluate_pairs(runner, pairs, chosen_pairs, icp=IcpFlow() if icp else None,
                                    progress=lambda done, _: bar.update(task, completed=done))
        result = {"root": str(root), "sequences": chosen, **scores.to_dict()}
        if json_out is not None:
            write_json(json_out, result)
        console.print_json(json.dumps(result))


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("model-eval")(model_eval_cmd)
