"""Peak memory of `dft eval` on a tracker with tens of thousands of ids (issue 12). Target: <= 2 GB.

The case: the real KITTI labels of sequence 0020 (837 frames, 6,845 object rows) as the tracker, plus five
false positives per object row, each under an id of its own (34,359 tracker ids in the file): boxes shifted
from the object's by a random fraction of its size, so that many overlap it and the Identity metric's
potential-match graph is dense around every object. TrackEval's Identity builds two dense (G + T)^2 float64
matrices (and their sum) for this; ours (:mod:`dft_bench.eval.identity`) keeps only the overlapping pairs.

Printed: the ids per class after preprocessing, the memory TrackEval's Identity would allocate for its
matrices (computed, not run), the tracemalloc peak of our Identity per class, and the peak resident memory
of a child process running the whole ``evaluate()`` (HOTA + CLEAR + Identity, car and pedestrian, 2d).

    .venv/bin/python benchmarks/bench_eval_memory.py [--data ../shared/data/kitti_tracking] [--seq 0020]
        [--fps 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from dft_bench.eval import evaluate
from dft_bench.eval.config import CLASS_RULES, EvalConfig
from dft_bench.eval.data import read_tracking_file, sequence_lengths
from dft_bench.eval.identity import SparseIdentity
from dft_bench.eval.kitti3d import scored_sequence
from dft_bench.eval.preprocess import preprocess_sequence
from dft_data.kitti.root import TrackingRoot

REPO = Path(__file__).resolve().parents[1]
TARGET_BYTES = 2_000_000_000
CLASSES = ("car", "pedestrian")


def false_positive_result(label_text: str, per_row: int, rng: np.random.Generator) -> tuple[str, int]:
    """The label rows (DontCare dropped, score 1) and ``per_row`` shifted copies of each (score 0.5), each
    copy under a fresh id; returns the file text and its number of distinct ids."""
    lines, ids, next_id = [], set(), 1_000_000
    for line in label_text.splitlines():
        parts = line.split()
        if not parts or parts[2] == "DontCare":
            continue
        lines.append(" ".join(parts) + " 1")
        ids.add(int(parts[1]))
        box = np.array([float(v) for v in parts[6:10]])
        size = np.tile(box[2:] - box[:2], 2)
        for _ in range(per_row):
            shifted = box + rng.normal(0.0, 0.2, 4) * size
            shifted[2:] = np.maximum(shifted[2:], shifted[:2] + 1.0)
            lines.append(" ".join([parts[0], str(next_id), *parts[2:6], *(f"{v:.2f}" for v in shifted),
                                   *parts[10:], "0.5"]))
            ids.add(next_id)
            next_id += 1
    return "\n".join(lines) + "\n", len(ids)


def identity_only(root: TrackingRoot, seq: str, result: Path) -> None:
    """Per class: ids after preprocessing, TrackEval's dense matrix bytes, our Identity's traced peak."""
    n = sequence_lengths(root, [seq])[seq]
    scored = scored_sequence(seq, n, "2d", read_tracking_file(root.label_path(seq), n),
                             read_tracking_file(result, n), None)
    datas = preprocess_sequence(scored, [CLASS_RULES[c] for c in CLASSES], EvalConfig())
    for cls, data in zip(CLASSES, datas, strict=True):
        g, t = data["num_gt_ids"], data["num_tracker_ids"]
        dense = 3 * (g + t) ** 2 * 8  # fn_mat, fp_mat and their sum handed to linear_sum_assignment
        tracemalloc.start()
        res = SparseIdentity(0.5).eval_sequence(data)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"{cls}: {g} gt ids, {t} tracker ids after preprocessing; TrackEval Identity matrices "
              f"{dense / 1e9:.1f} GB; ours traced peak {peak / 1e6:.1f} MB; IDF1 {100 * res['IDF1']:.2f}, "
              f"IDTP {res['IDTP']}, IDFP {res['IDFP']}")


def child(data: Path, trackers: Path, seq: str) -> None:
    """The whole evaluation, in this (child) process; prints its wall time."""
    start = time.perf_counter()
    res = evaluate(data, trackers, [seq], config=EvalConfig(sim="2d", classes=CLASSES))
    wall = time.perf_counter() - start
    car = res.summary["fp"]["car"]
    print(f"evaluate(): {wall:.1f} s, car HOTA {car['HOTA']:.2f} IDF1 {car['IDF1']:.2f} IDs {car['IDs']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "kitti_tracking")
    ap.add_argument("--seq", default="0020")
    ap.add_argument("--fps", type=int, default=5, help="false positives per object row, each its own id")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(args.data, args.child, args.seq)
        return
    root = TrackingRoot(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        trackers = Path(tmp) / "trackers"
        (trackers / "fp" / "data").mkdir(parents=True)
        text, n_ids = false_positive_result(root.label_path(args.seq).read_text(), args.fps,
                                            np.random.default_rng([args.seed, int(args.seq)]))
        result = trackers / "fp" / "data" / f"{args.seq}.txt"
        result.write_text(text)
        print(f"sequence {args.seq}: {len(text.splitlines())} result rows, {n_ids} distinct tracker ids")
        identity_only(root, args.seq, result)
        cmd = [sys.executable, __file__, "--data", str(args.data), "--seq", args.seq,
               "--child", str(trackers)]
        subprocess.run(cmd, check=True)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024  # kB on Linux
    verdict = "meets" if peak <= TARGET_BYTES else "MISSES"
    print(f"peak resident memory of the whole evaluation: {peak / 1e9:.2f} GB "
          f"({verdict} the {TARGET_BYTES / 1e9:.2f} GB target)")


if __name__ == "__main__":
    main()
