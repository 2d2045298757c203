"""Flow labels on the project's synthetic world (ray-cast scans, turning cars, simulator truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_data.flow.check import check_flow
from dft_data.flow.pipeline import FlowConfig, read_flow_npz, run_flow
from dft_data.kitti.root import TrackingRoot
from dft_data.synth import SynthConfig, synthesize


@pytest.fixture(scope="module")
def synth_labels(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("synth")
    config = SynthConfig(n_seqs=1, n_frames=6, azimuth_step_deg=0.5, n_moving_cars=10, n_parked_cars=4)
    synthesize(base / "root", config, seed=1)
    run_flow(TrackingRoot(base / "root"), base / "tf", FlowConfig(), sequences=["0000"])
    return base


def test_transformation_matches_sim_truth_and_background_is_ego_motion(synth_labels: Path) -> None:
    root = synth_labels / "root" / "training"
    inbox, background = [], []
    for f in range(5):
        lab = read_flow_npz(synth_labels / "tf" / "0000" / f"{f:06d}.npz")
        with np.load(root / "sim_flow" / "0000" / f"{f:06d}.npz") as z:
            truth, tid, tvalid = z["flow"], z["track_id"], z["valid"]
        epe = np.linalg.norm(lab["flow"] - truth, axis=1)
        matched = lab["valid"] & (lab["track_id"] >= 0) & tvalid
        inbox.append(epe[matched])
        static = lab["valid"] & (lab["track_id"] < 0) & (tid < 0)
        background.append(epe[static])
    assert np.median(np.concatenate(inbox)) <= 0.02
    assert np.concatenate(background).max() < 1e-3  # the oxts ego motion is the static world's motion


def _own_point_epe(synth_labels: Path, method_dir: str) -> dict[tuple[int, int], float]:
    """Mean EPE of each labelled object's own surface points (truth and label agree on the track)."""
    out = {}
    for f in range(5):
        lab = read_flow_npz(synth_labels / method_dir / "0000" / f"{f:06d}.npz")
        with np.load(synth_labels / "root" / "training" / "sim_flow" / "0000" / f"{f:06d}.npz") as z:
            truth, tid, tvalid = z["flow"], z["track_id"], z["valid"]
        epe = np.linalg.norm(lab["flow"] - truth, axis=1)
        for k in np.unique(lab["track_id"][lab["track_id"] >= 0]):
            own = (lab["track_id"] == k) & (tid == k) & lab["valid"] & tvalid
            if own.any():
                out[(f, int(k))] = float(epe[own].mean())
    return out


def test_translation_error_grows_with_yaw_change(synth_labels: Path) -> None:
    run_flow(TrackingRoot(synth_labels / "root"), synth_labels / "tr", FlowConfig(method="translation"),
             sequences=["0000"])
    res = check_flow(synth_labels / "root", [synth_labels / "tf"])
    yaw = {(int(r.frame), int(r.track_id)): float(r.yaw_change_deg) for r in res.objects.itertuples()}
    tf, tr = _own_point_epe(synth_labels, "tf"), _own_point_epe(synth_labels, "tr")
    keys = sorted(set(tf) & set(yaw))
    y = np.array([yaw[k] for k in keys])
    e_tf, e_tr = np.array([tf[k] for k in keys]), np.array([tr[k] for k in keys])
    turning, straight = y >= 1.0, y < 0.25
    assert turning.sum() >= 3 and straight.sum() >= 10
    assert e_tf.max() < 0.02  # the box transformation is exact up to the label precision
    assert e_tr[turning].mean() > 3 * max(e_tr[straight].mean(), 0.01)
    assert (e_tr[turning] > e_tf[turning] + 0.01).all()
