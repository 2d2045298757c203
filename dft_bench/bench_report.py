"""The bench's human-readable outputs: ``results.md`` (tables with 95% intervals, differences to
ab3dmot, the paper's claim, speed) and ``plots/hota_<dataset>_<sim>.png`` (HOTA bars with intervals)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dft_data.plotting import save_figure

if TYPE_CHECKING:
    from dft_bench.bench import BenchConfig, BenchResult

#: The paper's Table III (KITTI val, car HOTA): AB3DMOT 43.34 -> DetFlowTrack 64.64 on the hard set.
PAPER_HARD_CAR_HOTA = {"ab3dmot": 43.34, "detflowtrack": 64.64}

_SET_TEXT = {
    "val": "val",
    "hard": "hard (uniform 0-0.5 m, 0-20 deg: the paper's text)",
    "hard_gaussian": "hard_gaussian (sigma 0.5 m, 10 deg: the authors' code)",
}


def _ci(value: float, ci: list[float], signed: bool = False) -> str:
    v = f"{value:+.2f}" if signed else f"{value:.2f}"
    return f"{v} [{ci[0]:.1f}, {ci[1]:.1f}]"


def _span(units: list[str]) -> str:
    """``"12-13"`` (or ``"12"``): the lengths of windows named ``SSSS[start:stop]``."""
    lengths = [int(b) - int(a) for a, b in (u[u.index("[") + 1 : -1].split(":") for u in units)]
    lo, hi = min(lengths), max(lengths)
    return f"{lo}" if lo == hi else f"{lo}-{hi}"


def write_plots(bench: BenchResult, cfg: BenchConfig) -> list[Path]:
    """Per-class HOTA bars with their 95% intervals, one PDF + PNG per dataset and similarity
    (``plots/hota_<dataset>_<sim>.{pdf,png}``); returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for sim, per_ds in bench.by_sim.items():
        for ds, summary in per_ds.items():
            keys = list(summary)
            x = np.arange(len(cfg.classes))
            width = 0.8 / max(len(keys), 1)
            fig, ax = plt.subplots(figsize=(7, 3.6))
            for k, key in enumerate(keys):
                vals = np.array([summary[key][c]["HOTA"] for c in cfg.classes])
                cis = np.array([summary[key][c]["HOTA_ci"] for c in cfg.classes])
                err = np.clip(np.stack([vals - cis[:, 0], cis[:, 1] - vals]), 0.0, None)
                bars = ax.bar(x + (k - (len(keys) - 1) / 2) * width, vals, width, label=key, yerr=err,
                              capsize=2, error_kw={"elinewidth": 0.8})
                ax.bar_label(bars, fmt="%.1f", fontsize=7)
            ax.set_xticks(x, cfg.classes)
            ax.set_ylabel("HOTA (%), 95% interval")
            ax.set_ylim(0, 100)
            ax.set_title(f"HOTA per class, {ds} ({sim} similarity)")
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=min(len(keys), 3),
                      frameon=False)
            fig.tight_layout()
            paths += save_figure(fig, bench.out / "plots" / f"hota_{ds}_{sim}")
            plt.close(fig)
    return paths


def results_markdown(bench: BenchResult, cfg: BenchConfig, seed: int, embedded: bool) -> str:
    """The results as markdown: per similarity and set, HOTA / DetA / AssA with 95% intervals, LocA,
    MOTA, IDSW per tracker and class; the differences to ab3dmot; the paper's claim; frames per second."""
    b = cfg.bootstrap
    src = (
        f"embedded synthetic val ({cfg.synth.n_seqs} sequences x {cfg.synth.n_frames} frames, seed {seed})"
        if embedded
        else f"KITTI sequences {', '.join(bench.sequences['val'])}"
    )
    units = (
        f"{len(bench.units)} sequences" if bench.units == bench.sequences["val"]
        else f"{len(bench.units)} windows of {_span(bench.units)} frames "
             f"(fewer than {b.min_sequences} sequences)"
    )
    lines = [
        "# dft bench", "",
        f"Data: {src}; hard sets made from it: {_SET_TEXT['hard']}, seed {bench.hard_seeds['hard']}; "
        f"{_SET_TEXT['hard_gaussian']}, unclipped, seed {bench.hard_seeds['hard_gaussian']}.",
        "",
        "Detection score threshold for every tracker: "
        + ("none, every detection reaches every tracker (AB3DMOT's published rule)" if cfg.min_score is None
           else f"{cfg.min_score}, the bench's own setting (BenchConfig.min_score)")
        + ".",
        "",
        f"Brackets: {100 * b.level:.0f}% paired-bootstrap intervals, {b.n_boot} resamples of {units}, "
        f"seed {seed}; the same resamples for every tracker, set and similarity.",
        "",
    ]
    for why, keys in skipped_groups(bench.skipped).items():
        lines += [f"n/a (not run): {', '.join(keys)}: {why}.", ""]
    head = "| tracker | class | HOTA | DetA | AssA | LocA | MOTA | IDSW |"
    for sim, per_ds in bench.by_sim.items():
        for ds, summary in per_ds.items():
            lines += [f"## {ds}, {sim} similarity", "", head, "|---|---|---|---|---|---|---|---|"]
            for key, per_cls in summary.items():
                for c, m in per_cls.items():
                    cells = [_ci(m[f], m[f"{f}_ci"]) for f in ("HOTA", "DetA", "AssA")]
                    cells += [f"{m[f]:.2f}" for f in ("LocA", "MOTA")]
                    lines.append(f"| {key} | {c} | {' | '.join(cells)} | {int(m['IDSW'])} |")
            lines.append("")
    lines += _difference_lines(bench)
    lines += claim_lines(bench)
    lines += ["## Tracking speed (frames/s, tracker step only, no I/O)", "",
              f"| tracker | {' | '.join(bench.timings)} |", "|---|" + "---|" * len(bench.timings)]
    for key in bench.timings["val"]:
        fps = [f"{t[key]['fps']:.1f}" for t in bench.timings.values()]
        lines.append(f"| {key} | {' | '.join(fps)} |")
    lines += [f"| {key} | {' | '.join(['n/a'] * len(bench.timings))} |" for key in bench.skipped]
    lines.append("")
    return "\n".join(lines) + "\n"


def skipped_groups(skipped: dict[str, str]) -> dict[str, list[str]]:
    """The trackers not run, grouped by the reason: ``{reason: [keys]}``."""
    groups: dict[str, list[str]] = {}
    for key, why in skipped.items():
        groups.setdefault(why, []).append(key)
    return groups


def _difference_lines(bench: BenchResult) -> list[str]:
    """Tables of each tracker minus the baseline (paired intervals); an interval that excludes 0 is a
    difference the resampled units support."""
    lines: list[str] = []
    for sim, per_ds in bench.differences.items():
        for ds, per_key in per_ds.items():
            if not per_key:
                continue
            lines += [f"## Difference to {bench.baseline}, {ds}, {sim} similarity", "",
                      "| tracker | class | HOTA | DetA | AssA |", "|---|---|---|---|---|"]
            for key, per_cls in per_key.items():
                for c, d in per_cls.items():
                    cells = [_ci(d[f], d[f"{f}_ci"], signed=True) for f in ("HOTA", "DetA", "AssA")]
                    lines.append(f"| {key} | {c} | {' | '.join(cells)} |")
            lines.append("")
    return lines


def claim_lines(bench: BenchResult) -> list[str]:
    """What the car HOTA says about the paper's claim (Table III): from val to a hard set the Kalman
    baseline falls while flow-based association holds; each change with its paired interval."""
    drops: dict[str, Any] = next(iter(bench.drops.values()), {})
    if not drops:
        return []
    sim = next(iter(bench.drops))
    lines = [f"## The paper's claim (car HOTA, {sim} similarity, val -> hard sets)", ""]
    res = bench.results
    for key in res["val"]:
        changes = [f"{ds} {res[ds][key]['car']['HOTA']:.2f} ({_ci(d[key]['HOTA'], d[key]['HOTA_ci'], True)})"
                   for ds, d in drops.items()]
        lines.append(f"- {key}: val {res['val'][key]['car']['HOTA']:.2f}; " + "; ".join(changes))
    p = PAPER_HARD_CAR_HOTA
    lines += ["", f"Paper, KITTI hard set: AB3DMOT {p['ab3dmot']}, DetFlowTrack {p['detflowtrack']}.", ""]
    return lines
