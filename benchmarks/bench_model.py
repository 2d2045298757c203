"""Benchmark of the joint model on the synthetic val: in-box flow EPE3D against the `icp` flow source
(the ratio model / icp, target < 1), detection AP and inference time per frame pair on this CPU: both
frames encoded (the cache cleared), and in a stream of consecutive pairs (one new frame encoded a pair).

    .venv/bin/python benchmarks/bench_model.py ROOT --seqs 0010,0011 [--run DIR ...] [--max-pairs N]

Without ``--run`` the bundled weights are scored; each ``--run`` is a `dft train` folder (its
``weights.pt`` and ``config.json``), giving one row of the ablation table each.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from dft_bench.model.api import ModelRunner, load_bundled_model, load_model
from dft_bench.model.data import RootPairs
from dft_bench.model.evaluate import AP_IOU, AP_IOU_LOOSE, evaluate_pairs
from dft_bench.trackers import IcpFlow
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import resolve_sequences
from dft_data.kitti.velodyne import read_velodyne


def time_pair(runner: ModelRunner, pairs: RootPairs, repeats: int) -> tuple[float, float, int]:
    """Median seconds of ``detect_and_flow`` on the first pair (encoding cache cleared each time), of
    ``flow`` alone, and the points of frame t-1."""
    pair = pairs.pair(0)
    full, flow_only = [], []
    for _ in range(repeats):
        runner.clear_cache()
        t0 = time.perf_counter()
        runner.detect_and_flow(pair.points1, pair.points2)
        full.append(time.perf_counter() - t0)
        runner.clear_cache()
        t0 = time.perf_counter()
        runner.flow(pair.points1, pair.points2)
        flow_only.append(time.perf_counter() - t0)
    return float(np.median(full)), float(np.median(flow_only)), int(pair.points1.shape[0])


def time_stream(runner: ModelRunner, root: TrackingRoot, seq: str, pairs: int) -> tuple[float, int]:
    """Seconds per frame pair of ``detect_and_flow`` over ``pairs`` consecutive pairs of ``seq``, as a
    tracker runs it (the encoding of frame t kept for the next pair, so each new frame is encoded once;
    the first pair, which encodes two frames, is left out), and the pairs timed."""
    frames = root.scan_frames(seq)[: pairs + 2]
    scans = [np.array(read_velodyne(root.velodyne_path(seq, f))) for f in frames]
    runner.clear_cache()
    runner.detect_and_flow(scans[0], scans[1])
    t0 = time.perf_counter()
    for a, b in zip(scans[1:-1], scans[2:], strict=True):
        runner.detect_and_flow(a, b)
    return (time.perf_counter() - t0) / max(1, len(scans) - 2), len(scans) - 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", type=Path)
    ap.add_argument("--seqs", default="0010,0011")
    ap.add_argument("--run", type=Path, action="append", default=[])
    ap.add_argument("--max-pairs", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    root = TrackingRoot(args.root)
    seqs = resolve_sequences(seqs=args.seqs, available=root.sequences())
    runs = [(str(r), load_model(r / "weights.pt", r / "config.json")) for r in args.run] or [
        ("bundled", load_bundled_model())
    ]
    print(f"root {args.root}, sequences {', '.join(seqs)}, torch threads {torch.get_num_threads()}")
    print(
        f"{'run':<40} {'EPE model':>9} {'EPE icp':>8} {'ratio':>6} {'AP car':>7} {'AP ped':>7} {'AP cyc':>7}"
        f"   AP at BEV IoU {AP_IOU['Car']} / {AP_IOU['Pedestrian']} / {AP_IOU['Cyclist']}"
        f" (in brackets {AP_IOU_LOOSE['Car']} / {AP_IOU_LOOSE['Pedestrian']} / {AP_IOU_LOOSE['Cyclist']})"
    )
    for name, runner in runs:
        pairs = RootPairs(root, seqs, runner.cfg)
        step = max(1, -(-len(pairs) // args.max_pairs)) if args.max_pairs else 1
        s = evaluate_pairs(runner, pairs, range(0, len(pairs), step), icp=IcpFlow())
        ap_ = [100.0 * s.ap[c] for c in ("Car", "Pedestrian", "Cyclist")]
        loose = " / ".join(f"{100.0 * s.ap_loose[c]:.1f}" for c in ("Car", "Pedestrian", "Cyclist"))
        print(
            f"{name:<40} {s.epe_model:9.3f} {s.epe_icp:8.3f} {s.epe_model / s.epe_icp:6.2f} "
            f"{ap_[0]:7.1f} {ap_[1]:7.1f} {ap_[2]:7.1f}   ({loose}; {s.pairs} pairs, "
            f"{s.inbox_points} in-box points)"
        )
    full, flow_only, n = time_pair(runs[0][1], RootPairs(root, seqs, runs[0][1].cfg), args.repeats)
    print(f"inference per frame pair ({n} points in frame t-1), {runs[0][0]}:")
    print(f"  detect_and_flow {full:.2f} s, flow alone {flow_only:.2f} s (median of {args.repeats})")
    per_pair, timed = time_stream(runs[0][1], root, seqs[0], 8)
    print(f"  in a stream (sequence {seqs[0]}, frame t's encoding kept for the next pair, as trackers use "
          f"it): {per_pair:.2f} s a pair (mean of {timed} pairs)")


if __name__ == "__main__":
    main()
