"""Hard-set time against the I/O floor: reading and writing every scan, nothing else (target <= 2x).

    .venv/bin/python benchmarks/bench_hardset.py [--root ROOT --seqs 16,17] [--frames 30] [--repeats 5]
                                                 [--workers 2] [--discard]

Without --root it synthesises a root (dft_data.synth, HDL-64E-like scans of ~130k points) in a temporary
folder. Each repeat writes the floor and the hard set to fresh folders (a rerun into the same one would
skip the finished scans), interleaved; each timing ends with ``os.sync()``, so both pay for their data
reaching the disk as a real run does. Wall and CPU time (this process, user + system) are printed, medians
over the repeats: on a shared machine the CPU time is the steadier comparison. ``--discard`` deletes each
repeat's output before the next one (the page cache then absorbs the writes: the floor is pure memcpy).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dft_data.hardset import HardsetConfig, make_hardset
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import read_velodyne, write_velodyne


def io_floor(root: TrackingRoot, seqs: list[str], out: Path) -> None:
    """Read every scan of ``seqs`` into memory and write it back atomically."""
    for seq in seqs:
        for f in root.scan_frames(seq):
            write_velodyne(out / seq / f"{f:06d}.bin", np.array(read_velodyne(root.velodyne_path(seq, f))))


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(wall s, CPU s) of ``fn()`` followed by ``os.sync()``."""
    os.sync()
    w, c = time.perf_counter(), time.process_time()
    fn()
    os.sync()
    return time.perf_counter() - w, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, help="an existing KITTI tracking root with scans")
    ap.add_argument("--seqs", default="16", help="sequences of --root (default 16)")
    ap.add_argument("--frames", type=int, default=30, help="frames to synthesise without --root")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2, help="also time this many workers (1: skip)")
    ap.add_argument("--discard", action="store_true", help="delete each repeat's output before the next")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_hardset_") as tmp_name:
        tmp = Path(tmp_name)
        if args.root is None:
            from dft_data.synth import SynthConfig, synthesize

            root_path = tmp / "root"
            synthesize(root_path, SynthConfig(n_seqs=1, n_frames=args.frames, first_seq=16), seed=0)
            seqs = ["0016"]
        else:
            root_path = args.root
            seqs = [f"{int(s):04d}" for s in args.seqs.split(",")]
        root = TrackingRoot(root_path)
        scans = sum(len(root.scan_frames(s)) for s in seqs)
        points = sum(root.velodyne_path(s, f).stat().st_size // 16 for s in seqs for f in root.scan_frames(s))
        cfg = HardsetConfig()
        # Page cache and numba caches warm before timing.
        io_floor(root, seqs, tmp / "warm")
        make_hardset(root, tmp / "warm_hs", cfg, sequences=seqs, seed=0)
        runs: dict[str, list[tuple[float, float]]] = {"floor": [], "hard": [], "multi": []}
        for r in range(args.repeats):
            outs = {"floor": tmp / f"floor{r}", "hard": tmp / f"hs{r}", "multi": tmp / f"hsw{r}"}
            runs["floor"].append(timed(lambda o=outs["floor"]: io_floor(root, seqs, o)))
            runs["hard"].append(
                timed(lambda o=outs["hard"]: make_hardset(root, o, cfg, sequences=seqs, seed=0))
            )
            if args.workers > 1:
                runs["multi"].append(timed(lambda o=outs["multi"]: make_hardset(
                    root, o, cfg, sequences=seqs, seed=0, workers=args.workers)))
            if args.discard:
                for o in outs.values():
                    shutil.rmtree(o, ignore_errors=True)

        def med(name: str, k: int) -> float:
            return statistics.median(t[k] for t in runs[name])

        print(f"scans: {scans} ({points / scans / 1000:.0f}k points each), sequences {','.join(seqs)}, "
              f"{args.repeats} repeats{' (outputs discarded)' if args.discard else ''}")
        labels = {"floor": "I/O floor (read + write every scan)", "hard": "hard set, 1 worker",
                  "multi": f"hard set, {args.workers} workers"}
        for name, label in labels.items():
            if runs[name]:
                wall, cpu = med(name, 0), med(name, 1)
                cpu_text = f", CPU {1000 * cpu / scans:.1f} ms/scan" if name != "multi" else ""
                print(f"{label:<38} {wall:.3f} s  wall {1000 * wall / scans:.1f} ms/scan{cpu_text}")
        print(f"ratio hard set / I/O floor (1 worker): wall {med('hard', 0) / med('floor', 0):.2f}x, "
              f"CPU {med('hard', 1) / med('floor', 1):.2f}x (target <= 2x)")


if __name__ == "__main__":
    main()
