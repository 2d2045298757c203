"""`dft eval` timings, in two parts (``--part hota|samota|all``).

hota: `dft eval --sim 3d` against TrackEval's own official 2D evaluation (Kitti2DBox) of the same files, in
one run: all 21 real KITTI label sequences (8,008 frames), a perturbed copy of the ground truth as the
tracker, HOTA + CLEAR + Identity for car and pedestrian. Target: 3d <= 1.5x TrackEval 2d.

samota: sAMOTA / AMOTA / AMOTP with the ``ab3dmot`` protocol, 3 classes, 3D IoU 0.25, on AB3DMOT's own
PointRCNN val output for the five shared sequences (../shared/data/ab3dmot_output). Target: >= 10x faster
than AB3DMOT's ``scripts/KITTI/evaluate.py``. Without ``--script`` the script's time is its measured 108 s
for the 11 val sequences (3,908 frames) on 2 cores, scaled by frames; with ``--script DIR`` (a work tree
of xinshuoweng/AB3DMOT, whose code is only run, never copied) the script itself is run on the same files
in a temporary folder, timed, and its stdout compared with ours character for character.

    .venv/bin/python benchmarks/bench_eval.py [--part all] [--data ../shared/data/kitti_tracking]
        [--repeats 3] [--script ~/AB3DMOT]

Prints each time (best of the repeats), our 2d and bev times for reference, and the ratios.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trackeval  # noqa: E402

from dft_bench.eval import EvalConfig, evaluate  # noqa: E402
from dft_bench.eval.data import read_tracking_file, sequence_lengths  # noqa: E402
from dft_bench.eval.samota_report import printouts  # noqa: E402
from dft_data.kitti.root import TrackingRoot  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the test-input generator lives with the tests
from perturb_tracks import perturbed_result  # noqa: E402

SAMOTA_SEQS = ("0001", "0006", "0008", "0010", "0012")
SCRIPT_SECONDS, SCRIPT_FRAMES = 108.0, 3908  # AB3DMOT's script, 11 val sequences, 3 classes, 3D 0.25, 2 cores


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


def run_ab3dmot_script(checkout: Path, gt_root: Path, trackers: Path, seqs: list[str],
                       lengths: dict[str, int]) -> tuple[float, str]:
    """Run AB3DMOT's ``scripts/KITTI/evaluate.py`` (3D 0.25) from ``checkout`` in a temporary tree laid out
    as it expects (links to the labels and tracker files, its seqmap); returns (seconds, its stdout).

    Two shims, outside its code: a stub ``xinshuo_io`` (imported by AB3DMOT_libs, unused by the script) and
    ``NUMBA_DISABLE_JIT=1`` (its jitted ``roty`` does not compile with current numba; it runs as Python)."""
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        (t / "scripts" / "KITTI" / "label").mkdir(parents=True)
        for name in ("evaluate.py", "munkres.py", "mailpy.py"):
            (t / "scripts" / "KITTI" / name).symlink_to(checkout / "scripts" / "KITTI" / name)
        (t / "AB3DMOT_libs").symlink_to(checkout / "AB3DMOT_libs")
        (t / "stub").mkdir()
        (t / "stub" / "xinshuo_io.py").write_text("def fileparts(path):\n    raise NotImplementedError\n")
        data = t / "results" / "KITTI" / "dft_H1" / "data_0"
        data.mkdir(parents=True)
        for s in seqs:
            label = (gt_root / "label_02" / f"{s}.txt").resolve()
            (t / "scripts" / "KITTI" / "label" / f"{s}.txt").symlink_to(label)
            (data / f"{s}.txt").symlink_to((trackers / f"{s}.txt").resolve())
        (t / "scripts" / "KITTI" / "evaluate_tracking.seqmap.val").write_text(
            "".join(f"{s} empty 000000 {lengths[s]:06d}\n" for s in seqs))
        env = {**os.environ, "PYTHONPATH": f"{t}:{t / 'stub'}", "NUMBA_DISABLE_JIT": "1"}
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "scripts/KITTI/evaluate.py", "dft_H1", "1", "3D", "0.25"],
                              cwd=t, env=env, capture_output=True, text=True, check=True)
        return time.perf_counter() - t0, done.stdout


def bench_samota(gt_root: Path, outputs: Path, repeats: int, script: Path | None) -> None:
    """The samota part (module docstring): labels in ``gt_root``, AB3DMOT's tracks in ``outputs``."""
    lengths = sequence_lengths(TrackingRoot(gt_root), list(SAMOTA_SEQS))
    cfg = EvalConfig(classes=("cyclist", "pedestrian", "car"), metrics=("samota",))
    with tempfile.TemporaryDirectory() as tmp:
        trackers = Path(tmp) / "ab3dmot" / "data"
        trackers.mkdir(parents=True)
        for s in SAMOTA_SEQS:
            (trackers / f"{s}.txt").symlink_to(outputs / "pointrcnn_val" / f"{s}.txt")
        run = lambda: evaluate(gt_root, Path(tmp), list(SAMOTA_SEQS), config=cfg)  # noqa: E731
        run()  # load the numba kernels once
        t_ours = best_of(repeats, run)
        ours = printouts(run())["ab3dmot"]
        frames = sum(lengths.values())
        print(f"sAMOTA (ab3dmot protocol, 3D 0.25, 3 classes): {len(SAMOTA_SEQS)} sequences, {frames} frames")
        print(f"dft eval --metrics samota  : {t_ours:7.2f} s (best of {repeats})")
        if script is None:
            t_script = SCRIPT_SECONDS * (frames + len(SAMOTA_SEQS)) / (SCRIPT_FRAMES + 11)
            print(f"AB3DMOT evaluate.py        : {t_script:7.2f} s (108 s for 11 sequences, by frames)")
        else:
            t_script, text = run_ab3dmot_script(script, gt_root, trackers, list(SAMOTA_SEQS), lengths)
            same = "identical to ours" if text == ours else "DIFFERENT from ours"
            print(f"AB3DMOT evaluate.py        : {t_script:7.2f} s (run here; its stdout {same})")
        print(f"speed-up                   : {t_script / t_ours:7.1f}x  (target >= 10)")


def bench_hota(data: Path, repeats: int, seed: int) -> None:
    """The hota part (module docstring)."""
    root = TrackingRoot(data)
    seqs = root.sequences()
    lengths = sequence_lengths(root, seqs)
    with tempfile.TemporaryDirectory() as tmp:
        gt, trackers = Path(tmp) / "gt", Path(tmp) / "trackers"
        (gt / "label_02").mkdir(parents=True)
        (trackers / "perturbed" / "data").mkdir(parents=True)
        for i, s in enumerate(seqs):
            shutil.copy(root.label_path(s), gt / "label_02")
            rows = read_tracking_file(root.label_path(s), lengths[s])
            text = perturbed_result(rows, np.random.default_rng([seed, i]))
            (trackers / "perturbed" / "data" / f"{s}.txt").write_text(text)
        (gt / "evaluate_tracking.seqmap.training").write_text(
            "".join(f"{s} empty 000000 {lengths[s]:06d}\n" for s in seqs)
        )
        evaluate(data, trackers, seqs[:1], config=EvalConfig(sim="3d"))  # load the numba kernels once
        frames = sum(lengths.values())
        print(f"{len(seqs)} sequences, {frames} frames; best of {repeats}")
        t_te = best_of(repeats, lambda: trackeval_2d(gt, trackers, Path(tmp) / "out"))
        t_3d = best_of(repeats, lambda: evaluate(data, trackers, config=EvalConfig(sim="3d")))
        t_bev = best_of(repeats, lambda: evaluate(data, trackers, config=EvalConfig(sim="bev")))
        t_2d = best_of(repeats, lambda: evaluate(data, trackers))
    print(f"trackeval Kitti2DBox 2d : {t_te:7.2f} s")
    print(f"dft eval --sim 3d       : {t_3d:7.2f} s")
    print(f"dft eval --sim bev      : {t_bev:7.2f} s")
    print(f"dft eval --sim 2d       : {t_2d:7.2f} s")
    print(f"ratio 3d / trackeval 2d : {t_3d / t_te:7.2f}  (target <= 1.5)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("all", "hota", "samota"), default="all")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "kitti_tracking",
                    help="KITTI tracking root; AB3DMOT's outputs are read from ../ab3dmot_output beside it")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--script", type=Path, default=None,
                    help="an AB3DMOT work tree: run its scripts/KITTI/evaluate.py for the samota part")
    args = ap.parse_args()
    if args.part in ("all", "hota"):
        bench_hota(args.data, args.repeats, args.seed)
    if args.part in ("all", "samota"):
        bench_samota(args.data, args.data.parent / "ab3dmot_output", args.repeats, args.script)


if __name__ == "__main__":
    main()
