"""Synthetic lidar frames: median time to render a 64 x ~2000-ray HDL-64E frame with 30 actors, and a
whole frame as `dft synth` makes it (render, labels, true flow, the .bin and .npz written).
Target: a frame well under a second.

    .venv/bin/python benchmarks/bench_synth.py [--frames 20] [--azimuth-step 0.18] [--seed 0]

Prints the median ms per frame, rays/s, points a frame and the share of the one-second budget used.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dft_data.atomic import write_npz
from dft_data.kitti.velodyne import write_velodyne
from dft_data.synth import SynthConfig, build_world
from dft_data.synth.labels import frame_labels
from dft_data.synth.lidar import Scanner
from dft_data.synth.truth import true_flow


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--azimuth-step", type=float, default=0.18)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    config = SynthConfig(
        n_seqs=1,
        n_frames=args.frames + 1,
        n_moving_cars=10,
        n_parked_cars=12,
        n_pedestrians=6,
        n_cyclists=2,
        azimuth_step_deg=args.azimuth_step,
    )
    t0 = time.perf_counter()
    world = build_world(config, args.seed, 0)
    t_world = time.perf_counter() - t0
    scanner = Scanner(world, config)
    n_rays = len(scanner.directions)
    scanner.render(0, np.random.default_rng(0))  # warm up
    render_ms, frame_ms, cpu_ms, n_points = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for t in range(args.frames):
            rng = np.random.default_rng([args.seed, 0, t])
            c0 = time.process_time()
            t0 = time.perf_counter()
            scan = scanner.render(t, rng)
            t1 = time.perf_counter()
            frame_labels(world, t, scan.hits, scan.expected, config)
            flow, valid = true_flow(world, t, scan.points, scan.track_id)
            write_velodyne(Path(tmp) / f"{t:06d}.bin", scan.points)
            write_npz(Path(tmp) / f"{t:06d}.npz", flow=flow, valid=valid, track_id=scan.track_id)
            t2 = time.perf_counter()
            cpu_ms.append(1e3 * (time.process_time() - c0))
            render_ms.append(1e3 * (t1 - t0))
            frame_ms.append(1e3 * (t2 - t0))
            n_points.append(len(scan.points))
    render, frame = float(np.median(render_ms)), float(np.median(frame_ms))
    print(
        f"world: {len(world.agents)} actors, {sum(len(m[1]) for m in world.static.values()):,} static "
        f"triangles, built in {1e3 * t_world:.0f} ms"
    )
    print(
        f"scanner: 64 beams x {n_rays // 64} azimuths = {n_rays:,} rays, "
        f"{np.median(n_points):,.0f} points a frame"
    )
    print(
        f"render (ray cast + noise + dropout + reflectance): median {render:.1f} ms a frame, "
        f"{n_rays / render * 1e3 / 1e6:.2f} M rays/s"
    )
    print(f"whole frame (render + labels + true flow + writes): median {frame:.1f} ms a frame")
    print(
        f"whole frame CPU time (all threads; a busy machine inflates wall time): median "
        f"{float(np.median(cpu_ms)):.1f} ms a frame"
    )
    print(
        f"share of the 1 s budget: render {render / 1e3:.3f}, whole frame {frame / 1e3:.3f} "
        f"({1e3 / frame:.1f}x under budget)"
    )


if __name__ == "__main__":
    main()
