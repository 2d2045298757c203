"""The synthetic world's label statistics against KITTI's: per-class BEV range KS distance to the real
labels of AB3DMOT's val split and of all 21 training sequences, objects per frame, occlusion and
truncation shares, speed and yaw-change quantiles, and PASS / FAIL for range KS <= 0.15 against val.

    .venv/bin/python benchmarks/bench_world.py [--seeds 0,1,2] [--kitti ../shared/data/kitti_tracking]
        [--no-bench-world] [--no-turner-effect] [--json FILE]

Worlds: the default of `dft synth OUT` (SynthConfig(), 2 x 30 frames) for each seed; the bench's embedded
world (dft_bench.bench._default_synth(), seeds 0 and 1); and, for the effect of the one junction turner
a sequence has, the default world of the first seed without it (car yaw change only).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import pandas as pd

from dft_data.atomic import write_json
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import split_sequences
from dft_data.kitti.stats import (
    CLASSES,
    RootSamples,
    compare,
    ks_distance,
    per_frame_line,
    root_samples,
    stats_table,
)
from dft_data.synth import SynthConfig, synthesize

KS_LIMIT = 0.15
DEFAULT_KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_tracking"


def _world_samples(config: SynthConfig, seed: int, workers: int) -> tuple[RootSamples, float]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = synthesize(Path(tmp) / "root", config, seed, workers=workers)
        seconds = time.perf_counter() - t0
        tracking = TrackingRoot(root)
        return root_samples(tracking, tracking.sequences()), seconds


def _report(name: str, world: RootSamples, val: RootSamples, all21: RootSamples) -> tuple[dict, bool]:
    cmp = compare(world, val)
    table = stats_table(cmp.stats, cmp, name="world", ref_name="KITTI val")
    ks_all = {c: ks_distance(world.ranges(c), all21.ranges(c)) for c in CLASSES}
    table["KS range all-21"] = [
        f"{ks_all[c]:.3f}" if s == "world" else ""
        for c, s in zip(table["class"], table["source"], strict=True)
    ]
    ok = {c: cmp.ks[c]["range"] <= KS_LIMIT for c in CLASSES}
    table["range KS <= 0.15"] = [
        ("PASS" if ok[c] else "FAIL") if s == "world" else ""
        for c, s in zip(table["class"], table["source"], strict=True)
    ]
    print(f"\n== {name}")
    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(table.to_string(index=False))
    print(f"world:     {per_frame_line(cmp.stats)}")
    print(f"KITTI val: {per_frame_line(cmp.reference)}  (KS objects per frame {cmp.ks_per_frame:.3f})")
    return {**cmp.to_json(), "ks_range_all21": ks_all, "pass": ok}, all(ok.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--kitti", type=Path, default=DEFAULT_KITTI)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-bench-world", action="store_true")
    ap.add_argument("--no-turner-effect", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    kitti = TrackingRoot(args.kitti)
    val = root_samples(kitti, split_sequences("ab3dmot-val"))
    all21 = root_samples(kitti, kitti.sequences())
    seeds = [int(s) for s in args.seeds.replace(",", " ").split()]
    worlds: list[tuple[str, SynthConfig, int]] = [
        (f"dft synth OUT --seed {s}", SynthConfig(), s) for s in seeds
    ]
    if not args.no_bench_world:
        from dft_bench.bench import _default_synth

        worlds += [(f"bench embedded world, seed {s}", _default_synth(), s) for s in (0, 1)]
    out: dict = {"ks_limit": KS_LIMIT, "worlds": {}}
    passed = True
    for name, config, seed in worlds:
        samples, seconds = _world_samples(config, seed, args.workers)
        out["worlds"][name], ok = _report(f"{name} ({seconds:.0f} s to make)", samples, val, all21)
        passed &= ok
    if not args.no_turner_effect and seeds:
        config = dataclasses.replace(SynthConfig(), n_turning_cars=0)
        samples, _ = _world_samples(config, seeds[0], args.workers)
        cmp = compare(samples, val)
        with_turner = out["worlds"][worlds[0][0]]["root"]["classes"]["Car"]["yaw_change_q"]
        rows = {
            f"world, seed {seeds[0]}, 1 turner a sequence (default)": with_turner,
            f"world, seed {seeds[0]}, no turner": cmp.stats.classes["Car"].yaw_change_q,
            "KITTI val": cmp.reference.classes["Car"].yaw_change_q,
        }
        print("\n== Car yaw change p50 / p90 / p99 (deg): the effect of the junction turner")
        for k, q in rows.items():
            print(f"{k:45s} " + " / ".join(f"{v:.2f}" for v in q))
        out["turner_effect"] = rows
    verdict = "PASS" if passed else "FAIL"
    print(f"\nrange KS <= {KS_LIMIT} against KITTI val for every class and world: {verdict}")
    if args.json is not None:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
