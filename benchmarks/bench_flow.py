"""Flow labelling time against the I/O floor, pairs/s on 1 and 2 workers, and the box-margin study.

    .venv/bin/python benchmarks/bench_flow.py [--frames 20] [--copies 4] [--seed 0] [--repeats 3]
    .venv/bin/python benchmarks/bench_flow.py --root ROOT [--seq 0000]
    .venv/bin/python benchmarks/bench_flow.py --margin-study [--frames 20]
    .venv/bin/python benchmarks/bench_flow.py --workers-scaling [--pairs 400] [--repeats 3] [--system-malloc]

Without --root a synthetic root (one sequence, HDL-64E-like scans of ~120k points) is made in a temporary
folder. The floor of a pair is reading both scans (fully, not just mapping them) and writing an npz of the
same arrays; the labelling is the whole job (read the scan of t-1, label it, write the npz), timed pair by
pair in the same run, interleaved, warm page cache. Target: labelling <= 3x the floor. The pairs/s runs
label ``--copies`` hard-linked copies of the sequence (more pairs without more simulation).
--workers-scaling times the whole flow job (planning, pool start, labelling, manifest) on >= ``--pairs``
pairs (hard-linked copies of a 21-frame synthetic sequence) with 1 worker, 2 worker threads (what `dft
flow --workers 2` uses) and 2 spawned processes (the pool of commands whose units hold the GIL),
alternating, each run from the same state (the previous run's output deleted, its page cache freed, and
synced), and prints the medians, the ratios (target >= 1.6x), the CPU seconds, the wall time less the
main thread's wait for a CPU (Linux schedstat: a figure that a busy machine inflates less), the free
memory, the minor page faults, two ceilings (the I/O floor and a pure-CPU loop on 2 processes) and the load
average (the ratio needs two idle cores). Every mode sets glibc malloc's thresholds as `dft` does at start
(:mod:`dft_data.memory`) unless --system-malloc.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import os
import resource
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from dft_data.atomic import write_npz
from dft_data.flow.labels import DEFAULT_BOX_MARGIN, FlowLabels
from dft_data.flow.pair_unit import PairJob, flow_npz_arrays, job_labels, label_pair
from dft_data.flow.pipeline import FlowConfig, flow_job, plan_sequence, run_flow
from dft_data.geometry import grow_boxes, points_in_boxes, points_to_box_local
from dft_data.jobs import run_job
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.velodyne import read_velodyne
from dft_data.memory import retain_freed_memory

KITTI_OBJECT = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_object_samples"


def _floor(job: PairJob, scan_t: str, out: Path) -> None:
    p1 = np.array(read_velodyne(job.scan_path))
    np.array(read_velodyne(scan_t))
    n = len(p1)
    labels = FlowLabels(np.zeros((n, 3), np.float32), np.ones(n, bool), np.full(n, -1, np.int32))
    write_npz(out, **flow_npz_arrays(labels, job.frame_t, job.method, job.lidar_t_SE3_lidar_tm1))


def _copies(root: TrackingRoot, seq: str, copies: int) -> list[str]:
    """Hard-link sequence ``seq`` under the next free names, ``copies`` sequences in all; their names."""
    names = [seq]
    taken = set(root.sequences())
    k = int(seq)
    while len(names) < copies:
        k += 1
        name = f"{k:04d}"
        if name in taken:
            continue
        for src in (root.label_path(seq), root.calib_path(seq), root.oxts_path(seq)):
            if src.is_file():
                os.link(src, src.with_name(f"{name}.txt"))
        root.velodyne_dir(name).mkdir(parents=True)
        for scan in root.velodyne_dir(seq).glob("*.bin"):
            os.link(scan, root.velodyne_dir(name) / scan.name)
        names.append(name)
    return names


def bench_speed(root: TrackingRoot, seq: str, repeats: int, copies: int, tmp: Path) -> None:
    plan = plan_sequence(root, seq, tmp / "labels", FlowConfig())
    jobs = plan.jobs
    points = [len(read_velodyne(j.scan_path)) for j in jobs]
    boxes = [len(j.boxes_tm1) for j in jobs]
    label_pair(jobs[0])  # compile / warm the kernels and the page cache
    wall = {k: np.zeros((repeats, len(jobs))) for k in ("floor", "label")}
    cpu = {k: np.zeros((repeats, len(jobs))) for k in ("floor", "label")}
    for r in range(repeats):
        for i, job in enumerate(jobs):
            for kind in ("floor", "label"):
                w0, c0 = time.perf_counter(), time.process_time()
                if kind == "floor":
                    _floor(job, str(root.velodyne_path(seq, job.frame_t)), tmp / "floor" / f"{i:06d}.npz")
                else:
                    label_pair(job)
                wall[kind][r, i] = time.perf_counter() - w0
                cpu[kind][r, i] = time.process_time() - c0
    print(f"{len(jobs)} pairs, {np.mean(points):.0f} points and {np.mean(boxes):.1f} boxes a frame (mean)")
    for name, t in (("wall", wall), ("CPU", cpu)):
        fl, la = np.median(t["floor"], axis=0), np.median(t["label"], axis=0)
        print(f"{name:>4}: I/O floor (read both scans + write the npz) {1e3 * fl.mean():6.2f} ms a pair, "
              f"labelling (read, label, write) {1e3 * la.mean():6.2f} ms: {la.sum() / fl.sum():.2f}x "
              "(target <= 3x)")
    rates = {}
    seqs = _copies(root, seq, copies)
    n_pairs = len(jobs) * len(seqs)
    for workers in (1, 2):
        out = tmp / f"run_w{workers}"
        t0 = time.perf_counter()
        run_flow(root, out, FlowConfig(), sequences=seqs, workers=workers)
        rates[workers] = n_pairs / (time.perf_counter() - t0)
        print(f"dft flow, {workers} worker(s): {rates[workers]:.1f} pairs/s (end to end, pool start in)")
    print(f"2 workers / 1 worker: {rates[2] / rates[1]:.2f}x")


def _cpu_with_children() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _faults_with_children() -> int:
    """Minor page faults of this process and its finished children so far."""
    return sum(resource.getrusage(who).ru_minflt for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))


def _floor_unit(work: tuple[PairJob, str, str]) -> None:
    job, scan_t, out = work
    _floor(job, scan_t, Path(out))


def _drop(folder: Path) -> None:
    """Delete a timed run's output and sync, so the next run starts with the same free memory and no dirty
    page cache (its files' page cache is freed with them)."""
    shutil.rmtree(folder)
    os.sync()


def floor_scaling(root: TrackingRoot, seqs: list[str], tmp: Path) -> tuple[float, float]:
    """Wall time of the I/O floor of every pair of ``seqs`` in this process and on two forked processes:
    what two workers can gain at best on this machine's memory and file system. Each timing writes new
    files into a folder of its own, as a flow job does (rewriting the same files would recycle the page
    cache of the ones they replace, which a flow job's new files cannot)."""
    jobs = [(s, job) for s in seqs for job in plan_sequence(root, s, tmp / "floor_plan", FlowConfig()).jobs]

    def work(folder: Path) -> list[tuple[PairJob, str, str]]:
        return [(job, str(root.velodyne_path(s, job.frame_t)), str(folder / f"{s}_{job.frame_t:06d}.npz"))
                for s, job in jobs]

    for w in work(tmp / "floor_warm"):  # the scans' page cache warm for both timings
        _floor_unit(w)
    _drop(tmp / "floor_warm")
    t0 = time.perf_counter()
    for w in work(tmp / "floor_one"):
        _floor_unit(w)
    one = time.perf_counter() - t0
    _drop(tmp / "floor_one")
    t0 = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(2) as pool:
        list(pool.imap_unordered(_floor_unit, work(tmp / "floor_two"), chunksize=8))
    return one, time.perf_counter() - t0


def _spin(n: int) -> float:
    """Seconds of a pure-Python loop of ``n`` steps (no memory traffic, no GIL shared across processes)."""
    t0 = time.perf_counter()
    total = 0
    for i in range(n):
        total += i * i
    return time.perf_counter() - t0


def cpu_ceiling(steps: int = 20_000_000, repeats: int = 3) -> float:
    """Median speed-up of two forked processes over one on a pure-CPU loop: what two workers can gain at
    best from this machine's cores (on a VM, steal time and a shared host lower it)."""
    ratios = []
    for _ in range(repeats):
        one = _spin(steps)
        t0 = time.perf_counter()
        with multiprocessing.get_context("fork").Pool(2) as pool:
            pool.map(_spin, [steps, steps])
        ratios.append(2 * one / (time.perf_counter() - t0))
    return float(np.median(ratios))


def _free_gb() -> float:
    """Memory not used by anything, page cache included (MemFree of /proc/meminfo), GB; 0 where not Linux."""
    try:
        rows = dict(line.split(":", 1) for line in Path("/proc/meminfo").read_text().splitlines())
    except OSError:
        return 0.0
    return int(rows["MemFree"].split()[0]) / 1e6


def _main_thread_runqueue() -> float:
    """Seconds this thread has waited for a CPU while runnable (Linux schedstat; 0 elsewhere)."""
    try:
        stat = Path(f"/proc/self/task/{threading.get_native_id()}/schedstat").read_text().split()
    except OSError:
        return 0.0
    return int(stat[1]) / 1e9


#: The runs of --workers-scaling: label, workers, whether the local workers are threads (flow's way).
SCALING_RUNS = (("1 worker", 1, True), ("2 workers (threads)", 2, True), ("2 workers (processes)", 2, False))


def workers_scaling(root: TrackingRoot, seq: str, pairs: int, repeats: int, tmp: Path) -> None:
    """Wall time of the whole flow job on >= ``pairs`` pairs with 1 worker, 2 worker threads (what `dft
    flow` uses) and 2 spawned processes (what commands with GIL-bound units use), and the speed-ups.

    Each run writes its 0.9 GB (400 pairs) into a new folder, deleted after the run: with the folders kept,
    the runs after the first found the page cache full and paid the kernel's memory reclaim, which doubled
    their CPU time on 1,200 pairs and decided the ratio by the order of the runs."""
    per_seq = root.num_frames(seq) - 1
    seqs = _copies(root, seq, math.ceil(pairs / per_seq))
    n_pairs = per_seq * len(seqs)
    t0 = time.perf_counter()
    flow_job(root, tmp / "plan", FlowConfig(), seqs)
    plan_s = time.perf_counter() - t0
    run_flow(root, tmp / "warm", FlowConfig(), sequences=seqs[:1])  # numba cache and page cache warm
    wall: dict[str, list[float]] = {name: [] for name, _, _ in SCALING_RUNS}
    cpu: dict[str, list[float]] = {name: [] for name, _, _ in SCALING_RUNS}
    ready: dict[str, list[float]] = {name: [] for name, _, _ in SCALING_RUNS}
    free: dict[str, list[float]] = {name: [] for name, _, _ in SCALING_RUNS}
    faults: dict[str, list[float]] = {name: [] for name, _, _ in SCALING_RUNS}
    for r in range(repeats):
        for name, workers, threads in SCALING_RUNS:
            out = tmp / f"scaling_{workers}{threads}_{r}"
            free[name].append(_free_gb())
            t0, c0, q0 = time.perf_counter(), _cpu_with_children(), _main_thread_runqueue()
            f0 = _faults_with_children()
            job = flow_job(root, out, FlowConfig(), seqs)
            run_job(dataclasses.replace(job, threads=threads), workers=workers)
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(_cpu_with_children() - c0)
            faults[name].append(_faults_with_children() - f0)
            ready[name].append(wall[name][-1] - (_main_thread_runqueue() - q0))
            _drop(out)
    print(f"{n_pairs} pairs ({len(seqs)} sequences); planning in the parent {plan_s:.2f} s (timed below too)")
    one = float(np.median(wall["1 worker"]))
    for name, _, _ in SCALING_RUNS:
        w = float(np.median(wall[name]))
        print(f"{name:>22}: {w:5.2f} s wall, {one / w:.2f}x of 1 worker (target >= 1.6x); CPU s (this "
              f"process + its workers, start-up included) {np.median(cpu[name]):5.2f}; wall less this "
              f"thread's wait for a CPU {np.median(ready[name]):5.2f} s; minor page faults "
              f"{np.median(faults[name]):,.0f}; free memory at the start {np.median(free[name]):.1f} GB "
              f"(median of {repeats})")
    f1, f2 = floor_scaling(root, seqs, tmp)
    print(f"I/O floor alone (read both scans, write the npz): 1 process {f1:.2f} s, 2 processes {f2:.2f} s: "
          f"{f1 / f2:.2f}x, the most two workers can gain here")
    print(f"pure-CPU loop alone, 2 processes against 1: {cpu_ceiling():.2f}x (median of 3), the cores' own "
          "ceiling")
    print("load average (1, 5, 15 min) after the runs: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
          + f" on {os.cpu_count()} cores")


def _truth_ids(root: TrackingRoot, seq: str, job: PairJob) -> np.ndarray:
    with np.load(root.base / "sim_flow" / seq / f"{job.frame_tm1:06d}.npz") as z:
        return z["track_id"]


def margin_study(root: TrackingRoot, seq: str) -> None:
    """Object points caught by their own box vs background points taken, as a function of the margin."""
    plan = plan_sequence(root, seq, Path("unused"), FlowConfig(box_margin=0.0))
    print("synthetic world (simulator truth): margin grown in all directions vs in length and width only")
    print(f"{'margin m':>8} {'mode':>10} {'object pts caught':>18} {'missed':>7} {'background taken':>17}"
          f" (of {sum(int(np.isin(_truth_ids(root, seq, j), j.track_ids_tm1).sum()) for j in plan.jobs)}"
          " object points)")
    for mode in ("all", "horizontal"):
        for margin in (0.0, 0.02, 0.05, 0.1, 0.2):
            own = caught = taken = 0
            for job in plan.jobs:
                pts = read_velodyne(job.scan_path)
                tid = _truth_ids(root, seq, job)
                if mode == "all":
                    b = job.boxes_tm1
                    idx = points_in_boxes(pts, np.hstack([b[:, :3], b[:, 3:6] + 2 * margin, b[:, 6:]]))
                else:
                    idx = points_in_boxes(pts, grow_boxes(job.boxes_tm1, margin))
                got = np.where(idx >= 0, job.track_ids_tm1[np.maximum(idx, 0)], -1)
                labelled = np.isin(tid, job.track_ids_tm1)
                own += int(labelled.sum())
                caught += int((labelled & (got == tid)).sum())
                taken += int(((tid < 0) & (got >= 0)).sum())
            share = 100 * caught / max(own, 1)
            print(f"{margin:8.2f} {mode:>10} {share:17.2f}% {own - caught:7d} {taken:17d}")
    print(f"ground clearance (margin {DEFAULT_BOX_MARGIN} m in length and width): bottom slab made invalid")
    print(f"{'clearance m':>11} {'object pts invalid':>19} {'background still labelled':>26}")
    for clearance in (0.0, 0.02, 0.03, 0.05, 0.1, 0.2):
        lost = kept_bg = 0
        for job in plan.jobs:
            pts = read_velodyne(job.scan_path)
            tid = _truth_ids(root, seq, job)
            job_c = dataclasses.replace(job, box_margin=DEFAULT_BOX_MARGIN, ground_clearance=clearance)
            lab = job_labels(job_c, pts)
            own = (lab.track_id >= 0) & (lab.track_id == tid)
            lost += int((own & ~lab.valid & np.isin(lab.track_id, job.track_ids_t)).sum())
            kept_bg += int(((tid < 0) & (lab.track_id >= 0) & lab.valid).sum())
        print(f"{clearance:11.2f} {lost:19d} {kept_bg:26d}")
    if not KITTI_OBJECT.is_dir():
        return
    print("real KITTI object frames: points in the side shell (length / width grown), by height above bottom")
    obj = ObjectRoot(KITTI_OBJECT)
    for frame in obj.frames():
        df = obj.labels(frame)
        df = df[df["type"] != "DontCare"]
        boxes = labels_to_lidar_boxes(df, obj.calib(frame))
        pts = np.asarray(obj.read_scan(frame))[:, :3].astype(np.float64)
        inside = points_in_boxes(pts, boxes)
        h_in = np.concatenate([points_to_box_local(pts[inside == j], boxes[j])[:, 2] + boxes[j, 5] / 2
                               for j in range(len(boxes))])
        print(f"  frame {frame:06d}: in-box points within 0.03 / 0.05 m of the bottom face: "
              f"{(h_in < 0.03).sum()} / {(h_in < 0.05).sum()} of {len(h_in)}")
        for margin in (0.02, 0.05, 0.1):
            grown = points_in_boxes(pts, grow_boxes(boxes, margin))
            shell = (inside < 0) & (grown >= 0)
            low = high = 0
            for j in range(len(boxes)):
                h = points_to_box_local(pts[shell & (grown == j)], boxes[j])[:, 2] + boxes[j, 5] / 2
                low, high = low + int((h < 0.1).sum()), high + int((h >= 0.1).sum())
            print(f"  frame {frame:06d} ({', '.join(df['type'])}): in boxes {(inside >= 0).sum()}, "
                  f"shell {margin:.2f} m: {high} points above 0.1 m, {low} below")


def main() -> None:
    # here, not at the top: spawned pool workers re-import this script, and need no simulator
    from dft_data.synth import SynthConfig, synthesize

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, help="a tracking root with scans (default: synthesise one)")
    ap.add_argument("--seq", default="0000")
    ap.add_argument("--frames", type=int, default=20, help="frames of the synthetic sequence")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--copies", type=int, default=4, help="synthetic root: sequences for pairs/s")
    ap.add_argument("--margin-study", action="store_true", help="the box-margin measurement instead")
    ap.add_argument("--workers-scaling", action="store_true", help="1 vs 2 workers on --pairs pairs instead")
    ap.add_argument("--pairs", type=int, default=400, help="--workers-scaling: at least this many pairs")
    ap.add_argument("--system-malloc", action="store_true",
                    help="leave glibc malloc's thresholds as they are (dft sets them: dft_data/memory.py)")
    args = ap.parse_args()
    if not args.system_malloc:
        retain_freed_memory()  # as the dft command line does at start
    with tempfile.TemporaryDirectory() as tmp:
        path = args.root
        frames = 21 if args.workers_scaling else args.frames
        if path is None:
            path = synthesize(Path(tmp) / "root", SynthConfig(n_seqs=1, n_frames=frames), seed=args.seed)
        root = TrackingRoot(path)
        if args.workers_scaling:
            if args.root is not None:
                ap.error("--workers-scaling links copies of a sequence: use the synthetic root (no --root)")
            workers_scaling(root, args.seq, args.pairs, args.repeats, Path(tmp))
        elif args.margin_study:
            margin_study(root, args.seq)
        else:
            copies = 1 if args.root is not None else args.copies  # never link files into a user's root
            bench_speed(root, args.seq, args.repeats, copies, Path(tmp))


if __name__ == "__main__":
    main()
