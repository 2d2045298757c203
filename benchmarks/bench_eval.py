"""`dft eval --sim 3d` against TrackEval's own official 2D evaluation (Kitti2DBox) of the same files, in
one run: all 21 real KITTI label sequences (8,008 frames), a perturbed copy of the ground truth as the
tracker, HOTA + CLEAR + Identity for car and pedestrian. Target: 3d <= 1.5x TrackEval 2d.

    .venv/bin/python benchmarks/bench_eval.py [--data ../shared/data/kitti_tracking] [--repeats 3]

Prints each time (best of the repeats), our 2d and bev times for reference, and the ratio.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trackeval  # noqa: E402

from dft_bench.eval import evaluate  # noqa: E402
from dft_bench.eval.data import read_tracking_file, sequence_lengths  # noqa: E402
from dft_bench.eval.perturb import perturbed_result  # noqa: E402
from dft_data.kitti.root import TrackingRoot  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def trackeval_2d(gt_folder: Path, trackers: Path, out: Path) -> None:
    """TrackEval's Evaluator + Kitti2DBox, as its run_kitti script does, with its outputs switched off."""
    off = ("USE_PARALLEL", "PRINT_RESULTS", "PRINT_CONFIG", "TIME_PROGRESS", "OUTPUT_SUMMARY",
           "OUTPUT_DETAILED", "PLOT_CURVES")
    dataset = {"GT_FOLDER": str(gt_folder), "TRACKERS_FOLDER": str(trackers), "SPLIT_TO_EVAL": "training",
               "PRINT_CONFIG": False, "OUTPUT_FOLDER": str(out)}
    with contextlib.redirect_stdout(io.StringIO()):
        evaluator = trackeval.Evaluator({**dict.fromkeys(off, False), "LOG_ON_ERROR": None})
        metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR({"PRINT_CONFIG": False}),
                   trackeval.metrics.Identity({"PRINT_CONFIG": False})]
        evaluator.evaluate([trackeval.datasets.Kitti2DBox(dataset)], metrics)


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "kitti_tracking")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    root = TrackingRoot(args.data)
    seqs = root.sequences()
    lengths = sequence_lengths(root, seqs)
    with tempfile.TemporaryDirectory() as tmp:
        gt, trackers = Path(tmp) / "gt", Path(tmp) / "trackers"
        (gt / "label_02").mkdir(parents=True)
        (trackers / "perturbed" / "data").mkdir(parents=True)
        for i, s in enumerate(seqs):
            shutil.copy(root.label_path(s), gt / "label_02")
            rows = read_tracking_file(root.label_path(s), lengths[s])
            text = perturbed_result(rows, np.random.default_rng([args.seed, i]))
            (trackers / "perturbed" / "data" / f"{s}.txt").write_text(text)
        (gt / "evaluate_tracking.seqmap.training").write_text(
            "".join(f"{s} empty 000000 {lengths[s]:06d}\n" for s in seqs)
        )
        evaluate(args.data, trackers, sequences=seqs[:1], sim="3d")  # load the numba kernels once
        frames = sum(lengths.values())
        print(f"{len(seqs)} sequences, {frames} frames; best of {args.repeats}")
        t_te = best_of(args.repeats, lambda: trackeval_2d(gt, trackers, Path(tmp) / "out"))
        t_3d = best_of(args.repeats, lambda: evaluate(args.data, trackers, sim="3d"))
        t_bev = best_of(args.repeats, lambda: evaluate(args.data, trackers, sim="bev"))
        t_2d = best_of(args.repeats, lambda: evaluate(args.data, trackers, sim="2d"))
    print(f"trackeval Kitti2DBox 2d : {t_te:7.2f} s")
    print(f"dft eval --sim 3d       : {t_3d:7.2f} s")
    print(f"dft eval --sim bev      : {t_bev:7.2f} s")
    print(f"dft eval --sim 2d       : {t_2d:7.2f} s")
    print(f"ratio 3d / trackeval 2d : {t_3d / t_te:7.2f}  (target <= 1.5)")


if __name__ == "__main__":
    main()
