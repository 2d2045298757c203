"""`dft bench`: every bundled tracker x flow source on a validation split and its hard set, scored with
HOTA (3D and 2D similarity), with tracking speed; `dft demo` runs the embedded version.

Layout of OUT:
- ``data/val`` (embedded only: the synthetic validation root), ``data/hard`` (its hard set);
- ``dets/<dataset>/SSSS.txt`` simulated detections (KITTI results), ``dets/<dataset>_model`` the joint
  model's own detections;
- ``trackers/<dataset>/<key>/data/SSSS.txt`` tracker outputs (TrackEval layout);
- ``results.json`` ``{"val": eval JSON, "hard": eval JSON}`` with 3D similarity, ``results_2d.json`` the
  same in 2D (the official KITTI mode), ``timings.json``, ``results.md``, ``plots/hota_<dataset>_<sim>.png``.

With a KITTI ROOT the chosen split is "val"; ``--dets`` replaces the simulated detections of val (the
hard set's scans are perturbed, so its detections are always simulated from its own labels, or the
model's). Reruns reuse a synthetic root made with the same options and seed, and the hard set resumes.
"""

from __future__ import annotations

import importlib.util
import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dft_bench.detections import SimulatorConfig, write_simulated_detections
from dft_bench.trackers.flow_sources import FlowSource, ModelFlow
from dft_bench.trackers.runner import RunSummary, parse_tracker_key, run_tracker
from dft_data.atomic import write_json, write_text
from dft_data.errors import DftInputError
from dft_data.hardset import HardsetConfig, make_hardset
from dft_data.kitti import TrackingRoot, lidar_boxes_to_labels, resolve_sequences, write_tracking_labels
from dft_data.synth import SynthConfig, synthesize

DATASETS = ("val", "hard")
BASELINE_KEYS = ("ab3dmot", "translation+oracle", "detflowtrack+oracle", "detflowtrack+icp")
MODEL_KEY = "detflowtrack+model"
SIMS = ("3d", "2d")
CLASSES = ("car", "pedestrian")
#: The paper's Table III (KITTI val, car HOTA): AB3DMOT 43.34 -> DetFlowTrack 64.64 on the hard set.
PAPER_HARD_CAR_HOTA = {"ab3dmot": 43.34, "detflowtrack": 64.64}


def _default_synth() -> SynthConfig:
    return SynthConfig(n_seqs=2, n_frames=30, first_seq=16, azimuth_step_deg=0.35)


@dataclass(frozen=True)
class BenchConfig:
    """What the bench runs: the synthetic val (embedded mode), hard set, simulated detections, the
    detection score threshold every tracker uses, similarity modes and classes evaluated."""

    synth: SynthConfig = field(default_factory=_default_synth)
    hardset: HardsetConfig = field(default_factory=HardsetConfig)
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    min_score: float = 0.5
    sims: tuple[str, ...] = SIMS
    classes: tuple[str, ...] = CLASSES
    with_model: bool = True


def full_config() -> BenchConfig:
    """``--full``: five 150-frame sequences at the HDL-64E's azimuth resolution."""
    return BenchConfig(synth=SynthConfig(n_seqs=5, n_frames=150, first_seq=16))


def model_status() -> tuple[Any | None, str]:
    """(the bundled model runner, "") when torch and the weights are there, else (None, why not)."""
    if importlib.util.find_spec("torch") is None:
        return None, "torch is not installed (pip install detflowtrack[model])"
    try:
        from dft_bench.model.api import load_bundled_model

        return load_bundled_model(), ""
    except (ImportError, OSError, DftInputError) as e:
        return None, f"the bundled model could not be loaded: {e}"


@dataclass
class BenchResult:
    """Scores (3D in ``results``, every sim in ``by_sim``), timings and notes of one bench run."""

    out: Path
    results: dict[str, Any]
    by_sim: dict[str, dict[str, Any]]
    timings: dict[str, dict[str, dict[str, float]]]
    sequences: dict[str, list[str]]
    notes: list[str]


def _synth_root(out: Path, cfg: SynthConfig, seed: int) -> Path:
    """The synthetic val root, reused when a complete one with the same options and seed is there."""
    manifest = out / "manifest.json"
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        same = m.get("seed") == seed and m.get("options") == json.loads(json.dumps(cfg.to_dict()))
        if same and set(m.get("sequences", {})) == set(cfg.sequence_names()):
            return out
    return synthesize(out, cfg, seed)


def model_detections(
    root: TrackingRoot,
    out: Path,
    sequences: list[str],
    model: Any,
    advance: Callable[[], None] = lambda: None,
) -> None:
    """The joint model's detections of every scan, written as KITTI result files ``OUT/SSSS.txt``;
    ``advance`` is called once per frame."""
    for seq in sequences:
        calib = root.calib(seq)
        scans = set(root.scan_frames(seq))
        parts = []
        for frame in range(root.num_frames(seq)):
            if frame not in scans:
                continue
            boxes, scores, classes = model.detect(np.array(root.read_scan(seq, frame)))
            advance()
            if len(boxes):
                parts.append(lidar_boxes_to_labels(boxes, calib, list(classes), frames=frame, scores=scores))
        rows = (
            pd.concat(parts, ignore_index=True)
            if parts
            else lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
        )
        write_tracking_labels(out / f"{seq}.txt", rows)


def run_bench(
    out: str | Path,
    root: str | Path | None = None,
    config: BenchConfig | None = None,
    seed: int = 0,
    split: str = "paper",
    seqs: str | None = None,
    dets: str | Path | None = None,
    log: Callable[[str], None] = lambda _: None,
    progress: Any | None = None,
) -> BenchResult:
    """Run the whole table and write OUT (see the module docstring). ``log`` gets one line per stage;
    ``progress`` is an optional rich Progress for the tracking runs."""
    from dft_bench.eval import evaluate

    cfg = config or BenchConfig()
    out = Path(out)
    notes: list[str] = []
    if root is None:
        log(f"synthesising {cfg.synth.n_seqs} sequences x {cfg.synth.n_frames} frames (seed {seed})")
        val_root = _synth_root(out / "data" / "val", cfg.synth, seed)
        val_seqs = cfg.synth.sequence_names()
    else:
        val_root = Path(root)
        tr = TrackingRoot(val_root)
        val_seqs = resolve_sequences(split, seqs, available=[s for s in tr.sequences() if tr.has_labels(s)])
    log(f"hard set of {', '.join(val_seqs)}")
    hard_root = out / "data" / "hard"
    make_hardset(val_root, hard_root, val_seqs, cfg.hardset, seed, progress=False)
    roots = {"val": TrackingRoot(val_root), "hard": TrackingRoot(hard_root)}
    no_scans = [s for s in val_seqs if not roots["val"].has_scans(s)]
    if no_scans:
        notes.append(
            f"no scans for {', '.join(no_scans)}: there the flow-based trackers move boxes by the ego motion "
            "only (or not at all without oxts), and detflowtrack+model is left out"
        )
        log(notes[-1])

    det_dirs: dict[str, Path] = {}
    for name, tr in roots.items():
        if name == "val" and dets is not None:
            det_dirs[name] = Path(dets)
            continue
        det_dirs[name] = out / "dets" / name
        log(f"simulated detections ({name})")
        write_simulated_detections(tr, det_dirs[name], val_seqs, cfg.simulator, seed, ab3dmot=False)

    keys = list(BASELINE_KEYS)
    model = None
    if cfg.with_model and not no_scans:
        model, why = model_status()
        if model is None:
            notes.append(f"{MODEL_KEY} skipped: {why}")
            log(notes[-1])
        else:
            keys.append(MODEL_KEY)

    timings: dict[str, dict[str, dict[str, float]]] = {}
    total_frames = {name: sum(tr.num_frames(s) for s in val_seqs) for name, tr in roots.items()}
    for name, tr in roots.items():
        trk_dir = out / "trackers" / name
        timings[name] = {}
        for key in keys:
            spec = parse_tracker_key(key, cfg.min_score)
            dets_dir = det_dirs[name]
            source: FlowSource | None = None
            if key == MODEL_KEY:
                dets_dir = out / "dets" / f"{name}_model"
                log(f"model detections ({name})")
                if progress is not None:
                    det_task = progress.add_task(f"{name}: model detections", total=total_frames[name])
                    model_detections(tr, dets_dir, val_seqs, model, partial(progress.advance, det_task))
                    progress.remove_task(det_task)
                else:
                    model_detections(tr, dets_dir, val_seqs, model)
                source = ModelFlow(model)
            task = None
            if progress is not None:
                task = progress.add_task(f"{name}: {key}", total=total_frames[name])
            summary: RunSummary = run_tracker(
                tr, dets_dir, trk_dir, spec, val_seqs, source, (progress, task) if task is not None else None
            )
            if task is not None:
                progress.remove_task(task)
            timings[name][key] = {
                "frames": summary.frames,
                "seconds": round(summary.seconds, 6),
                "fps": round(summary.fps, 1),
            }

    by_sim: dict[str, dict[str, Any]] = {}
    for sim in cfg.sims:
        by_sim[sim] = {}
        for name, tr in roots.items():
            log(f"evaluating {name} ({sim})")
            res = evaluate(
                tr.path, out / "trackers" / name, val_seqs, sim=sim, classes=cfg.classes, trackers=keys
            )
            by_sim[sim][name] = res.summary
    primary = cfg.sims[0]
    results = by_sim[primary]
    write_json(out / "results.json", results)
    for sim in cfg.sims[1:]:
        write_json(out / f"results_{sim}.json", by_sim[sim])
    write_json(out / "timings.json", timings)
    seq_info = {"val": val_seqs, "hard": val_seqs}
    bench = BenchResult(out, results, by_sim, timings, seq_info, notes)
    write_plots(bench, cfg)
    write_text(out / "results.md", results_markdown(bench, cfg, seed, root is None))
    return bench


def write_plots(bench: BenchResult, cfg: BenchConfig) -> list[Path]:
    """Per-class HOTA bar plots, one PNG per dataset and similarity: ``plots/hota_<dataset>_<sim>.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dft_data.atomic import atomic_path

    paths = []
    for sim, per_ds in bench.by_sim.items():
        for ds, summary in per_ds.items():
            keys = list(summary)
            x = np.arange(len(cfg.classes))
            width = 0.8 / max(len(keys), 1)
            fig, ax = plt.subplots(figsize=(7, 3.6))
            for k, key in enumerate(keys):
                vals = [summary[key][c]["HOTA"] for c in cfg.classes]
                bars = ax.bar(x + (k - (len(keys) - 1) / 2) * width, vals, width, label=key)
                ax.bar_label(bars, fmt="%.1f", fontsize=7)
            ax.set_xticks(x, cfg.classes)
            ax.set_ylabel("HOTA (%)")
            ax.set_ylim(0, 100)
            ax.set_title(f"HOTA per class, {ds} ({sim} similarity)")
            ax.legend(fontsize=7, loc="upper right")
            fig.tight_layout()
            path = bench.out / "plots" / f"hota_{ds}_{sim}.png"
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None})
            plt.close(fig)
            paths.append(path)
    return paths


def results_markdown(bench: BenchResult, cfg: BenchConfig, seed: int, embedded: bool) -> str:
    """The results as markdown tables: HOTA / DetA / AssA / IDSW per dataset, class and tracker, then
    frames per second."""
    lines = ["# dft bench", ""]
    src = (
        f"embedded synthetic val ({cfg.synth.n_seqs} x {cfg.synth.n_frames} frames, seed {seed})"
        if embedded
        else f"KITTI sequences {', '.join(bench.sequences['val'])}"
    )
    lines += [f"Data: {src} and its hard set; detection score threshold {cfg.min_score}.", ""]
    head = "| tracker | class | HOTA | DetA | AssA | LocA | MOTA | IDSW |"
    for sim, per_ds in bench.by_sim.items():
        for ds, summary in per_ds.items():
            lines += [f"## {ds}, {sim} similarity", "", head, "|---|---|---|---|---|---|---|---|"]
            for key, per_cls in summary.items():
                for c, m in per_cls.items():
                    cells = [f"{m[f]:.2f}" for f in ("HOTA", "DetA", "AssA", "LocA", "MOTA")]
                    lines.append(f"| {key} | {c} | {' | '.join(cells)} | {int(m['IDSW'])} |")
            lines.append("")
    lines += claim_lines(bench)
    lines += ["## Tracking speed (frames/s, tracker step only, no I/O)", "", "| tracker | val | hard |",
              "|---|---|---|"]
    for key in bench.timings["val"]:
        fps = [f"{bench.timings[ds][key]['fps']:.1f}" for ds in DATASETS]
        lines.append(f"| {key} | {' | '.join(fps)} |")
    lines.append("")
    for note in bench.notes:
        lines.append(f"Note: {note}")
    return "\n".join(lines) + "\n"


def claim_lines(bench: BenchResult) -> list[str]:
    """What the car HOTA says about the paper's claim (Table III): from val to the hard set the Kalman
    baseline falls while flow-based association holds."""
    res = bench.results
    if "car" not in res["val"].get("ab3dmot", {}):
        return []
    lines = ["## The paper's claim (car HOTA, val -> hard)", ""]
    for key in res["val"]:
        v, h = res["val"][key]["car"]["HOTA"], res["hard"][key]["car"]["HOTA"]
        lines.append(f"- {key}: {v:.2f} -> {h:.2f} ({h - v:+.2f})")
    p = PAPER_HARD_CAR_HOTA
    lines += ["", f"Paper, KITTI hard set: AB3DMOT {p['ab3dmot']}, DetFlowTrack {p['detflowtrack']}.", ""]
    return lines


def tiny_config() -> BenchConfig:
    """A seconds-long bench (tests and smoke runs): one 12-frame sequence, a coarse lidar."""
    return replace(
        BenchConfig(),
        synth=SynthConfig(n_seqs=1, n_frames=12, first_seq=16, azimuth_step_deg=1.0, n_moving_cars=6,
                          n_parked_cars=4, n_pedestrians=4, n_cyclists=1),
    )
