"""Hard-set time against the I/O floor: reading and writing every scan, nothing else (target <= 3x).

    .venv/bin/python benchmarks/bench_hardset.py [--root ROOT --seqs 16,17] [--frames 30] [--repeats 3]

Without --root it synthesises a root (dft_data.synth, HDL-64E-like scans of ~130k points) in a temporary
folder. Each repeat writes to a fresh folder (a rerun into the same one would skip the finished scans);
the floor and the hard set are interleaved, and both the median and the best of the repeats are printed
(on a shared machine the best is the steadier figure).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dft_data.hardset import HardsetConfig, make_hardset
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import read_velodyne, write_velodyne


def io_floor(root: TrackingRoot, seqs: list[str], out: Path) -> float:
    """Seconds to read every scan of ``seqs`` into memory and write it back atomically."""
    t0 = time.perf_counter()
    for seq in seqs:
        for f in root.scan_frames(seq):
            pts = np.array(read_velodyne(root.velodyne_path(seq, f)))
            write_velodyne(out / seq / f"{f:06d}.bin", pts)
    return time.perf_counter() - t0


def hardset_time(root: Path, seqs: list[str], out: Path, workers: int) -> float:
    t0 = time.perf_counter()
    make_hardset(root, out, seqs, HardsetConfig(), seed=0, workers=workers, progress=False)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, help="an existing KITTI tracking root with scans")
    ap.add_argument("--seqs", default="16", help="sequences of --root (default 16)")
    ap.add_argument("--frames", type=int, default=30, help="frames to synthesise without --root")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2, help="also time this many workers")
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
        io_floor(root, seqs, tmp / "warm")  # page cache and numba caches warm before timing
        hardset_time(root_path, seqs, tmp / "warm_hs", 1)
        floors, singles, multis = [], [], []
        for r in range(args.repeats):
            floors.append(io_floor(root, seqs, tmp / f"floor{r}"))
            singles.append(hardset_time(root_path, seqs, tmp / f"hs{r}", 1))
            if args.workers > 1:
                multis.append(hardset_time(root_path, seqs, tmp / f"hsw{r}", args.workers))
            for d in (f"floor{r}", f"hs{r}", f"hsw{r}"):
                shutil.rmtree(tmp / d, ignore_errors=True)
        print(f"scans: {scans} ({points / scans / 1000:.0f}k points each), sequences {','.join(seqs)}")
        rows = [("I/O floor (read + write every scan)", floors), ("hard set, 1 worker", singles)]
        if multis:
            rows.append((f"hard set, {args.workers} workers", multis))
        for name, times in rows:
            med, best = statistics.median(times), min(times)
            print(f"{name:<38} median {med:.3f} s ({1000 * med / scans:.1f} ms/scan), "
                  f"min {best:.3f} s ({1000 * best / scans:.1f} ms/scan)")
        ratio_med = statistics.median(singles) / statistics.median(floors)
        ratio_min = min(singles) / min(floors)
        print(f"ratio hard set / I/O floor (1 worker): median {ratio_med:.2f}x, min {ratio_min:.2f}x "
              "(target <= 3x)")

if __name__ == "__main__":
    main()
