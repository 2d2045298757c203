"""The synthetic KITTI world: a written root agrees with itself (labels, scans, calib, oxts, sim flow)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from dft_data.geometry import box_motion, points_to_box_local
from dft_data.kitti.labels import labels_to_lidar_boxes
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import read_seqmap
from dft_data.kitti.validate import validate_tracking_root
from dft_data.synth import SynthConfig, build_world, synthesize
from dft_data.synth.shapes import transform_mesh

CONFIG = SynthConfig(n_seqs=2, n_frames=5, first_seq=16, azimuth_step_deg=0.4)
SEED = 7


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthesize(tmp_path_factory.mktemp("synth") / "root", CONFIG, SEED)


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _sim(root: Path, seq: str, t: int) -> dict[str, np.ndarray]:
    with np.load(root / "training" / "sim_flow" / seq / f"{t:06d}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_root_layout_seqmap_manifest_and_validation(root: Path) -> None:
    tr = TrackingRoot(root)
    assert tr.sequences() == ["0016", "0017"]
    assert read_seqmap(root / "evaluate_tracking.seqmap.training") == {"0016": 5, "0017": 5}
    report = validate_tracking_root(tr)
    assert report.exit_code == 0 and report.count("error") == 0 and report.count("mismatch") == 0
    for seq in tr.sequences():
        assert tr.scan_frames(seq) == list(range(5))
        assert sorted(p.name for p in (root / "training" / "sim_flow" / seq).iterdir()) == [
            f"{t:06d}.npz" for t in range(4)
        ]
        calib_text = tr.calib_path(seq).read_text()
        assert "Tr_velo_cam " in calib_text and "R_rect " in calib_text and "Tr_imu_velo " in calib_text
        assert tr.oxts(seq).shape == (5, 30)
    manifest = (root / "manifest.json").read_text()
    assert '"method": "synth"' in manifest and '"seed": 7' in manifest
    assert not (root / ".synth_partial").exists()


def test_object_points_lie_in_their_labelled_boxes(root: Path) -> None:
    tr = TrackingRoot(root)
    checked = 0
    for seq in tr.sequences():
        labels = tr.labels(seq)
        calib = tr.calib(seq)
        for t in range(4):
            pts = tr.read_scan(seq, t)
            ids = _sim(root, seq, t)["track_id"]
            rows = labels[(labels["frame"] == t) & (labels["track_id"] >= 0)]
            boxes = labels_to_lidar_boxes(rows, calib)
            for tid, box in zip(rows["track_id"], boxes, strict=True):
                local = points_to_box_local(pts[ids == tid, :3], box)
                assert len(local) > 0
                assert np.all(np.abs(local) <= box[3:6] / 2 + 1e-4), (seq, t, tid)
                checked += 1
    assert checked >= 8


def test_sim_flow_of_objects_is_the_box_transformation(root: Path) -> None:
    """For labelled objects the true flow equals the box-transformation label (up to label precision)."""
    tr = TrackingRoot(root)
    seq = "0016"
    labels, calib = tr.labels(seq), tr.calib(seq)
    n = 0
    for t in range(4):
        sim = _sim(root, seq, t)
        pts = tr.read_scan(seq, t)[:, :3].astype(np.float64)
        a = labels[(labels["frame"] == t) & (labels["track_id"] >= 0)]
        b = labels[(labels["frame"] == t + 1) & (labels["track_id"] >= 0)]
        for tid in set(a["track_id"]) & set(b["track_id"]):
            box_a = labels_to_lidar_boxes(a[a["track_id"] == tid], calib)[0]
            box_b = labels_to_lidar_boxes(b[b["track_id"] == tid], calib)[0]
            sel = sim["track_id"] == tid
            label_flow = box_motion(box_a, box_b).transform_from(pts[sel]) - pts[sel]
            np.testing.assert_allclose(sim["flow"][sel], label_flow, atol=2e-4)
            n += 1
    assert n >= 3


def test_sim_flow_moves_points_onto_the_next_frames_surfaces(root: Path) -> None:
    """Static points moved by the sim flow lie on the static meshes at t+1 and object points on their
    object's mesh at t+1, within the range noise bound; with the next scan, moved static points find a
    neighbour a ray spacing away."""
    seq = 16
    world = build_world(CONFIG, SEED, seq)
    static = o3d.t.geometry.RaycastingScene()
    for v, tri in world.static.values():
        static.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(tri.astype(np.uint32)))
    tr = TrackingRoot(root)
    bound = CONFIG.noise_clip_m + 2e-3
    for t in (0, 3):
        sim = _sim(root, f"{seq:04d}", t)
        pts = tr.read_scan(f"{seq:04d}", t)[:, :3].astype(np.float64)
        moved = pts + sim["flow"]
        pose = world.world_from_lidar[t + 1]
        moved_w = moved @ pose[:3, :3].T + pose[:3, 3]
        stat = sim["track_id"] < 0
        d = static.compute_distance(o3d.core.Tensor(moved_w[stat].astype(np.float32))).numpy()
        assert np.all(d <= bound)
        # without their flow, points on surfaces facing the ego's motion are off by about the ego's step
        step = np.linalg.norm(world.world_from_lidar[t + 1, :3, 3] - world.world_from_lidar[t, :3, 3])
        if step > 0.1:
            still = pts[stat] @ pose[:3, :3].T + pose[:3, 3]
            d_still = static.compute_distance(o3d.core.Tensor(still.astype(np.float32))).numpy()
            assert np.percentile(d_still, 99) > 0.5 * step
        for agent in world.agents:
            sel = sim["track_id"] == agent.track_id
            if not sel.any():
                continue
            v, tri = transform_mesh(agent.mesh, agent.world_from_box[t + 1])
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(tri.astype(np.uint32)))
            assert np.all(
                scene.compute_distance(o3d.core.Tensor(moved_w[sel].astype(np.float32))).numpy() <= bound
            )
        nxt = tr.read_scan(f"{seq:04d}", t + 1)[:, :3]
        nxt_static = nxt[_sim(root, f"{seq:04d}", t + 1)["track_id"] < 0] if t + 1 < 4 else nxt
        near = np.linalg.norm(moved[stat], axis=1) < 20
        dist, _ = cKDTree(nxt_static).query(moved[stat][near])
        assert np.median(dist) < 0.15


def test_ego_motion_from_written_oxts_matches_sim_truth(root: Path) -> None:
    tr = TrackingRoot(root)
    poses = tr.lidar_poses("0017")
    assert poses is not None
    for t in range(4):
        truth = _sim(root, "0017", t)["lidar_t_SE3_lidar_tm1"]
        np.testing.assert_allclose(ego_motion(poses, t, t + 1).as_matrix(), truth, atol=1e-5)


def test_labels_follow_kitti_rules(root: Path) -> None:
    tr = TrackingRoot(root)
    for seq in tr.sequences():
        df = tr.labels(seq)
        obj = df[df["type"] != "DontCare"]
        dc = df[df["type"] == "DontCare"]
        assert set(obj["type"]) <= {"Car", "Van", "Pedestrian", "Cyclist"}
        assert set(obj["truncated"]) <= {0.0, 1.0, 2.0} and set(obj["occluded"]) <= {0, 1, 2, 3}
        assert (dc["track_id"] == -1).all() and (obj["track_id"] >= 0).all()
        assert ((obj["x2"] > obj["x1"]) & (obj["y2"] > obj["y1"])).all()
        assert (obj["x1"] >= 0).all() and (obj["x2"] <= 1241).all() and (obj["y2"] <= 374).all()
        assert (obj["z"] > 0).all()  # in front of the camera
        for _, track in obj.groupby("track_id"):
            assert track["type"].nunique() == 1
            assert track[["h", "w", "l"]].nunique().max() == 1  # rigid: one size a track
            assert track["frame"].is_unique


def test_scans_look_like_an_hdl64(root: Path) -> None:
    tr = TrackingRoot(root)
    raw = tr.read_scan("0016", 0)
    assert raw.dtype == np.float32 and raw.shape[1] == 4 and len(raw) > 0.8 * 64 * 900
    pts = raw.astype(np.float64)
    r = np.linalg.norm(pts[:, :3], axis=1)
    assert r.max() <= CONFIG.max_range_m + CONFIG.noise_clip_m and r.min() > 0.9
    elev = np.degrees(np.arcsin(pts[:, 2] / r))
    assert elev.max() < 2.1 and elev.min() > -25.0
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() < 1.0 and pts[:, 3].std() > 0.03
    near_ground = (r < 12) & (np.abs(pts[:, 2] + CONFIG.mount_height_m) < 0.5)
    assert near_ground.sum() > 1000
    assert abs(np.median(pts[near_ground, 2]) + CONFIG.mount_height_m) < 0.15


def test_same_seed_same_bytes_whatever_the_workers(
    root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two pool workers (the pool forced on for this small job) and a Dask cluster write the same bytes,
    manifest included."""
    from dask.distributed import LocalCluster

    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    again = synthesize(tmp_path / "w2", CONFIG, SEED, workers=2)
    assert _tree_digest(again) == _tree_digest(root)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        dask = synthesize(tmp_path / "dask", CONFIG, SEED, scheduler=cluster.scheduler_address)
    assert _tree_digest(dask) == _tree_digest(root)
    other = synthesize(
        tmp_path / "s8", SynthConfig(n_seqs=1, n_frames=2, first_seq=16, azimuth_step_deg=0.4), 8
    )
    assert (
        _tree_digest(other)["training/velodyne/0016/000000.bin"]
        != _tree_digest(root)["training/velodyne/0016/000000.bin"]
    )


def test_a_sequence_is_the_same_whichever_others_are_made(root: Path, tmp_path: Path) -> None:
    one = synthesize(
        tmp_path / "one", SynthConfig(n_seqs=1, n_frames=5, first_seq=17, azimuth_step_deg=0.4), SEED
    )
    a, b = _tree_digest(one), _tree_digest(root)
    keys = [k for k in a if "0017" in k]
    assert keys and all(a[k] == b[k] for k in keys)
