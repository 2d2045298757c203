"""Augmented pairs per second per core against the time to load the pair (`dft_data.flow.pairs.load_pair`,
scans + labels + flow computed on the fly), on a synthetic root.

    .venv/bin/python benchmarks/bench_augment.py [--frames 12] [--seed 0]

Prints the load and augmentation times per pair (wall clock and CPU time of this process), pairs per
second, and the ratios, for the default steps (GT sampling + flip + rotation + scaling) with each placement
(``azimuth``, ``original``), without and with occlusion-aware pasting; for each, the objects pasted a pair
and the drop rate (drawn candidates not pasted: collisions, and with occlusion too few visible points).
The database is cut from two other synthetic sequences; every difficulty is allowed so that small
database has objects to give. Target: the default
<= 2x the load, occlusion-aware pasting <= 2.5x.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from dft_data.augment import AugmentConfig, GTSampler, GTSampling, PairAugmentor  # noqa: E402
from dft_data.augment.run import root_pairs  # noqa: E402
from dft_data.flow.pairs import load_pair  # noqa: E402
from dft_data.gtdb import build_gtdb  # noqa: E402
from dft_data.kitti.root import TrackingRoot  # noqa: E402
from dft_data.synth import SynthConfig, synthesize  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="frames of the synthetic sequence")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = synthesize(Path(tmp) / "root", SynthConfig(n_seqs=1, n_frames=args.frames), seed=args.seed)
        # The database comes from other scenes, as a training set's does for any one frame.
        db_cfg = SynthConfig(n_seqs=2, n_frames=args.frames, first_seq=5)
        db_root = synthesize(Path(tmp) / "db_root", db_cfg, seed=args.seed + 1)
        db = build_gtdb(TrackingRoot(db_root), Path(tmp) / "gtdb")
        tr = TrackingRoot(root)
        pairs = root_pairs(tr)
        load_pair(tr, *pairs[0])  # warm caches and numba
        t0, c0 = time.perf_counter(), time.process_time()
        loaded = [load_pair(tr, seq, f) for seq, f in pairs]
        t_load = (time.perf_counter() - t0) / len(pairs)
        c_load = (time.process_time() - c0) / len(pairs)
        n_points = np.mean([len(p.points1) for p in loaded])
        print(f"synthetic root: {len(pairs)} pairs, {n_points:.0f} points a scan; GT db {len(db)} objects")
        print(f"load_pair: {1e3 * t_load:.1f} ms a pair wall, {1e3 * c_load:.1f} ms CPU ({1 / t_load:.1f}/s)")
        variants = [
            (f"{placement}{' + occlusion' if occ else ''}", occ, GTSampling(
                difficulties=(-1, 0, 1, 2), placement=placement, occlusion=occ))  # type: ignore[arg-type]
            for occ in (False, True)
            for placement in ("azimuth", "original")
        ]
        for name, occ, gt in variants:
            cfg = AugmentConfig(steps=(gt, *AugmentConfig().steps[1:]))
            aug = PairAugmentor(cfg, db)
            aug.augment(loaded[0], np.random.default_rng(0))  # numba compile
            t0, c0 = time.perf_counter(), time.process_time()
            pasted = 0
            for k, p in enumerate(loaded):
                out = aug.augment(p, np.random.default_rng([args.seed, k]))
                pasted += int(out.pasted1.sum()) if out.pasted1 is not None else 0
            t_aug = (time.perf_counter() - t0) / len(loaded)
            c_aug = (time.process_time() - c0) / len(loaded)
            sampler = GTSampler(gt, db)
            drawn = sum(sum(sampler.wanted(p)) for p in loaded)
            target = 2.5 if occ else 2.0
            print(
                f"augment [{name}]: {1e3 * t_aug:.1f} ms a pair wall, {1e3 * c_aug:.1f} ms CPU "
                f"({1 / t_aug:.1f} pairs/s per core); {pasted / len(loaded):.1f} objects pasted a pair, "
                f"drop rate {1 - pasted / max(drawn, 1):.2f}; "
                f"augment / load = {t_aug / t_load:.2f} wall, {c_aug / c_load:.2f} CPU (target <= {target})"
            )


if __name__ == "__main__":
    main()
