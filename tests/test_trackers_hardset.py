"""The paper's claim on a small synthetic hard set: flow-based association keeps identities through the
per-frame perturbations where the Kalman baseline loses them (perfect detections, so only association
differs)."""

from __future__ import annotations

import pytest

from dft_bench.eval import EvalConfig, evaluate
from dft_bench.trackers.runner import parse_tracker_key, run_tracker
from dft_data.hardset import HardsetConfig, make_hardset
from dft_data.kitti import TrackingRoot, write_tracking_labels
from dft_data.synth import SynthConfig, synthesize

KEYS = ("ab3dmot", "detflowtrack+oracle")


@pytest.fixture(scope="module")
def scores(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, dict[str, float]]]:
    base = tmp_path_factory.mktemp("hard")
    cfg = SynthConfig(n_seqs=1, n_frames=30, azimuth_step_deg=0.5, n_moving_cars=10, n_parked_cars=6,
                      n_pedestrians=10, n_cyclists=3)
    synthesize(base / "val", cfg, seed=1)
    make_hardset(TrackingRoot(base / "val"), base / "hard", HardsetConfig(), sequences=["0000"], seed=0)
    out = {}
    for name in ("val", "hard"):
        root = TrackingRoot(base / name)
        lab = root.labels("0000")
        lab = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])].assign(score=1.0, track_id=-1)
        write_tracking_labels(base / f"{name}_dets" / "0000.txt", lab)
        for key in KEYS:
            run_tracker(root, base / f"{name}_dets", base / f"{name}_trk", parse_tracker_key(key), ["0000"])
        res = evaluate(base / name, base / f"{name}_trk", ["0000"],
                       config=EvalConfig(sim="3d", classes=("car",)))
        out[name] = {k: res.summary[k]["car"] for k in KEYS}
    return out


def test_detflowtrack_holds_up_on_the_hard_set(scores: dict) -> None:
    val, hard = scores["val"], scores["hard"]
    # measured: ab3dmot 93.1 -> 81.7, detflowtrack+oracle 92.5 -> 92.5 (car HOTA, 3D similarity)
    assert val["ab3dmot"]["HOTA"] > 85 and val["detflowtrack+oracle"]["HOTA"] > 85
    assert hard["ab3dmot"]["HOTA"] < val["ab3dmot"]["HOTA"] - 5
    assert hard["detflowtrack+oracle"]["HOTA"] > val["detflowtrack+oracle"]["HOTA"] - 1.5
    assert hard["detflowtrack+oracle"]["AssA"] > hard["ab3dmot"]["AssA"] + 5
    assert hard["detflowtrack+oracle"]["HOTA"] > hard["ab3dmot"]["HOTA"] + 5
