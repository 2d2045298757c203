"""Realism of the detection simulator: the bundled model (or a fresh fit, ``--fit``) simulates the five
sequences of real PointRCNN detections in ../shared/data for each seed, and ``compare`` scores ab3dmot
(TrackEval 2D) on real and simulated detections. Prints the per-class simulated-minus-real HOTA / DetA /
AssA for every seed, their mean and spread (max - min), and PASS / FAIL against the targets
(|delta| <= 2 points for car, <= 4 for pedestrian, every seed).

    .venv/bin/python benchmarks/bench_simdets.py [--data ../shared/data] [--seeds 0,1,2] [--fit | --model M]
        [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dft_bench.detections import bundled_model, fit_model, load_model, write_simulated_detections
from dft_bench.simdets_compare import EVAL_CLASSES, METRICS, compare
from dft_data.kitti import TrackingRoot

SEQS = ("0001", "0006", "0008", "0010", "0012")
TARGETS = {"car": 2.0, "pedestrian": 4.0}
REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--fit", action="store_true", help="fit the model on the five sequences first")
    ap.add_argument("--model", type=Path, default=None, help="a model JSON instead of the bundled one")
    ap.add_argument("--out", type=Path, default=None, help="keep the reports here (default: a temp dir)")
    args = ap.parse_args()
    root = TrackingRoot(args.data / "kitti_tracking")
    real = args.data / "detections" / "pointrcnn"
    seeds = [int(s) for s in args.seeds.split(",")]
    model = load_model(args.model) if args.model else bundled_model()
    if args.fit:
        model = fit_model(root, real, SEQS)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        deltas: dict[str, dict[str, list[float]]] = {c: {k: [] for k in METRICS} for c in EVAL_CLASSES}
        real_scores = {}
        for seed in seeds:
            sim = out / f"sim_seed{seed}"
            write_simulated_detections(root, sim, SEQS, model, seed, ab3dmot=False)
            report = compare(root, real, sim, out / f"report_seed{seed}", SEQS)
            real_scores = report["tracking"]["real"]
            for c in EVAL_CLASSES:
                for k in METRICS:
                    deltas[c][k].append(report["tracking"]["delta"][c][k])
        name = "fitted now" if args.fit else (str(args.model) if args.model else "bundled")
        print(f"model: {name}; sequences {' '.join(SEQS)}; seeds {seeds}")
        print(
            f"{'class':<11}{'metric':<6}{'real':>7}  {'sim - real per seed':<26}"
            f"{'mean':>7}{'spread':>8}  target"
        )
        ok_all = True
        for c in EVAL_CLASSES:
            for k in METRICS:
                d = np.asarray(deltas[c][k])
                ok = bool(np.all(np.abs(d) <= TARGETS[c]))
                ok_all &= ok
                per = " ".join(f"{v:+6.2f}" for v in d)
                print(
                    f"{c:<11}{k:<6}{real_scores[c][k]:7.2f}  {per:<26}{d.mean():+7.2f}{np.ptp(d):8.2f}  "
                    f"|d| <= {TARGETS[c]:g}: {'PASS' if ok else 'FAIL'}"
                )
        print("overall:", "PASS" if ok_all else "FAIL")


if __name__ == "__main__":
    main()
