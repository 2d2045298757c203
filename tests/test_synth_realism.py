"""Synthetic scans against the three real KITTI scans in ../shared/data (same sensor, same mounting)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_data.kitti.velodyne import read_velodyne
from dft_data.synth import SynthConfig, build_world
from dft_data.synth.lidar import Scanner


def _stats(points: np.ndarray) -> dict[str, float]:
    p = points.astype(np.float64)
    r = np.linalg.norm(p[:, :3], axis=1)
    elev = np.degrees(np.arcsin(p[:, 2] / r))
    near = (r > 5) & (r < 15)
    return {
        "n": float(len(p)),
        "range_median": float(np.median(r)),
        "elev_low": float(np.percentile(elev, 0.1)),
        "ground_z": float(np.percentile(p[near, 2], 10)),
        "refl_mean": float(p[:, 3].mean()),
        "refl_std": float(p[:, 3].std()),
    }


@pytest.fixture(scope="module")
def synthetic() -> list[dict[str, float]]:
    config = SynthConfig(n_seqs=1, n_frames=3)
    out = []
    for seq in (0, 1):
        world = build_world(config, 4, seq)
        scanner = Scanner(world, config)
        out += [_stats(scanner.render(t, np.random.default_rng([4, seq, t])).points) for t in (0, 2)]
    return out


def test_synthetic_scans_resemble_real_hdl64_scans(
    kitti_object: Path, synthetic: list[dict[str, float]]
) -> None:
    real = [_stats(read_velodyne(p)) for p in sorted((kitti_object / "training" / "velodyne").glob("*.bin"))]
    assert len(real) == 3
    mean = {k: float(np.mean([s[k] for s in real])) for k in real[0]}
    for s in synthetic:
        assert 0.8 * mean["n"] <= s["n"] <= 1.25 * mean["n"]
        assert 0.5 * mean["range_median"] <= s["range_median"] <= 2.0 * mean["range_median"]
        assert abs(s["elev_low"] - mean["elev_low"]) < 2.0
        assert abs(s["ground_z"] - mean["ground_z"]) < 0.25
        assert abs(s["refl_mean"] - mean["refl_mean"]) < 0.05
        assert abs(s["refl_std"] - mean["refl_std"]) < 0.05
