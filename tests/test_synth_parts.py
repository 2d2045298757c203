"""Parts of the synthetic world: scanner pattern, paths and driving, meshes, labelling rules, reruns, CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from dft_cli.main import app
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dft_data.errors import DftInputError
from dft_data.geometry import project_boxes
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.velodyne import write_velodyne
from dft_data.synth import SynthConfig, build_world, synthesize, template_calib, writer
from dft_data.synth.agents import Agent, poses_from_path
from dft_data.synth.labels import frame_labels, lidar_boxes_at, occlusion_level, truncation_level
from dft_data.synth.lidar import HDL64_ELEVATIONS_DEG, Scanner, beam_directions
from dft_data.synth.paths import Driving, drive, grid_route, route_path, with_stops
from dft_data.synth.scene import Ground, ground_mesh
from dft_data.synth.shapes import object_mesh
from dft_data.synth.world import SequenceWorld
from dft_data.synth.writer import PARTIAL_DIR


def test_beam_pattern_is_an_hdl64() -> None:
    d = beam_directions(0.17)
    n_az = round(360 / 0.17)
    assert d.shape == (64 * n_az, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    elev = np.degrees(np.arcsin(d[:, 2])).reshape(64, n_az)
    np.testing.assert_allclose(elev[:, 0], HDL64_ELEVATIONS_DEG)
    assert elev.max() == pytest.approx(2.0) and elev.min() == pytest.approx(-24.9)
    az = np.degrees(np.arctan2(d[:n_az, 1], d[:n_az, 0]))
    step = np.diff(np.unwrap(np.radians(az)))
    np.testing.assert_allclose(np.degrees(step), -360 / n_az, atol=1e-9)  # clockwise sweep


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 10_000),
    st.floats(-8.0, 8.0),
    st.floats(2.0, 12.0),
    st.floats(1.0, 12.0),
    st.floats(0.0, 0.6),
)
def test_route_paths_are_continuous_unit_speed(
    seed: int, offset: float, r_left: float, r_right: float, frac: float
) -> None:
    rng = np.random.default_rng(seed)
    nodes = grid_route(rng, (0, 0), int(rng.integers(4)), 5)
    path, corners = route_path(nodes, 70.0, offset, r_left, r_right, frac)
    assert np.all(path.length >= 0) and np.all(np.diff(corners) > 0)
    s = np.linspace(0.0, path.total_length, 4001)
    xy, h = path.pose_at(s)
    ds = s[1] - s[0]
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert np.all(step <= ds + 1e-9) and np.all(step >= ds * np.cos(ds / min(r_left, r_right)) - 1e-9)
    # the heading is the direction of travel
    travel = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    mid = h[:-1] + 0.5 * np.angle(np.exp(1j * (h[1:] - h[:-1])))
    assert np.max(np.abs(np.angle(np.exp(1j * (travel - mid))))) < ds / min(r_left, r_right) + 1e-9
    # away from the junctions the path keeps its lateral offset from the grid line
    off = np.abs(xy - np.round(xy / 70) * 70)
    away = off.max(axis=1) > max(r_left, r_right) + abs(offset) + 1.0
    assert away.any() and np.allclose(off.min(axis=1)[away], abs(offset), atol=1e-6)


def test_driving_respects_speeds_accelerations_and_stops() -> None:
    rng = np.random.default_rng(3)
    nodes = grid_route(rng, (0, 0), 0, 4, p_straight=0.0)
    path, corners = route_path(nodes, 70.0, -1.8, 11.0, 7.0)
    path = with_stops(path, np.array([corners[0] - 14.0]), np.array([2.0]))
    driving = Driving(np.array([12.0]), 0.0, 2.0, 3.0, 2.5)
    s, v = drive(path, driving, 300, 0.1, 6.0)
    assert np.all(np.diff(s) >= -1e-12) and v.max() <= 12.0 + 1e-9
    acc = np.diff(v) / 0.1
    assert acc.max() <= 2.0 + 1e-6 and acc.min() >= -6.0 - 1e-6
    stopped = np.nonzero(v == 0.0)[0]
    assert len(stopped) >= 19  # two seconds halted
    assert abs(s[stopped[0]] - (corners[0] - 14.0)) < 0.1
    # in the curves the lateral acceleration stays within the limit
    xy, h = path.pose_at(s)
    yaw_rate = np.abs(np.diff(np.unwrap(h))) / 0.1
    assert np.max(yaw_rate * v[:-1]) <= 2.5 * 1.1
    assert np.degrees(yaw_rate.max()) > 20.0


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["Car", "Van", "Truck", "Pedestrian", "Person", "Cyclist", "Misc"]),
    st.floats(0.4, 12.0),
    st.floats(0.3, 3.0),
    st.floats(0.8, 4.0),
    st.floats(0.0, 0.08),
)
def test_object_meshes_stay_inside_their_shrunk_box(
    kind: str, length: float, width: float, height: float, inset: float
) -> None:
    inset = min(inset, 0.2 * min(length, width, height))
    v, t = object_mesh(kind, length, width, height, inset)
    assert t.min() >= 0 and t.max() < len(v)
    assert np.all(np.abs(v) <= np.array([length, width, height]) / 2 - inset + 1e-9)


def test_worlds_have_sharply_turning_visible_cars() -> None:
    """Flow-label tests rely on cars yawing several degrees a frame inside the camera view."""
    config = SynthConfig(n_seqs=1, n_frames=40, azimuth_step_deg=1.0)
    for seq in range(3):
        world = build_world(config, 11, seq)
        calib = world.calib
        best = 0.0
        for t in range(config.n_frames - 1):
            boxes, present = lidar_boxes_at(world, t)
            _, _, visible = project_boxes(boxes, calib.cam_from_lidar, calib.P2)
            for i, a in enumerate(world.agents):
                if a.kind != "Car" or not (visible[i] and present[i]):
                    continue
                p0, p1 = a.world_from_box[t], a.world_from_box[t + 1]
                dyaw = np.arctan2(p1[1, 0], p1[0, 0]) - np.arctan2(p0[1, 0], p0[0, 0])
                best = max(best, abs(np.degrees(np.angle(np.exp(1j * dyaw)))))
        assert best >= 2.5, (seq, best)  # >= 25 deg/s at 10 Hz


def test_truncation_and_occlusion_levels() -> None:
    np.testing.assert_array_equal(
        truncation_level(np.array([0.0, 0.019, 0.02, 0.49, 0.5, 1.0])), [0, 0, 1, 1, 2, 2]
    )
    np.testing.assert_array_equal(
        occlusion_level(np.array([20, 19, 18, 10, 9, 2, 1, 0]), np.full(8, 20)), [0, 0, 1, 1, 2, 2, 3, 3]
    )


def _flat_world(boxes: list[tuple[float, float, float]], config: SynthConfig) -> SequenceWorld:
    """A ground plane and cars (x, y, yaw) in a static ego's lidar frame (lidar 1.73 m up)."""
    ground = Ground(np.zeros(2), np.zeros((1, 2)), np.zeros(1), np.ones(1))
    static = {"ground": ground_mesh(ground, np.array([-150.0, -150.0]), np.array([150.0, 150.0]), cell=10.0)}
    ego = poses_from_path(np.zeros((1, 2)), np.zeros(1), np.full(1, config.mount_height_m))
    agents = []
    for k, (x, y, yaw) in enumerate(boxes):
        dims = (4.2, 1.7, 1.5)
        pose = poses_from_path(np.array([[x, y]]), np.array([yaw]), np.array([0.75]))
        agents.append(
            Agent(
                k,
                "Car",
                dims,
                pose,
                np.ones(1, dtype=bool),
                object_mesh("Car", *dims, config.noise_clip_m),
                0.3,
            )
        )
    return SequenceWorld("0000", template_calib(), ego, static, agents, None)


def test_labelling_rules_on_a_hand_built_scene() -> None:
    config = SynthConfig(n_seqs=1, n_frames=1, azimuth_step_deg=0.2)
    # 0: clear at 12 m; 1: right behind 0 (occluded); 2: far (DontCare); 3: behind the ego (not labelled);
    # 4: at the image's left edge (truncated)
    world = _flat_world(
        [(12.0, 0.0, 0.0), (19.0, 0.3, 0.0), (90.0, 10.0, 0.0), (-15.0, 0.0, 0.0), (6.0, 6.5, 0.0)], config
    )
    scan = Scanner(world, config).render(0, np.random.default_rng(0))
    labels = frame_labels(world, 0, scan.hits, scan.expected, config)
    objects = labels[labels["type"] != "DontCare"].set_index("track_id")
    assert sorted(objects.index) == [0, 1, 4]
    assert objects.loc[0, "occluded"] == 0 and objects.loc[0, "truncated"] == 0
    assert objects.loc[1, "occluded"] >= 1
    assert objects.loc[4, "truncated"] >= 1
    dontcare = labels[labels["type"] == "DontCare"]
    assert len(dontcare) == 1 and dontcare["track_id"].iloc[0] == -1
    assert scan.hits[3] > 0  # hit by the lidar, but outside the camera view
    assert scan.expected[1] > scan.hits[1] > 0 and scan.hits[0] == scan.expected[0]
    # an object point's id is its actor; ground points near the car are static
    car0 = scan.points[scan.track_id == 0]
    assert np.all(np.abs(car0[:, 0] - 12.0) <= 2.1) and np.all(np.abs(car0[:, 1]) <= 0.85)


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


class _Interrupt(Exception):
    pass


def test_rerun_resumes_an_interrupted_sequence_and_skips_finished_frames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = SynthConfig(n_seqs=1, n_frames=4, azimuth_step_deg=1.0)
    clean = synthesize(tmp_path / "clean", config, 5)
    root = tmp_path / "resumed"
    scans: list[Path] = []

    def crash_on_the_third_scan(path: Path, points: np.ndarray) -> None:
        if len(scans) == 2:
            raise _Interrupt
        scans.append(path)
        write_velodyne(path, points)

    with monkeypatch.context() as m:
        m.setattr(writer, "write_velodyne", crash_on_the_third_scan)
        with pytest.raises(_Interrupt):
            synthesize(root, config, 5)
    partial = sorted(p.name for p in (root / PARTIAL_DIR / "0000").iterdir())
    assert partial == ["000000.npz", "000001.npz"]
    assert not (root / "training" / "label_02" / "0000.txt").exists()
    assert json.loads((root / "manifest.json").read_text())["complete"] is False
    assert not writer.finished_root(root, config, 5)
    first = root / "training" / "velodyne" / "0000" / "000000.bin"
    stamp = first.stat().st_mtime_ns
    stale = root / "training" / "sim_flow" / "0000" / ".000002.npz.ugo02l12.tmp"  # left by a killed run
    stale.write_bytes(b"half a file")
    synthesize(root, config, 5)
    assert first.stat().st_mtime_ns == stamp and not stale.exists()
    assert _digest(root) == _digest(clean)
    # a finished root is left alone
    assert writer.finished_root(root, config, 5) and not writer.finished_root(root, config, 6)
    label = root / "training" / "label_02" / "0000.txt"
    stamp = label.stat().st_mtime_ns
    synthesize(root, config, 5)
    assert label.stat().st_mtime_ns == stamp
    assert not (root / PARTIAL_DIR).exists()
    assert _digest(root) == _digest(clean)


def test_rerun_with_other_options_is_refused_unless_overwrite(tmp_path: Path) -> None:
    config = SynthConfig(n_seqs=2, n_frames=2, azimuth_step_deg=2.0)
    root = synthesize(tmp_path / "root", config, 5)
    before = _digest(root)
    with pytest.raises(DftInputError, match=r"manifest.json: written with other options \(seed 5 -> 6\)"):
        synthesize(root, config, 6)
    with pytest.raises(DftInputError, match="azimuth_step_deg 2.0 -> 3.0"):
        synthesize(root, SynthConfig(n_seqs=2, n_frames=2, azimuth_step_deg=3.0), 5)
    assert _digest(root) == before
    # --overwrite: a root of the new options only (sequence 0001 of the old run is gone)
    one = SynthConfig(n_seqs=1, n_frames=2, azimuth_step_deg=2.0)
    synthesize(root, one, 6, overwrite=True)
    assert _digest(root) == _digest(synthesize(tmp_path / "fresh", one, 6))
    assert TrackingRoot(root).sequences() == ["0000"]


def test_overwrite_removes_the_frames_of_a_half_written_sequence(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    old = SynthConfig(n_seqs=2, n_frames=3, azimuth_step_deg=2.0)
    root = tmp_path / "root"
    scans: list[Path] = []

    def crash_on_the_fifth_scan(path: Path, points: np.ndarray) -> None:
        if len(scans) == 4:
            raise _Interrupt
        scans.append(path)
        write_velodyne(path, points)

    with monkeypatch.context() as m:
        m.setattr(writer, "write_velodyne", crash_on_the_fifth_scan)
        with pytest.raises(_Interrupt):
            synthesize(root, old, 5)
    half = root / "training" / "velodyne" / "0001" / "000000.bin"
    assert half.is_file() and (root / PARTIAL_DIR / "0001" / "000000.npz").is_file()
    assert sorted(json.loads((root / "manifest.json").read_text())["units"]) == ["0000"]
    # other options and --overwrite: sequence 0001, never finished, leaves nothing behind
    new = SynthConfig(n_seqs=1, n_frames=2, azimuth_step_deg=2.0)
    synthesize(root, new, 6, overwrite=True)
    assert _digest(root) == _digest(synthesize(tmp_path / "fresh", new, 6))
    assert not half.exists() and TrackingRoot(root).sequences() == ["0000"]


def test_config_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        SynthConfig(n_pedestrians=-1)
    with pytest.raises(ValueError):
        SynthConfig(azimuth_step_deg=0.0)
    with pytest.raises(ValueError):
        SynthConfig(dropout=1.0)
    with pytest.raises(ValueError, match="range_noise_m"):
        SynthConfig(range_noise_m=0.2)
    assert SynthConfig().sequence_names() == ["0000", "0001"]
    assert SynthConfig(first_seq=16, n_seqs=3).sequence_names() == ["0016", "0017", "0018"]


def test_cli_writes_a_root_and_reports_bad_input(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "cli"
    result = runner.invoke(
        app,
        [
            "synth",
            str(out),
            "--num-seqs",
            "1",
            "--frames",
            "2",
            "--seed",
            "3",
            "--azimuth-step",
            "1.5",
            "--pedestrians",
            "2",
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (out / "training" / "label_02" / "0000.txt").exists()
    assert (out / "training" / "velodyne" / "0000" / "000001.bin").exists()
    args = ["synth", str(out), "--num-seqs", "1", "--frames", "2", "--azimuth-step", "1.5",
            "--pedestrians", "2", "--no-progress"]
    refused = runner.invoke(app, [*args, "--seed", "4"], env={"COLUMNS": "300"})
    assert refused.exit_code == 2 and len(refused.output.strip().splitlines()) == 1
    assert "manifest.json" in refused.output and "seed 3 -> 4" in refused.output
    replaced = runner.invoke(app, [*args, "--seed", "4", "--overwrite", "--workers", "2"])
    assert replaced.exit_code == 0, replaced.output
    assert json.loads((out / "manifest.json").read_text())["options"]["seed"] == 4
    bad = runner.invoke(
        app, ["synth", str(tmp_path / "x"), "--from-labels", str(tmp_path / "nowhere"), "--no-progress"]
    )
    assert bad.exit_code == 2 and "nowhere" in bad.output and "error" in bad.output
    bad = runner.invoke(app, ["synth", str(tmp_path / "y"), "--azimuth-step", "0", "--no-progress"])
    assert bad.exit_code == 2 and "azimuth_step_deg" in bad.output


def test_cli_seqs_is_a_list_of_sequence_names(tmp_path: Path, kitti_tracking: Path) -> None:
    runner = CliRunner()
    quick = ["--frames", "2", "--azimuth-step", "2.0", "--no-progress"]
    named = runner.invoke(app, ["synth", str(tmp_path / "named"), "--seqs", "16,17", *quick])
    assert named.exit_code == 0, named.output
    assert sorted(p.name for p in (tmp_path / "named" / "training" / "label_02").iterdir()) == [
        "0016.txt", "0017.txt"]
    gap = runner.invoke(app, ["synth", str(tmp_path / "gap"), "--seqs", "1,3", *quick])
    assert gap.exit_code == 2 and "consecutive" in gap.output
    labels = str(kitti_tracking / "label_02")
    replay = runner.invoke(app, ["synth", str(tmp_path / "replay"), "--from-labels", labels, "--seqs", "16",
                                 *quick])
    assert replay.exit_code == 0, replay.output
    assert [p.name for p in (tmp_path / "replay" / "training" / "label_02").iterdir()] == ["0016.txt"]
    shifted = runner.invoke(app, ["synth", str(tmp_path / "r2"), "--from-labels", labels, "--first-seq", "16",
                                  *quick])
    assert shifted.exit_code == 2 and "--seqs" in shifted.output
