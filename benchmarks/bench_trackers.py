"""Tracking speed of the bundled trackers: frames per second on a 300-frame synthetic sequence with
about 20 moving objects, timed around each tracker's per-frame step (scans and detections are built
in memory first; no I/O is timed). Targets on the 2-core dev machine: ab3dmot >= 1000 frames/s,
detflowtrack with oracle flow >= 200 frames/s.

    .venv/bin/python benchmarks/bench_trackers.py [--frames 300] [--objects 20] [--background 100000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dft_bench.records import Detections, FrameInput, GroundTruth
from dft_bench.trackers import AB3DMOT, DetFlowTrackTracker, IcpFlow, OracleFlow, TranslationTracker
from dft_data.geometry import SE3, rot_z, wrap_angle

SIZES = {"Car": (4.0, 1.7, 1.5), "Pedestrian": (0.8, 0.6, 1.7), "Cyclist": (1.8, 0.6, 1.7)}


def make_sequence(frames: int, objects: int, background: int, seed: int) -> list[FrameInput]:
    """Objects on smooth random paths (speed, yaw rate) with rigid in-box points, a static background
    moved by a driving ego vehicle, detections = noisy boxes (5% missed)."""
    rng = np.random.default_rng(seed)
    classes = rng.choice(list(SIZES), objects, p=[0.6, 0.3, 0.1])
    dims = np.array([SIZES[c] for c in classes])
    pos = np.column_stack([rng.uniform(5, 60, objects), rng.uniform(-25, 25, objects)])
    yaw = rng.uniform(-np.pi, np.pi, objects)
    speed = rng.uniform(0.0, 1.2, objects) * np.where(classes == "Car", 1.0, 0.3)
    yaw_rate = rng.normal(0.0, 0.02, objects)
    local = [(rng.random((200, 3)) - 0.5) * d * 0.9 for d in dims]
    world_bg = rng.uniform([-40.0, -40.0, -1.7], [120.0, 40.0, 1.0], (background, 3))
    ego_step = SE3.from_yaw(0.002, [0.8, 0.0, 0.0])
    world_SE3_lidar = SE3.identity()
    out = []
    for f in range(frames):
        boxes_w = np.column_stack([pos, np.full(objects, -0.9), dims, yaw])
        lidar_SE3_world = world_SE3_lidar.inverse()
        boxes = boxes_w.copy()
        boxes[:, :3] = lidar_SE3_world.transform_from(boxes_w[:, :3])
        boxes[:, 6] = wrap_angle(yaw + lidar_SE3_world.yaw)
        obj_pts = [lp @ rot_z(b[6]).T + b[:3] for lp, b in zip(local, boxes, strict=True)]
        pts = np.vstack([lidar_SE3_world.transform_from(world_bg), *obj_pts])
        scan = np.column_stack([pts, np.zeros(len(pts))]).astype(np.float32)
        keep = rng.random(objects) > 0.05
        det = boxes[keep].copy()
        det[:, :3] += rng.normal(0, 0.1, (int(keep.sum()), 3))
        dets = Detections(det, rng.uniform(0.5, 1.0, int(keep.sum())), classes[keep])
        ego = ego_step.inverse() if f else None
        out.append(FrameInput(f, dets, scan, ego, GroundTruth(boxes, np.arange(objects, dtype=np.int64))))
        pos = pos + speed[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
        yaw = wrap_angle(yaw + yaw_rate)
        world_SE3_lidar = world_SE3_lidar @ ego_step
    return out


def time_tracker(make, frames: list[FrameInput], repeats: int) -> tuple[float, float]:
    """Best-of-``repeats`` frames per second by wall clock and by process CPU time (the second is the
    steadier figure on a shared, oversubscribed machine); a short warm-up run loads the numba kernels."""
    warm = make()
    for fr in frames[:5]:
        warm.step(fr)
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        trk = make()
        t0, c0 = time.perf_counter(), time.process_time()
        for fr in frames:
            trk.step(fr)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return len(frames) / best_wall, len(frames) / best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--background", type=int, default=100_000, help="static scan points a frame")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    frames = make_sequence(args.frames, args.objects, args.background, args.seed)
    n_pts = len(frames[0].points)
    print(f"sequence: {args.frames} frames, {args.objects} objects, {n_pts} points a frame")
    trackers = {
        "ab3dmot": lambda: AB3DMOT(),
        "translation+oracle": lambda: TranslationTracker(OracleFlow()),
        "detflowtrack+oracle": lambda: DetFlowTrackTracker(OracleFlow()),
        "detflowtrack+icp": lambda: DetFlowTrackTracker(IcpFlow()),
    }
    targets = {"ab3dmot": 1000.0, "detflowtrack+oracle": 200.0}
    for name, make in trackers.items():
        wall, cpu = time_tracker(make, frames, args.repeats if "icp" not in name else 1)
        line = f"{name:22s} {wall:9.1f} frames/s wall {cpu:9.1f} frames/s cpu"
        if name in targets:
            t = targets[name]
            line += f"   target {t:.0f}, ratio {wall / t:.2f} wall, {cpu / t:.2f} cpu"
        print(line)


if __name__ == "__main__":
    main()
