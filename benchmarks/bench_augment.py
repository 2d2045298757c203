"""Augmented pairs per second per core against the time to load the pair (`dft_data.flow.pairs.load_pair`,
scans + labels + flow computed on the fly), on a synthetic root.

    .venv/bin/python benchmarks/bench_augment.py [--frames 12] [--seed 0] [--repeat 3]

Prints the load and augmentation times per pair (wall clock and CPU time of this process, each the
fastest of ``--repeat`` rounds over all pairs, so another process's burst does not count), pairs per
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
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TypeVar  # noqa: E402

import numpy as np  # noqa: E402

from dft_data.augment import AugmentConfig, GTSampler, GTSampling, PairAugmentor  # noqa: E402
from dft_data.augment.run import root_pairs  # noqa: E402
from dft_data.flow.pairs import FramePair, load_pair  # noqa: E402
from dft_data.gtdb import build_gtdb  # noqa: E402
from dft_data.kitti.root import TrackingRoot  # noqa: E402
from dft_data.synth import SynthConfig, synthesize  # noqa: E402

T = TypeVar("T")


def best_of(rounds: int, run: Callable[[], list[T]]) -> tuple[tuple[float, float], list[T]]:
    """Wall and CPU seconds per item of the fastest of ``rounds`` calls of ``run`` (by wall clock; each
    returns the same items), and the items of the last call."""
    best = (np.inf, np.inf)
    items: list[T] = []
    for _ in range(max(rounds, 1)):
        t0, c0 = time.perf_counter(), time.process_time()
        items = run()
        t, c = (time.perf_counter() - t0) / len(items), (time.process_time() - c0) / len(items)
        best = min(best, (t, c))
    return best, items


def augment_all(aug: PairAugmentor, pairs: list[FramePair], seed: int) -> list[FramePair]:
    """Every pair augmented with its own stream, as the batch runner does."""
    return [aug.augment(p, np.random.default_rng([seed, k])) for k, p in enumerate(pairs)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="frames of the synthetic sequence")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="rounds per timing; the fastest is reported")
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
        (t_load, c_load), loaded = best_of(args.repeat, lambda: [load_pair(tr, seq, f) for seq, f in pairs])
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
            (t_aug, c_aug), outs = best_of(args.repeat, partial(augment_all, aug, loaded, args.seed))
            pasted = sum(int(o.pasted1.sum()) for o in outs if o.pasted1 is not None)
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
