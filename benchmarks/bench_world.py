"""The synthetic world's label statistics against KITTI's: per-class BEV range KS distance to the real
labels of AB3DMOT's val split (and of all 21 training sequences), objects per frame and its KS distance,
occlusion and truncation shares, speed and yaw-change quantiles, and PASS / FAIL for range KS <= 0.15 and
objects-per-frame KS <= 0.2 against val, on the default worlds of all seeds pooled.

    .venv/bin/python benchmarks/bench_world.py [--seeds 0,1,...,9] [--kitti ../shared/data/kitti_tracking]
        [--no-bench-world] [--no-turner-effect] [--json FILE]

Worlds: the default of `dft synth OUT` (SynthConfig(), 2 x 30 frames) for each seed; the bench's embedded
world (dft_bench.bench._default_synth(), seeds 0 and 1); and, for the effect of the one junction turner
a sequence has, the default world of the first seed without it (car yaw change only).

Why the limits hold on the pooled worlds, not on each: the actor counts are drawn per sequence as KITTI's
vary, so one world of 2 x 30 frames is two draws, and KITTI itself is far from its val statistics at that
size. The yardstick printed first makes this concrete: random windows of the same shape cut from the 21
real sequences (one window a sequence, sequences drawn with replacement), their KS distances to val.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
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
    pool_samples,
    root_samples,
    stats_table,
)
from dft_data.synth import SynthConfig, synthesize

KS_LIMIT = 0.15  # per-class range KS against val, default worlds pooled
PER_FRAME_KS_LIMIT = 0.2  # objects per frame KS against val, default worlds pooled
DEFAULT_KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_tracking"


def _world_samples(config: SynthConfig, seed: int, workers: int) -> tuple[RootSamples, float]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = synthesize(Path(tmp) / "root", config, seed, workers=workers)
        seconds = time.perf_counter() - t0
        tracking = TrackingRoot(root)
        return root_samples(tracking, tracking.sequences()), seconds


def kitti_yardstick(
    all21: RootSamples, frames: dict[str, int], val: RootSamples, n_seqs: int, n_frames: int, draws: int
) -> dict[str, tuple[float, float]]:
    """KS distances to val (median, p90 over ``draws``) of KITTI label sets shaped like a synthetic world:
    ``n_seqs`` windows of ``n_frames`` frames, each from a sequence drawn (with replacement) from
    ``all21`` (``frames``: sequence -> frame count), window starts uniform; rng seeded 0."""
    rng = np.random.default_rng(0)
    o = all21.objects
    names = sorted(frames)
    out: dict[str, list[float]] = {"per_frame": [], **{c: [] for c in CLASSES}}
    for _ in range(draws):
        per_frame, ranges = [], {c: [] for c in CLASSES}
        for seq in rng.choice(names, n_seqs):
            f0 = int(rng.integers(0, frames[seq] - n_frames + 1))
            w = o[(o["seq"] == seq) & (o["frame"] >= f0) & (o["frame"] < f0 + n_frames)]
            per_frame.append(np.bincount(w["frame"].to_numpy(np.int64) - f0, minlength=n_frames))
            for c in CLASSES:
                ranges[c].append(w.loc[w["type"] == c, "range"].to_numpy(np.float64))
        out["per_frame"].append(ks_distance(np.concatenate(per_frame), val.per_frame))
        for c in CLASSES:
            out[c].append(ks_distance(np.concatenate(ranges[c]), val.ranges(c)))
    return {k: (float(np.median(v)), float(np.quantile(v, 0.9))) for k, v in out.items()}


def _summary_row(name: str, world: RootSamples, val: RootSamples, seconds: float | None) -> dict:
    cmp = compare(world, val)
    st = cmp.stats
    row: dict = {
        "world": name,
        "seconds": "" if seconds is None else f"{seconds:.0f}",
        "KS per frame": f"{cmp.ks_per_frame:.3f}",
        "per frame mean/p90/max": f"{st.per_frame_mean:.2f} / {st.per_frame_p90:g} / {st.per_frame_max}",
    }
    for c in CLASSES:
        cs = st.classes[c]
        row[f"{c} tracks"] = cs.tracks
        row[f"{c} KS range"] = f"{cmp.ks[c]['range']:.3f}"
        row[f"{c} occl 0/1/2/3 %"] = "/".join(f"{100 * v:.0f}" for v in cs.occlusion)
    return row


def _full_report(name: str, world: RootSamples, val: RootSamples, all21: RootSamples) -> tuple[dict, bool]:
    cmp = compare(world, val)
    table = stats_table(cmp.stats, cmp, name="world", ref_name="KITTI val")
    ks_all = {c: ks_distance(world.ranges(c), all21.ranges(c)) for c in CLASSES}
    table["KS range all-21"] = [
        f"{ks_all[c]:.3f}" if s == "world" else ""
        for c, s in zip(table["class"], table["source"], strict=True)
    ]
    ok = {c: cmp.ks[c]["range"] <= KS_LIMIT for c in CLASSES}
    ok["per_frame"] = cmp.ks_per_frame <= PER_FRAME_KS_LIMIT
    print(f"\n== {name}")
    with pd.option_context("display.width", 250, "display.max_columns", 30):
        print(table.to_string(index=False))
    print(f"world:     {per_frame_line(cmp.stats)}")
    print(f"KITTI val: {per_frame_line(cmp.reference)}  (KS objects per frame {cmp.ks_per_frame:.3f})")
    return {**cmp.to_json(), "ks_range_all21": ks_all, "pass": ok}, all(ok.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4,5,6,7,8,9")
    ap.add_argument("--kitti", type=Path, default=DEFAULT_KITTI)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-bench-world", action="store_true")
    ap.add_argument("--no-turner-effect", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    kitti = TrackingRoot(args.kitti)
    val = root_samples(kitti, split_sequences("ab3dmot-val"))
    all21 = root_samples(kitti, kitti.sequences())
    frames = {s: kitti.num_frames(s) for s in kitti.sequences()}
    seeds = [int(s) for s in args.seeds.replace(",", " ").split()]
    default = SynthConfig()
    out: dict = {"ks_limit": KS_LIMIT, "per_frame_ks_limit": PER_FRAME_KS_LIMIT}
    out |= {"yardstick": {}, "worlds": {}}

    worlds: list[tuple[str, SynthConfig, int]] = [(f"default seed {s}", default, s) for s in seeds]
    shapes = {"one default world": (default.n_seqs, default.n_frames)}
    if len(seeds) > 1:
        shapes[f"{len(seeds)} default worlds pooled"] = (len(seeds) * default.n_seqs, default.n_frames)
    if not args.no_bench_world:
        from dft_bench.bench import _default_synth

        bench = _default_synth()
        worlds += [(f"bench seed {s}", bench, s) for s in (0, 1)]
        shapes["one bench world"] = (bench.n_seqs, bench.n_frames)
    print("KITTI yardstick: KS to val (median / p90 of 200 draws) of real windows shaped like the worlds")
    for label, (n_seqs, n_frames) in shapes.items():
        y = kitti_yardstick(all21, frames, val, n_seqs, n_frames, 200)
        out["yardstick"][label] = y
        print(f"  {label} ({n_seqs} x {n_frames} frames): "
              + ", ".join(f"{key} {m:.3f} / {p:.3f}" for key, (m, p) in y.items()))
    samples: dict[str, RootSamples] = {}
    rows = []
    for name, config, seed in worlds:
        samples[name], seconds = _world_samples(config, seed, args.workers)
        rows.append(_summary_row(name, samples[name], val, seconds))
        out["worlds"][name] = compare(samples[name], val).to_json()
        print(f"  made {name} ({config.n_seqs} x {config.n_frames} frames) in {seconds:.0f} s", flush=True)
    groups = {"default": [w for w, _, _ in worlds if w.startswith("default")],
              "bench": [w for w, _, _ in worlds if w.startswith("bench")]}
    for group, names in groups.items():
        if names:
            pooled = pool_samples({n: samples[n] for n in names})
            rows.append(_summary_row(f"{group}, pooled", pooled, val, None))
    rows.append(_summary_row("KITTI all 21", all21, val, None))
    print("\n== per world (KS against KITTI val)")
    with pd.option_context("display.width", 300, "display.max_columns", 30):
        print(pd.DataFrame(rows).to_string(index=False))

    passed = True
    for group, names in groups.items():
        if names:
            pooled = pool_samples({n: samples[n] for n in names})
            label = f"{group} worlds pooled ({', '.join(names)})"
            out[f"{group}_pooled"], ok = _full_report(label, pooled, val, all21)
            if group == "default":
                passed = ok

    if not args.no_turner_effect and seeds:
        config = dataclasses.replace(default, n_turning_cars=0)
        no_turner, _ = _world_samples(config, seeds[0], args.workers)
        cmp = compare(no_turner, val)
        with_turner = out["worlds"][worlds[0][0]]["root"]["classes"]["Car"]["yaw_change_q"]
        turner = {
            f"world, seed {seeds[0]}, 1 turner a sequence (default)": with_turner,
            f"world, seed {seeds[0]}, no turner": cmp.stats.classes["Car"].yaw_change_q,
            "KITTI val": cmp.reference.classes["Car"].yaw_change_q,
        }
        print("\n== Car yaw change p50 / p90 / p99 (deg): the effect of the junction turner")
        for k, q in turner.items():
            print(f"{k:45s} " + " / ".join("-" if v is None else f"{v:.2f}" for v in q))
        out["turner_effect"] = turner
    verdict = "PASS" if passed else "FAIL"
    print(
        f"\ndefault worlds pooled: range KS <= {KS_LIMIT} for every class and objects-per-frame KS <= "
        f"{PER_FRAME_KS_LIMIT} against KITTI val: {verdict}"
    )
    if args.json is not None:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
