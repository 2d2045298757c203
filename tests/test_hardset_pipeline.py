"""`dft hardset` end to end: a small hand-made KITTI root with scans, the real labels, flow on a hard set."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from dft_cli.hardset_cmd import register
from typer.testing import CliRunner

from dft_data.errors import DftInputError
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.geometry import (
    SE3,
    bev_intersection,
    box_motion,
    points_in_boxes,
    points_in_boxes_mask,
    project_boxes,
    rot_z,
    transform_boxes,
)
from dft_data.hardset import HardsetConfig, make_hardset, perturb_boxes, read_perturbations
from dft_data.kitti.calib import read_calib, write_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, lidar_boxes_to_labels, write_tracking_labels
from dft_data.kitti.oxts import world_from_imu_to_oxts, write_oxts
from dft_data.kitti.root import ObjectRoot, TrackingRoot
from dft_data.kitti.velodyne import write_velodyne
from dft_data.synth import SynthConfig, synthesize

SEQS = ("0016", "0017")
FRAMES = 6
MISSING = ("0017", 3)  # a labelled frame without a scan, as sequence 0001 has
MARGIN = HardsetConfig().box_margin
GROUND_Z = -1.75

# Tracks: id, type, lidar box at frame 0 (x y z l w h yaw), velocity (m / frame), yaw rate (rad / frame).
TRACKS = [
    (0, "Car", (12.0, -3.0, -0.93, 4.2, 1.8, 1.6, 0.1), (0.8, 0.0), 0.05),
    (1, "Car", (22.0, 4.0, -0.98, 4.5, 1.9, 1.5, -0.2), (-0.5, 0.1), -0.08),
    (2, "Pedestrian", (9.0, 1.0, -0.85, 0.8, 0.6, 1.75, 1.5), (0.1, 0.05), 0.0),
    (3, "Pedestrian", (9.0, 1.95, -0.85, 0.8, 0.6, 1.75, 1.6), (0.1, 0.05), 0.0),
    (4, "Cyclist", (15.0, 0.5, -0.9, 1.8, 0.6, 1.7, 0.0), (0.6, 0.0), 0.02),
    (5, "Van", (27.0, -6.0, -0.6, 5.0, 2.0, 2.3, 0.05), (0.0, 0.0), 0.0),
]


def _calib(kitti_tracking: Path):
    return read_calib(kitti_tracking / "calib" / "0016.txt")


def _frame_boxes(f: int, s: int) -> np.ndarray:
    b = np.array([t[2] for t in TRACKS], dtype=np.float64)
    v = np.array([t[3] for t in TRACKS])
    b[:, 0] += v[:, 0] * f + s
    b[:, 1] += v[:, 1] * f
    b[:, 6] += np.array([t[4] for t in TRACKS]) * f
    return b


def _cloud(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    local = (rng.random((n, 3)) - 0.5) * box[3:6] * 0.97
    return local @ rot_z(box[6]).T + box[:3]


def build_root(path: Path, kitti_tracking: Path, scans: bool = True, seed: int = 0) -> Path:
    """A two-sequence KITTI tracking root: ground, a wall, clutter around the objects, six tracks, oxts of
    an ego car driving 0.5 m a frame, a DontCare row a frame, and one labelled frame without a scan."""
    calib = _calib(kitti_tracking)
    base = path / "training"
    for s, seq in enumerate(SEQS):
        rng = np.random.default_rng([seed, s])
        write_calib(base / "calib" / f"{seq}.txt", calib)
        world_from_lidar = np.tile(np.eye(4), (FRAMES, 1, 1))
        world_from_lidar[:, 0, 3] = 0.5 * np.arange(FRAMES)
        imu = world_from_lidar @ calib.lidar_SE3_imu.as_matrix()
        write_oxts(base / "oxts" / f"{seq}.txt", world_from_imu_to_oxts(imu, 49.0, 8.4, 110.0))
        rows = []
        for f in range(FRAMES):
            world = _frame_boxes(f, s)
            boxes = transform_boxes(SE3.from_matrix(world_from_lidar[f]).inverse(), world)
            _, share, _ = project_boxes(boxes, calib.cam_from_lidar, calib.P2)
            rows.append(
                lidar_boxes_to_labels(
                    boxes, calib, [t[1] for t in TRACKS], [t[0] for t in TRACKS], f,
                    truncated=(share > 0.5).astype(float), occluded=np.arange(len(TRACKS)) % 3,
                )
            )
            dontcare = rows[-1].iloc[:1].copy()
            dontcare.loc[:, ["track_id", "type", "truncated", "occluded"]] = [-1, "DontCare", -1, -1]
            dontcare.loc[:, "alpha"] = -10.0
            dontcare.loc[:, ["x1", "y1", "x2", "y2"]] = [500.0 + f, 170.0, 540.0, 190.0]
            dontcare.loc[:, ["h", "w", "l", "x", "y", "z", "ry"]] = [-1, -1, -1, -1000, -1000, -1000, -10]
            rows.append(dontcare)
            if not scans or (seq, f) == MISSING:
                continue
            gx, gy = np.meshgrid(np.arange(2.0, 40.0, 0.4), np.arange(-12.0, 12.0, 0.4))
            ground = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, GROUND_Z)])
            wall = np.column_stack([rng.uniform(0, 40, 800), np.full(800, 9.0), rng.uniform(-1.7, 2.0, 800)])
            clutter = np.concatenate([_cloud(rng, b + [0, 0, 0, 2.0, 2.0, 0, 0], 150) for b in boxes])
            objects = np.concatenate([_cloud(rng, b, 250) for b in boxes])
            pts = np.concatenate([ground, wall, clutter, objects])
            pts = pts[rng.permutation(len(pts))]
            scan = np.column_stack([pts, rng.random(len(pts))])
            write_velodyne(base / "velodyne" / seq / f"{f:06d}.bin", scan)
        write_tracking_labels(base / "label_02" / f"{seq}.txt", pd.concat(rows, ignore_index=True))
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, kitti_tracking: Path) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("hardset")
    root = build_root(tmp / "root", kitti_tracking)
    out = tmp / "hard"
    make_hardset(TrackingRoot(root), out, HardsetConfig(), sequences=SEQS, seed=5, workers=1)
    return {"tmp": tmp, "root": root, "out": out}


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_output_is_a_complete_root_with_manifest(world: dict[str, Path]) -> None:
    out = TrackingRoot(world["out"])
    assert out.nested and out.sequences() == list(SEQS)
    src = TrackingRoot(world["root"])
    manifest = json.loads((world["out"] / "manifest.json").read_text())
    assert manifest["complete"] and manifest["options"]["seed"] == 5 and manifest["method"] == "uniform"
    for seq in SEQS:
        assert out.calib_path(seq).read_bytes() == src.calib_path(seq).read_bytes()
        assert out.oxts_path(seq).read_bytes() == src.oxts_path(seq).read_bytes()
        assert out.scan_frames(seq) == src.scan_frames(seq)
        entry = manifest["sequences"][seq]
        assert entry["targets"] == FRAMES * len(TRACKS) and entry["label_rows"] == FRAMES * (len(TRACKS) + 1)
        assert entry["points_removed"] == entry["points_in"] - entry["points_out"] > 0
    assert manifest["sequences"]["0017"]["missing_scans"] == [3]
    assert manifest["counts"]["redraws"] > 0  # the two pedestrians walk 15 cm apart


def _perturbed_boxes(root: Path, out: Path, seq: str) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """Original labels (no DontCare), their lidar boxes and the boxes moved by perturbations.csv."""
    src = TrackingRoot(root)
    labels = src.labels(seq)
    labels = labels[labels["type"] != "DontCare"].reset_index(drop=True)
    boxes = labels_to_lidar_boxes(labels, src.calib(seq))
    table = read_perturbations(out / "perturbations.csv")
    table = table[table["seq"] == seq]
    merged = labels[["frame", "track_id"]].merge(table, on=["frame", "track_id"], how="left", validate="1:1")
    assert not merged[["dx_m", "dy_m", "dyaw_deg"]].isna().any().any()
    p = np.column_stack([merged["dx_m"], merged["dy_m"], np.radians(merged["dyaw_deg"])])
    return labels, boxes, perturb_boxes(boxes, p)


def test_perturbations_are_in_range_one_per_target_and_frame(world: dict[str, Path]) -> None:
    table = read_perturbations(world["out"] / "perturbations.csv")
    assert len(table) == len(SEQS) * FRAMES * len(TRACKS)
    assert not table.duplicated(["seq", "frame", "track_id"]).any()
    assert np.hypot(table["dx_m"], table["dy_m"]).max() <= 0.5 + 1e-9
    assert table["dyaw_deg"].abs().max() <= 20.0 + 1e-9
    assert (table["dyaw_deg"] > 0).any() and (table["dyaw_deg"] < 0).any()


def test_labels_round_trip_to_the_perturbed_boxes(world: dict[str, Path]) -> None:
    out = TrackingRoot(world["out"])
    src = TrackingRoot(world["root"])
    for seq in SEQS:
        labels, boxes, moved = _perturbed_boxes(world["root"], world["out"], seq)
        new = out.labels(seq)
        old = src.labels(seq)
        assert len(new) == len(old)
        dc_new, dc_old = new[new["type"] == "DontCare"], old[old["type"] == "DontCare"]
        pd.testing.assert_frame_equal(dc_new, dc_old)
        boxed = new[new["type"] != "DontCare"].reset_index(drop=True)
        pd.testing.assert_frame_equal(boxed[["frame", "track_id", "type", "occluded"]],
                                      labels[["frame", "track_id", "type", "occluded"]])
        assert np.allclose(labels_to_lidar_boxes(boxed, out.calib(seq)), moved, atol=2e-5)
        for f in range(FRAMES):
            at = (labels["frame"] == f).to_numpy()
            was = bev_intersection(boxes[at], boxes[at]) > 0
            now = bev_intersection(moved[at], moved[at]) > 0
            np.fill_diagonal(now, False)
            assert not (now & ~was).any()


def _grown(boxes: np.ndarray) -> np.ndarray:
    """Boxes with length and width grown by MARGIN on each side, height unchanged."""
    return boxes + np.array([0.0, 0.0, 0.0, 2 * MARGIN, 2 * MARGIN, 0.0, 0.0])


def check_scans(root: Path, out: Path, seqs: tuple[str, ...] | list[str], min_points: int) -> int:
    """Assert every output scan against an independent expectation; returns the points removed."""
    src, dst = TrackingRoot(root), TrackingRoot(out)
    removed = 0
    for seq in seqs:
        labels, boxes, moved = _perturbed_boxes(root, out, seq)
        for f in src.scan_frames(seq):
            at = (labels["frame"] == f).to_numpy()
            b_old, b_new = boxes[at], moved[at]
            pin = np.asarray(src.read_scan(seq, f))
            pout = np.asarray(dst.read_scan(seq, f))
            # Move each object's points box by box with its SE3, then drop every point that lies in a box
            # (length and width grown by the margin, as the flow labeller grows them) that is not its own.
            owner = points_in_boxes(pin, _grown(b_old))
            expect = pin.copy()
            for j in range(len(b_old)):
                sel = owner == j
                motion = box_motion(b_old[j], b_new[j])
                expect[sel, :3] = motion.transform_from(pin[sel, :3]).astype(np.float32)
            near = np.flatnonzero(points_in_boxes(expect, np.concatenate([b_old, b_new]), 2 * MARGIN) >= 0)
            foreign = points_in_boxes_mask(expect[near], _grown(b_new))
            foreign &= owner[near][:, None] != np.arange(len(b_new))[None, :]
            keep = np.ones(len(pin), dtype=bool)
            keep[near[foreign.any(axis=1)]] = False
            assert np.allclose(pout, expect[keep], atol=2e-6)
            removed += int((~keep).sum())
            # Every kept point lies in at most its own box, and each object keeps its points.
            kept_owner = owner[keep]
            in_new = points_in_boxes_mask(pout, _grown(b_new))
            assert not (in_new & (kept_owner[:, None] != np.arange(len(b_new))[None, :])).any()
            counts = np.bincount(kept_owner[kept_owner >= 0], minlength=len(b_new))
            assert np.all(counts[np.bincount(owner[owner >= 0], minlength=len(b_new)) >= min_points] > 0)
            # Points outside every box, before and after, are untouched bit for bit.
            bg = (owner < 0) & keep
            assert np.array_equal(pout[bg[keep]], pin[bg])
    return removed


def test_scans_hold_each_object_in_its_new_box_only(world: dict[str, Path]) -> None:
    assert check_scans(world["root"], world["out"], SEQS, min_points=200) > 0


def test_synthetic_lidar_world(tmp_path: Path) -> None:
    root = synthesize(tmp_path / "synth", SynthConfig(n_seqs=1, n_frames=3, first_seq=16), seed=3)
    manifest = make_hardset(TrackingRoot(root), tmp_path / "hard", HardsetConfig(), sequences=["0016"],
                            seed=1)
    assert manifest["counts"]["targets"] > 0 and manifest["counts"]["scans"] == 3
    removed = check_scans(root, tmp_path / "hard", ["0016"], min_points=1)
    assert removed == manifest["counts"]["points_removed"] > 0


def test_real_kitti_scans(kitti_object: Path, tmp_path: Path) -> None:
    """The three real object-dataset frames (real HDL-64E scans and labels), each as a one-frame sequence."""
    obj = ObjectRoot(kitti_object)
    seqs = []
    for k, f in enumerate(obj.frames()):
        seq = f"{k:04d}"
        labels = obj.labels(f)
        labels.insert(0, "track_id", np.where(labels["type"] == "DontCare", -1, np.arange(len(labels))))
        labels.insert(0, "frame", 0)
        labels["type"] = labels["type"].replace("Person_sitting", "Person")
        base = tmp_path / "root" / "training"
        write_tracking_labels(base / "label_02" / f"{seq}.txt", labels)
        write_calib(base / "calib" / f"{seq}.txt", obj.calib(f))
        write_velodyne(base / "velodyne" / seq / "000000.bin", np.asarray(obj.read_scan(f)))
        seqs.append(seq)
    manifest = make_hardset(TrackingRoot(tmp_path / "root"), tmp_path / "hard", HardsetConfig(),
                            sequences=seqs, seed=2)
    assert manifest["counts"]["points_in"] > 300_000
    removed = check_scans(tmp_path / "root", tmp_path / "hard", seqs, min_points=20)
    assert removed == manifest["counts"]["points_removed"] > 0


def test_byte_identical_for_any_worker_count_and_per_seed(
    world: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)  # a pool even for this small job
    tmp = world["tmp"]
    make_hardset(TrackingRoot(world["root"]), tmp / "w2", HardsetConfig(), sequences=SEQS, seed=5, workers=2)
    assert _files(tmp / "w2") == _files(world["out"])
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        make_hardset(TrackingRoot(world["root"]), tmp / "dask", HardsetConfig(), sequences=SEQS, seed=5,
                     scheduler=cluster.scheduler_address)
    assert _files(tmp / "dask") == _files(world["out"])
    make_hardset(TrackingRoot(world["root"]), tmp / "s6", HardsetConfig(), sequences=SEQS, seed=6, workers=1)
    csv = "perturbations.csv"
    assert (tmp / "s6" / csv).read_bytes() != (world["out"] / csv).read_bytes()


def test_rerun_resumes_and_refuses_other_options(world: dict[str, Path]) -> None:
    out = world["tmp"] / "resume"
    shutil.copytree(world["out"], out)
    gone = out / "training" / "velodyne" / "0016" / "000002.bin"
    kept = out / "training" / "velodyne" / "0016" / "000004.bin"
    gone.unlink()
    before = kept.stat().st_mtime_ns
    make_hardset(TrackingRoot(world["root"]), out, HardsetConfig(), sequences=SEQS, seed=5, workers=1)
    assert kept.stat().st_mtime_ns == before
    assert _files(out) == _files(world["out"])
    with pytest.raises(DftInputError, match="other options"):
        make_hardset(TrackingRoot(world["root"]), out, HardsetConfig(max_trans=0.3), sequences=SEQS, seed=5)
    stale = out / "training" / "velodyne" / "0016" / ".000001.bin.k2j4h5g6.tmp"  # left by a killed run
    stale.write_bytes(b"x" * 64)
    new = make_hardset(TrackingRoot(world["root"]), out, HardsetConfig(max_trans=0.3), sequences=SEQS, seed=5,
                       overwrite=True)
    assert new["options"]["max_trans"] == 0.3 and not stale.exists()
    assert kept.stat().st_mtime_ns != before
    assert (out / "perturbations.csv").read_bytes() != (world["out"] / "perturbations.csv").read_bytes()


@pytest.mark.parametrize("workers", [1, 2])
def test_bad_scan_names_its_file(
    world: dict[str, Path], workers: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    bad = world["tmp"] / f"bad_scan_root{workers}"
    shutil.copytree(world["root"], bad)
    scan = bad / "training" / "velodyne" / "0016" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-3])
    out = world["tmp"] / f"bad_scan_out{workers}"
    with pytest.raises(DftInputError, match="000001.bin.*multiple of 16"):
        make_hardset(TrackingRoot(bad), out, HardsetConfig(), sequences=SEQS, seed=5, workers=workers)
    assert not list(out.rglob("*.tmp"))


def test_label_only_root_gives_the_same_labels(world: dict[str, Path], kitti_tracking: Path) -> None:
    tmp = world["tmp"]
    root = build_root(tmp / "labels_only_root", kitti_tracking, scans=False)
    manifest = make_hardset(TrackingRoot(root), tmp / "labels_only", HardsetConfig(), sequences=SEQS, seed=5)
    assert all(e["label_only"] and e["scans"] == 0 for e in manifest["sequences"].values())
    assert not (tmp / "labels_only" / "training" / "velodyne").exists()
    for name in ["perturbations.csv", *(f"training/label_02/{s}.txt" for s in SEQS)]:
        assert (tmp / "labels_only" / name).read_bytes() == (world["out"] / name).read_bytes()


def test_flow_on_a_hard_set_is_the_perturbation_plus_the_original_motion(world: dict[str, Path]) -> None:
    flow_dir = world["tmp"] / "flow"
    run_flow(TrackingRoot(world["out"]), flow_dir, FlowConfig(box_margin=MARGIN), sequences=["0016"])
    out = TrackingRoot(world["out"])
    labels, boxes, moved = _perturbed_boxes(world["root"], world["out"], "0016")
    checked = 0
    for tm1 in range(FRAMES - 1):
        t = tm1 + 1
        with np.load(flow_dir / "0016" / f"{tm1:06d}.npz") as z:
            flow, valid, track = z["flow"], z["valid"], z["track_id"]
        p = np.asarray(out.read_scan("0016", tm1))[:, :3].astype(np.float64)
        for tid in range(len(TRACKS)):
            is_track = (labels["track_id"] == tid).to_numpy()
            i0 = np.flatnonzero((labels["frame"] == tm1).to_numpy() & is_track)[0]
            i1 = np.flatnonzero((labels["frame"] == t).to_numpy() & is_track)[0]
            # Hard pose = perturbation o original pose: undo the perturbation of t-1, apply the original
            # motion, then the perturbation of t.
            expected_motion = (
                box_motion(boxes[i1], moved[i1])
                @ box_motion(boxes[i0], boxes[i1])
                @ box_motion(moved[i0], boxes[i0])
            )
            sel = track == tid
            assert valid[sel].all() and sel.sum() >= 200
            assert np.allclose(p[sel] + flow[sel], expected_motion.transform_from(p[sel]), atol=1e-4)
            checked += int(sel.sum())
    assert checked > 5000


def _cli() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def main() -> None:
        """dft"""

    register(app)
    return app


def test_cli_writes_a_hard_set_and_reports_bad_input(world: dict[str, Path]) -> None:
    tmp = world["tmp"]
    runner = CliRunner()
    args = ["hardset", str(world["root"]), str(tmp / "cli"), "--seed", "5", "--no-progress"]
    res = runner.invoke(_cli(), args)
    assert res.exit_code == 0, res.output
    csv = "perturbations.csv"
    assert (tmp / "cli" / csv).read_bytes() == (world["out"] / csv).read_bytes()
    res = runner.invoke(_cli(), ["hardset", str(world["root"]), str(tmp / "cli_g"), "--dist", "gaussian",
                                 "--clip-sigmas", "2", "--seqs", "16", "--classes", "car", "--no-progress"])
    assert res.exit_code == 0, res.output
    table = read_perturbations(tmp / "cli_g" / "perturbations.csv")
    assert len(table) == FRAMES * 2 and set(table["track_id"]) == {0, 1}
    assert np.all(np.abs(table[["dx_m", "dy_m"]].to_numpy()) <= 1.0 + 1e-9)
    bad = tmp / "bad_root"
    shutil.copytree(world["root"], bad, ignore=shutil.ignore_patterns("velodyne"))
    label = bad / "training" / "label_02" / "0016.txt"
    lines = label.read_text().splitlines()
    lines[2] = lines[2].replace("Car", "Carr", 1).replace("Pedestrian", "Pedestrain", 1)
    label.write_text("\n".join(lines) + "\n")
    res = runner.invoke(_cli(), ["hardset", str(bad), str(tmp / "cli_bad"), "--no-progress"])
    assert res.exit_code == 2
    assert "0016.txt:3" in res.output and "Traceback" not in res.output
    res = runner.invoke(_cli(), ["hardset", str(world["root"]), str(tmp / "cli_bad2"), "--dist", "cauchy"])
    assert res.exit_code == 2 and "--dist" in res.output


def test_real_labels_label_only_keeps_every_row(kitti_tracking: Path, tmp_path: Path) -> None:
    seqs = ["0016", "0017"]
    make_hardset(TrackingRoot(kitti_tracking), tmp_path, HardsetConfig(), sequences=seqs, seed=0)
    src, out = TrackingRoot(kitti_tracking), TrackingRoot(tmp_path)
    table = read_perturbations(tmp_path / "perturbations.csv")
    for seq in seqs:
        old, new = src.labels(seq), out.labels(seq)
        assert len(new) == len(old)
        keep_cols = ["frame", "track_id", "type", "occluded", "h", "w", "l"]
        pd.testing.assert_frame_equal(new[keep_cols], old[keep_cols])
        dc = (old["type"] == "DontCare").to_numpy()
        pd.testing.assert_frame_equal(new[dc], old[dc])
        boxed_old = old[~dc].reset_index(drop=True)
        t = table[table["seq"] == seq]
        keys = ["frame", "track_id"]
        merged = boxed_old[keys].merge(t, on=keys, how="left", validate="1:1")
        p = np.column_stack([merged["dx_m"], merged["dy_m"], np.radians(merged["dyaw_deg"])])
        expect = perturb_boxes(labels_to_lidar_boxes(boxed_old, src.calib(seq)), p)
        got = labels_to_lidar_boxes(new[~dc], out.calib(seq))
        assert np.allclose(got[:, :6], expect[:, :6], atol=2e-5)
        assert np.allclose(np.angle(np.exp(1j * (got[:, 6] - expect[:, 6]))), 0.0, atol=2e-5)
        assert out.calib_path(seq).read_bytes() == src.calib_path(seq).read_bytes()
