"""`dft bench`: every bundled tracker x flow source on a validation split and its two hard sets, scored
with HOTA (3D and 2D similarity) and paired-bootstrap intervals, with tracking speed; `dft demo` runs the
embedded version. See docs/bench.md.

Sets (``DATASETS``): ``val``; ``hard``, the paper's text (uniform: 0-0.5 m, 0-20 deg, ``dft hardset ROOT
OUT --seed S``); ``hard_gaussian``, the authors' released code (sigma 0.5 m and 10 deg, unclipped,
``dft hardset ROOT OUT --dist gaussian --seed S+1``). Both are made from val's root.

Layout of OUT:
- ``data/val`` (embedded only: the synthetic validation root), ``data/hard``, ``data/hard_gaussian``;
- ``dets/<dataset>/SSSS.txt`` simulated detections (KITTI results), ``dets/<dataset>_model`` the joint
  model's own detections;
- ``trackers/<dataset>/<key>/data/SSSS.txt`` tracker outputs (TrackEval layout);
- ``results.json`` ``{dataset: eval JSON}`` with 3D similarity, each HOTA / DetA / AssA followed by its
  ``*_ci`` interval; ``results_2d.json`` the same in 2D (the official KITTI mode); ``bootstrap.json``
  (units, resamples, differences to ab3dmot); ``timings.json``; ``results.md``;
  ``plots/hota_<dataset>_<sim>.png``.

With a KITTI ROOT the chosen split is "val"; ``--dets`` replaces the simulated detections of val (the
hard sets' scans are perturbed, so their detections are always simulated from their own labels, or the
model's). A root without scans runs ab3dmot only: the flow-based trackers need the points. Reruns reuse
a synthetic root made with the same options and seed, and the hard sets resume.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dft_bench.bench_report import results_markdown, write_plots
from dft_bench.detections import DetectorModel, write_simulated_detections
from dft_bench.eval import EvalConfig, evaluate
from dft_bench.eval.bootstrap import (
    CI_FIELDS,
    BootstrapConfig,
    UnitCounts,
    paired_intervals,
    percentile_interval,
    resample_weights,
    unit_counts,
)
from dft_bench.eval.runner import PhaseProgress, evaluate_units
from dft_bench.records import FlowSource
from dft_bench.trackers.flow_sources import ModelFlow
from dft_bench.trackers.runner import RunSummary, parse_tracker_key, run_tracker
from dft_data.atomic import is_within, write_json, write_text
from dft_data.errors import DftInputError
from dft_data.hardset import HardsetConfig, make_hardset
from dft_data.kitti import TrackingRoot, lidar_boxes_to_labels, resolve_sequences, write_tracking_labels
from dft_data.synth import SynthConfig, synthesize
from dft_data.synth.writer import finished_root

DATASETS = ("val", "hard", "hard_gaussian")
#: The hard sets' seeds are ``--seed`` plus these.
HARD_SEED_OFFSETS = {"hard": 0, "hard_gaussian": 1}
BASELINE = "ab3dmot"
BASELINE_KEYS = (BASELINE, "translation+oracle", "detflowtrack+oracle", "detflowtrack+icp")
MODEL_KEY = "detflowtrack+model"
SIMS = ("3d", "2d")
CLASSES = ("car", "pedestrian")
#: The bootstrap's stream: ``numpy.random.default_rng([seed, BOOTSTRAP_STREAM])``.
BOOTSTRAP_STREAM = 0xB007


def _default_synth() -> SynthConfig:
    # ten sequences: KITTI-like counts vary a lot between sequences, and ten make the bootstrap's units
    # sequences (BootstrapConfig.min_sequences); 180 frames with about 5 objects a frame
    return SynthConfig(n_seqs=10, n_frames=18, first_seq=16, azimuth_step_deg=0.35)


def _gaussian_hardset() -> HardsetConfig:
    return HardsetConfig(dist="gaussian", sigma_trans=0.5, sigma_yaw_deg=10.0, clip_sigmas=None)


@dataclass(frozen=True)
class BenchConfig:
    """What the bench runs: the synthetic val (embedded mode), the two hard sets, the detector model the
    detections are simulated from (None: the bundled fitted one), the detection score threshold every
    tracker uses (None: none, every detection reaches every tracker, AB3DMOT's published rule),
    similarity modes, classes and the bootstrap."""

    synth: SynthConfig = field(default_factory=_default_synth)
    hardset: HardsetConfig = field(default_factory=HardsetConfig)
    hardset_gaussian: HardsetConfig = field(default_factory=_gaussian_hardset)
    detector: DetectorModel | None = None
    min_score: float | None = None
    sims: tuple[str, ...] = SIMS
    classes: tuple[str, ...] = CLASSES
    with_model: bool = True
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)

    def hard_configs(self) -> dict[str, HardsetConfig]:
        return {"hard": self.hardset, "hard_gaussian": self.hardset_gaussian}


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
    """One bench run. ``results`` the primary similarity's scores, ``by_sim`` every similarity's
    (``{sim: {dataset: {tracker: {class: fields}}}}``, intervals included); ``differences``
    ``{sim: {dataset: {tracker: {class: {"HOTA": d, "HOTA_ci": [lo, hi], ...}}}}}`` to ab3dmot;
    ``drops`` ``{sim: {hard set: {tracker: {"HOTA": d, "HOTA_ci": [..]}}}}`` car HOTA hard minus val;
    ``units`` the bootstrap's unit names; ``skipped`` trackers not run and why; ``hard_seeds`` each hard
    set's seed; ``baseline`` the tracker the differences are to."""

    out: Path
    results: dict[str, Any]
    by_sim: dict[str, dict[str, Any]]
    differences: dict[str, dict[str, Any]]
    drops: dict[str, dict[str, Any]]
    timings: dict[str, dict[str, dict[str, float]]]
    sequences: dict[str, list[str]]
    units: list[str]
    skipped: dict[str, str]
    hard_seeds: dict[str, int]
    baseline: str = BASELINE


def _synth_root(out: Path, cfg: SynthConfig, seed: int) -> Path:
    """The synthetic val root, reused when a complete one with the same options and seed is there."""
    return out if finished_root(out, cfg, seed) else synthesize(out, cfg, seed)


def _check_out(out: Path, inputs: list[Path]) -> None:
    """OUT must not be an input or inside one, and no input may be a folder the bench writes."""
    written = [out / "data", out / "trackers", out / "plots"] + [out / "dets" / n for n in DATASETS[1:]]
    written += [out / "dets" / f"{n}_model" for n in DATASETS]
    for p in inputs:
        if is_within(out, p):
            raise DftInputError(out, f"OUT must not be {p} or inside it: the bench never writes an input")
        if any(is_within(p, w) for w in written):
            raise DftInputError(p, f"an input inside what the bench writes in {out}; choose another --out")


def _in_phase(progress: PhaseProgress | None, phase: str) -> Callable[[int, int], None] | None:
    """``progress(done, total)`` of one phase of a :class:`PhaseProgress` (None for None)."""
    if progress is None:
        return None
    return lambda done, total: progress(phase, done, total)


def model_detections(
    root: TrackingRoot,
    out: Path,
    sequences: list[str],
    model: Any,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """The joint model's detections of every scan, written as KITTI result files ``OUT/SSSS.txt``;
    ``progress(done, total)`` hears of every scan (total: the scans of all sequences)."""
    scans = {seq: root.scan_frames(seq) for seq in sequences}
    total, done = sum(len(f) for f in scans.values()), 0
    for seq in sequences:
        calib = root.calib(seq)
        parts = []
        for frame in scans[seq]:
            boxes, scores, classes = model.detect(np.array(root.read_scan(seq, frame)))
            done += 1
            if progress is not None:
                progress(done, total)
            if len(boxes):
                parts.append(lidar_boxes_to_labels(boxes, calib, list(classes), frames=frame, scores=scores))
        rows = (
            pd.concat(parts, ignore_index=True)
            if parts
            else lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
        )
        write_tracking_labels(out / f"{seq}.txt", rows)


def _tracker_keys(
    cfg: BenchConfig, seqs: list[str], no_scans: list[str], log: Callable[[str], None]
) -> tuple[list[str], dict[str, str], Any | None]:
    """The keys to run, those skipped with the reason, and the model (None unless it runs)."""
    flow_keys = [k for k in BASELINE_KEYS if k != BASELINE] + ([MODEL_KEY] if cfg.with_model else [])
    if no_scans:
        where = "the root has" if no_scans == seqs else f"sequences {', '.join(no_scans)} have"
        why = f"{where} no lidar scans, and flow-based trackers need the points"
        log(f"{', '.join(flow_keys)} not run: {why}")
        return [BASELINE], dict.fromkeys(flow_keys, why), None
    keys = list(BASELINE_KEYS)
    if not cfg.with_model:
        return keys, {}, None
    model, why = model_status()
    if model is None:
        log(f"{MODEL_KEY} not run: {why}")
        return keys, {MODEL_KEY: why}, None
    return [*keys, MODEL_KEY], {}, model


def _track_all(
    out: Path,
    roots: dict[str, TrackingRoot],
    det_dirs: dict[str, Path],
    keys: list[str],
    seqs: list[str],
    cfg: BenchConfig,
    model: Any | None,
    log: Callable[[str], None],
    progress: PhaseProgress | None,
) -> dict[str, dict[str, dict[str, float]]]:
    """Run every tracker on every set; returns ``timings.json``'s content."""
    timings: dict[str, dict[str, dict[str, float]]] = {}
    for name, tr in roots.items():
        trk_dir = out / "trackers" / name
        timings[name] = {}
        for key in keys:
            spec = parse_tracker_key(key, -math.inf if cfg.min_score is None else cfg.min_score)
            dets_dir = det_dirs[name]
            source: FlowSource | None = None
            detect: _SequenceDetections | None = None
            if key == MODEL_KEY:
                dets_dir = out / "dets" / f"{name}_model"
                log(f"model detections and tracking ({name})")
                detect = _SequenceDetections(tr, dets_dir, seqs, model,
                                             _in_phase(progress, f"{name}: model detections"))
                source = ModelFlow(model)
            summary: RunSummary = run_tracker(
                tr, dets_dir, trk_dir, spec, seqs, source, _in_phase(progress, f"{name}: {key}"),
                before_sequence=detect,
            )
            if detect is not None:
                summary = replace(summary, seconds=summary.seconds + detect.seconds)
            timings[name][key] = {
                "frames": summary.frames,
                "seconds": round(summary.seconds, 6),
                "fps": round(summary.fps, 1),
            }
    return timings


class _SequenceDetections:
    """The model's detections of one sequence at a time, written just before the tracker reads them, so
    the model's encodings of the sequence's scans (the runner keeps a sequence's worth) serve the tracker's
    flow too; ``seconds`` their network time, added to the tracker's."""

    def __init__(self, root: TrackingRoot, out: Path, seqs: list[str], model: Any,
                 progress: Callable[[int, int], None] | None) -> None:
        self.root, self.out, self.model, self.progress = root, out, model, progress
        self.scans = {seq: len(root.scan_frames(seq)) for seq in seqs}
        self.total, self.done, self.seconds = sum(self.scans.values()), 0, 0.0
        model.cache_frames = max(self.scans.values(), default=0)  # every scan of the longest sequence

    def __call__(self, seq: str) -> None:
        base, report = self.done, self.progress
        t0 = time.perf_counter()
        model_detections(self.root, self.out, [seq], self.model,
                         None if report is None else lambda d, _: report(base + d, self.total))
        self.seconds += time.perf_counter() - t0
        self.done += self.scans[seq]


def _with_intervals(summary: dict[str, Any], intervals: dict[str, Any]) -> dict[str, Any]:
    """The eval JSON with each HOTA / DetA / AssA followed by its ``*_ci`` interval."""
    out: dict[str, Any] = {}
    for key, per_cls in summary.items():
        out[key] = {}
        for c, m in per_cls.items():
            row: dict[str, Any] = {}
            for f, v in m.items():
                row[f] = v
                if f in CI_FIELDS:
                    row[f"{f}_ci"] = intervals[key][c][f"{f}_ci"]
            out[key][c] = row
    return out


def run_bench(
    out: str | Path,
    root: str | Path | None = None,
    config: BenchConfig | None = None,
    seed: int = 0,
    split: str | None = None,
    seqs: str | None = None,
    dets: str | Path | None = None,
    log: Callable[[str], None] = lambda _: None,
    progress: PhaseProgress | None = None,
    seqmap: str | Path | None = None,
) -> BenchResult:
    """Run the whole table and write OUT (see the module docstring). With ROOT, val is ``seqs``, else the
    ``seqmap``, else the ``split`` (any of :func:`resolve_sequences`'s names), else every labelled
    sequence. ``log`` gets one line per stage; ``progress(phase, done, total)`` hears of every frame of the
    tracking runs and the model's detections, one phase per set and tracker."""
    cfg = config or BenchConfig()
    out = Path(out)
    _check_out(out, [Path(p) for p in (root, dets) if p is not None])
    if root is None:
        log(f"synthesising {cfg.synth.n_seqs} sequences x {cfg.synth.n_frames} frames (seed {seed})")
        val_root = _synth_root(out / "data" / "val", cfg.synth, seed)
        val_seqs = cfg.synth.sequence_names()
    else:
        val_root = Path(root)
        tr = TrackingRoot(val_root)
        labelled = [s for s in tr.sequences() if tr.has_labels(s)]
        val_seqs = resolve_sequences(split, seqs, available=labelled, seqmap=seqmap, root=tr)
    roots = {"val": TrackingRoot(val_root)}
    for name, hcfg in cfg.hard_configs().items():
        log(f"hard set {name} ({hcfg.dist}) of {', '.join(val_seqs)}")
        make_hardset(roots["val"], out / "data" / name, hcfg, sequences=val_seqs,
                     seed=seed + HARD_SEED_OFFSETS[name])
        roots[name] = TrackingRoot(out / "data" / name)
    no_scans = [s for s in val_seqs if not roots["val"].has_scans(s)]

    det_dirs: dict[str, Path] = {}
    for name, tr in roots.items():
        if name == "val" and dets is not None:
            det_dirs[name] = Path(dets)
            continue
        det_dirs[name] = out / "dets" / name
        log(f"simulated detections ({name})")
        write_simulated_detections(tr, det_dirs[name], val_seqs, cfg.detector, seed, ab3dmot=False)

    keys, skipped, model = _tracker_keys(cfg, val_seqs, no_scans, log)
    timings = _track_all(out, roots, det_dirs, keys, val_seqs, cfg, model, log, progress)

    by_sim, differences, drops, unit_names = _evaluate_all(out, roots, keys, val_seqs, cfg, seed, log)
    primary = cfg.sims[0]
    results = by_sim[primary]
    write_json(out / "results.json", results)
    for sim in cfg.sims[1:]:
        write_json(out / f"results_{sim}.json", by_sim[sim])
    bcfg = cfg.bootstrap
    write_json(out / "bootstrap.json", {
        "config": asdict(bcfg), "seed": seed, "stream": BOOTSTRAP_STREAM,
        "units": "sequences" if unit_names == val_seqs else f"windows of about {bcfg.window_frames} frames",
        "unit_names": unit_names, "baseline": BASELINE, "differences": differences, "car_hota_drops": drops,
    })
    write_json(out / "timings.json", timings)
    bench = BenchResult(out, results, by_sim, differences, drops, timings, dict.fromkeys(DATASETS, val_seqs),
                        unit_names, skipped, {n: seed + o for n, o in HARD_SEED_OFFSETS.items()})
    write_plots(bench, cfg)
    write_text(out / "results.md", results_markdown(bench, cfg, seed, root is None))
    return bench


def _evaluate_all(
    out: Path,
    roots: dict[str, TrackingRoot],
    keys: list[str],
    seqs: list[str],
    cfg: BenchConfig,
    seed: int,
    log: Callable[[str], None],
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], list[str]]:
    """Score every set in every similarity, with intervals from one set of resamples (the same units
    and draws for every tracker, class, set and similarity): ``(by_sim, differences, drops, unit names)``
    as in :class:`BenchResult`. Units are the sequences, or frame windows when there are fewer than
    ``cfg.bootstrap.min_sequences``."""
    bcfg = cfg.bootstrap
    by_seq = len(seqs) >= bcfg.min_sequences
    rng = np.random.default_rng([seed, BOOTSTRAP_STREAM])
    weights: np.ndarray | None = None
    unit_names: list[str] = list(seqs)
    by_sim: dict[str, dict[str, Any]] = {}
    differences: dict[str, dict[str, Any]] = {}
    drops: dict[str, dict[str, Any]] = {}
    for sim in cfg.sims:
        by_sim[sim], differences[sim], drops[sim] = {}, {}, {}
        samples = {}
        for name, tr in roots.items():
            log(f"evaluating {name} ({sim})")
            trk_dir = out / "trackers" / name
            ecfg = EvalConfig(sim=sim, classes=cfg.classes)
            res = evaluate(tr, trk_dir, seqs, config=ecfg, trackers=keys)
            if by_seq:
                per_unit = {k: {c: [d[s]["HOTA"] for s in seqs] for c, d in res.details[k].items()}
                            for k in keys}
            else:
                unit_names, per_unit = evaluate_units(tr, trk_dir, seqs, bcfg.window_frames, ecfg, keys)
            units: dict[str, dict[str, UnitCounts]] = {
                k: {c: unit_counts(v) for c, v in per_cls.items()} for k, per_cls in per_unit.items()
            }
            if weights is None:
                weights = resample_weights(len(unit_names), bcfg.n_boot, rng)
            ivs = paired_intervals(units, res.summary, weights, BASELINE, bcfg.level)
            by_sim[sim][name] = _with_intervals(res.summary, ivs.intervals)
            differences[sim][name] = ivs.differences
            samples[name] = ivs.samples
        if "car" in cfg.classes:
            drops[sim] = _car_drops(samples, by_sim[sim], bcfg.level)
    return by_sim, differences, drops, unit_names


def _car_drops(samples: dict[str, Any], scores: dict[str, Any], level: float) -> dict[str, Any]:
    """Car HOTA of each hard set minus val per tracker, with a paired interval (the same resamples)."""
    out: dict[str, Any] = {}
    for name in DATASETS[1:]:
        out[name] = {}
        for key in scores["val"]:
            d = scores[name][key]["car"]["HOTA"] - scores["val"][key]["car"]["HOTA"]
            s = samples[name][key]["car"]["HOTA"] - samples["val"][key]["car"]["HOTA"]
            out[name][key] = {"HOTA": float(d), "HOTA_ci": list(percentile_interval(s, level))}
    return out


def tiny_config() -> BenchConfig:
    """A seconds-long bench (tests and smoke runs): one 12-frame sequence, a coarse lidar, 4-frame windows."""
    return replace(
        BenchConfig(),
        synth=SynthConfig(n_seqs=1, n_frames=12, first_seq=16, azimuth_step_deg=1.0, n_moving_cars=6,
                          n_parked_cars=4, n_pedestrians=4, n_cyclists=1),
        bootstrap=BootstrapConfig(n_boot=200, window_frames=4),
    )
