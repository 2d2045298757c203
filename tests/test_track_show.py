"""`dft track-show`: the FP / miss / ID-switch rule (by hand and against TrackEval's CLEAR), what is drawn,
the files written (valid PNG / PDF / GIF, deterministic), camera overlays and refusals."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trackeval
import typer
from dft_cli import viz_cmd
from helpers import build_world
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from PIL import Image
from typer.testing import CliRunner

from dft_bench.viz.draw import View, choose_view, draw_bev, draw_image, track_colour
from dft_bench.viz.events import clear_matches
from dft_bench.viz.scene import NOT_SCORED, ShowSequence, load_sequence
from dft_bench.viz.track_show import ShowConfig, find_ffmpeg, parse_frames, strip_frames, track_show
from dft_data.errors import DftInputError
from dft_data.geometry import project_boxes
from dft_data.kitti import TrackingRoot, write_tracking_labels

FRAMES = 16


def _a(*v: float) -> np.ndarray:
    return np.array(v)


def test_clear_matches_by_hand() -> None:
    gt = [_a(1, 2), _a(1, 2), _a(1), _a(1, 2), _a(1), _a()]
    trk = [_a(10, 11), _a(10, 12), _a(10, 13), _a(), _a(13), _a(14)]
    sim = [
        np.array([[0.9, 0.0], [0.0, 0.8]]),
        np.array([[0.9, 0.0], [0.0, 0.7]]),  # object 2 now tracked by 12: a switch
        np.array([[0.6, 0.95]]),  # 10 keeps object 1 (continuity) though 13 overlaps more: 13 is an FP
        np.zeros((2, 0)),  # nothing tracked: two misses
        np.array([[0.9]]),  # object 1 by 13, last matched to 10: a switch
        np.zeros((0, 1)),  # no ground truth: an FP
    ]
    m = clear_matches(gt, trk, sim, 0.5)
    assert [f.gt_match.tolist() for f in m] == [[0, 1], [0, 1], [0], [-1, -1], [0], []]
    assert [f.trk_match.tolist() for f in m] == [[0, 1], [0, 1], [0, -1], [], [0], [-1]]
    assert [f.idsw.nonzero()[0].tolist() for f in m] == [[], [1], [], [], [0], []]
    assert [(f.tp, f.fp, f.misses, f.switches) for f in m] == [
        (2, 0, 0, 0), (2, 0, 0, 1), (1, 1, 0, 0), (0, 0, 2, 0), (1, 0, 0, 1), (0, 1, 0, 0)
    ]
    below = clear_matches([_a(1)], [_a(5)], [np.array([[0.49]])], 0.5)[0]
    assert below.fp == 1 and below.misses == 1


def test_continuity_survives_a_frame_without_tracker_boxes() -> None:
    # as TrackEval's CLEAR: the previous match 1 -> 10 still counts after a frame with nothing tracked,
    # so 10 keeps object 1 although 11 overlaps it more
    sim = [np.array([[0.9]]), np.zeros((1, 0)), np.array([[0.6, 0.9]])]
    m = clear_matches([_a(1), _a(1), _a(1)], [_a(10), _a(), _a(10, 11)], sim, 0.5)
    assert m[2].trk_match.tolist() == [0, -1] and m[2].switches == 0


def _random_sequence(rng: np.random.Generator) -> tuple[list, list, list, dict]:
    """Random ids (0..n-1 as TrackEval needs) and sparse similarities, as lists and as TrackEval data."""
    n_t, n_gt, n_trk = int(rng.integers(1, 12)), int(rng.integers(1, 6)), int(rng.integers(1, 7))
    gts, trks, sims = [], [], []
    for _ in range(n_t):
        g = np.sort(rng.choice(n_gt, int(rng.integers(0, n_gt + 1)), replace=False))
        k = np.sort(rng.choice(n_trk, int(rng.integers(0, n_trk + 1)), replace=False))
        s = rng.uniform(0, 1, (len(g), len(k))) * (rng.uniform(0, 1, (len(g), len(k))) < 0.5)
        gts.append(g)
        trks.append(k)
        sims.append(s)
    data = {
        "num_timesteps": n_t, "num_gt_ids": n_gt, "num_tracker_ids": n_trk,
        "num_gt_dets": sum(len(g) for g in gts), "num_tracker_dets": sum(len(k) for k in trks),
        "gt_ids": gts, "tracker_ids": trks, "similarity_scores": sims,
    }
    return gts, trks, sims, data


def test_clear_matches_count_what_trackeval_clear_counts() -> None:
    clear = trackeval.metrics.CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False})
    rng = np.random.default_rng(7)
    for _ in range(200):
        gts, trks, sims, data = _random_sequence(rng)
        ours = clear_matches(gts, trks, sims, 0.5)
        ref = clear.eval_sequence(data)
        got = (sum(f.tp for f in ours), sum(f.fp for f in ours), sum(f.misses for f in ours),
               sum(f.switches for f in ours))
        assert got == (ref["CLR_TP"], ref["CLR_FP"], ref["CLR_FN"], ref["IDSW"])


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The flow world (16 frames) and a tracker that is the ground truth except: an extra car (id 50)
    6 m ahead of car 1 in frames 3-6 (FPs), pedestrian 3 dropped in frames 8-10 (misses), car 0 relabelled
    7 from frame 12 (one switch)."""
    base = tmp_path_factory.mktemp("show")
    root = TrackingRoot(build_world(base / "root", frames=FRAMES))
    lab = root.labels("0000")
    trk = lab[lab["type"].isin(["Car", "Pedestrian", "Cyclist"])].copy()
    trk = trk[~((trk.track_id == 3) & trk.frame.between(8, 10))]
    trk.loc[(trk.track_id == 0) & (trk.frame >= 12), "track_id"] = 7
    fp = trk[(trk.track_id == 1) & trk.frame.between(3, 6)].copy()
    fp["track_id"] = 50
    fp["x"] += 6.0
    trk = pd.concat([trk, fp]).sort_values(["frame", "track_id"], kind="stable").assign(score=0.9)
    write_tracking_labels(base / "trackers" / "edited" / "data" / "0000.txt", trk)
    return base


def _load(scene: Path, sim: str = "bev") -> ShowSequence:
    results = scene / "trackers" / "edited" / "data"
    return load_sequence(TrackingRoot(scene / "root"), results, "edited", "0000", sim)


def _pairs(a: np.ndarray, b: np.ndarray) -> list[tuple[int, int]]:
    return sorted(zip(a.tolist(), b.tolist(), strict=True))


def test_events_of_the_hand_made_tracker(scene: Path) -> None:
    show = _load(scene)
    t, g = show.trk, show.gt
    fp = show.trk_match == -1
    assert _pairs(t.frame[fp], t.track_id[fp]) == [(f, 50) for f in range(3, 7)]
    miss = show.gt_match == -1
    assert _pairs(g.frame[miss], g.track_id[miss]) == [(f, 3) for f in (8, 9, 10)]
    assert _pairs(t.frame[show.trk_idsw], t.track_id[show.trk_idsw]) == [(12, 7)]
    assert (show.gt_match[g.type == "van"] == NOT_SCORED).all()  # drawn, never matched
    matched = show.trk_match >= 0
    expected_gt = np.where(t.track_id[matched] == 7, 0, t.track_id[matched])
    assert (g.track_id[show.trk_match[matched]] == expected_gt).all()
    assert show.counts(12) == (4, 0, 0, 1) and show.counts(4) == (4, 1, 0, 0)
    assert show.counts(9) == (3, 0, 1, 0)


def test_3d_matching_agrees_with_bev_on_exact_boxes(scene: Path) -> None:
    bev, iou3d = _load(scene, "bev"), _load(scene, "3d")
    assert (bev.trk_match == iou3d.trk_match).all() and (bev.gt_match == iou3d.gt_match).all()
    assert (bev.trk_idsw == iou3d.trk_idsw).all()


@pytest.fixture(scope="module")
def shown(scene: Path) -> tuple[Path, list]:
    out = scene / "pictures"
    cfg = ShowConfig(strip_at=(4, 9, 12))
    return out, track_show(scene / "root", scene / "trackers", "0", out, frames="2:14", config=cfg)


def test_files_are_valid_pictures(shown: tuple[Path, list]) -> None:
    out, results = shown
    (r,) = results
    assert r.tracker == "edited" and r.seq == "0000" and r.frames == range(2, 14)
    assert r.counts == (sum((4, 4, 4, 4, 4, 4, 3, 3, 3, 4, 4, 4)), 4, 3, 1)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["edited_0000.gif", "edited_0000.pdf", "edited_0000.png", "edited_0000_events.csv"]
    with Image.open(out / "edited_0000.png") as im:
        assert im.format == "PNG" and im.info["dpi"][0] == pytest.approx(200, abs=1)
        assert im.size[0] > 2000  # three panels at 200 dpi
    with Image.open(out / "edited_0000.gif") as im:
        assert im.format == "GIF" and im.n_frames == 12 and im.info["duration"] == 100
    assert (out / "edited_0000.pdf").read_bytes().startswith(b"%PDF")
    events = pd.read_csv(out / "edited_0000_events.csv")
    assert set(events.frame) == set(range(2, 14))
    fps = events[events.kind == "fp"]
    assert fps[["frame", "track_id"]].values.tolist() == [[f, 50] for f in range(3, 7)]
    assert events[events.kind == "miss"][["frame", "gt_id"]].values.tolist() == [[8, 3], [9, 3], [10, 3]]
    assert events[events.idsw == 1][["frame", "track_id", "gt_id"]].values.tolist() == [[12, 7, 0]]


def test_same_inputs_give_identical_bytes(scene: Path, shown: tuple[Path, list]) -> None:
    out, _ = shown
    again = scene / "again"
    cfg = ShowConfig(strip_at=(4, 9, 12))
    track_show(scene / "root", scene / "trackers", "0000", again, frames="2:14", config=cfg)
    for name in ("edited_0000.png", "edited_0000.gif", "edited_0000_events.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def _axes() -> object:
    fig = Figure()
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def test_bev_panel_draws_every_box_marker_and_label(scene: Path) -> None:
    show = _load(scene)
    ax = _axes()
    draw_bev(ax, show, 4, View((0.0, 40.0), (-20.0, 20.0)))
    n_gt, n_trk = len(show.gt_rows(4)), len(show.trk_rows(4))
    assert len(ax.patches) == n_gt + n_trk
    markers = [line.get_marker() for line in ax.lines]
    assert markers.count("X") == 1 and markers.count("*") == 0 and markers.count("o") == 0
    ids = show.trk.track_id[show.trk_rows(4)]
    assert sorted(t.get_text() for t in ax.texts) == sorted(str(i) for i in ids)
    assert ax.get_xlabel() == "x (m, forward)" and ax.get_ylabel() == "y (m, left)"
    assert ax.get_aspect() == 1.0
    # the box of track 1 is drawn in its colour, at its corners
    r = int(show.trk_rows(4)[show.trk.track_id[show.trk_rows(4)] == 1][0])
    colour = track_colour("car", 1)
    mine = [p for p in ax.patches if np.allclose(p.get_edgecolor(), colour)]
    assert mine and np.allclose(mine[0].get_xy().mean(axis=0)[:2], show.trk_boxes[r, :2], atol=1.0)


def test_camera_overlay_draws_the_projected_boxes(scene: Path) -> None:
    show = _load(scene)
    image = np.full((375, 1242, 3), 0.5)
    ax = _axes()
    draw_image(ax, show, 12, image)
    rects = [p for p in ax.patches if isinstance(p, Rectangle)]
    rows = show.trk_rows(12)
    calib = show.calib
    xyxy, _, visible = project_boxes(show.trk_boxes[rows], calib.cam_from_lidar, calib.P2, (1242, 375))
    for b, vis, r in zip(xyxy, visible, rows, strict=True):
        colour = track_colour(str(show.trk.type[r]), int(show.trk.track_id[r]))
        hits = [p for p in rects if np.allclose(p.get_edgecolor(), colour) and np.allclose(p.get_xy(), b[:2])]
        assert len(hits) == int(vis)
    assert [line.get_marker() for line in ax.lines].count("*") == 1  # the switch of frame 12


def test_strip_gets_the_camera_image_where_the_root_has_one(scene: Path, tmp_path: Path) -> None:
    img_dir = scene / "root" / "training" / "image_02" / "0000"
    img_dir.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (1242, 375), (90, 120, 150)).save(img_dir / "000004.png")
    try:
        cfg = ShowConfig(strip_at=(4,))
        root, trackers = scene / "root", scene / "trackers"
        with_img = track_show(root, trackers, "0000", tmp_path / "a", "edited", "3:5", cfg)
        (img_dir / "000004.png").unlink()
        without = track_show(root, trackers, "0000", tmp_path / "b", "edited", "3:5", cfg)
    finally:
        (img_dir / "000004.png").unlink(missing_ok=True)
    for k in (0, 2):  # the strip (frame 4) and the animation (frames 3 and 4; only 4 has an image)
        with Image.open(with_img[0].files[k]) as a, Image.open(without[0].files[k]) as b:
            assert a.size[0] == b.size[0] and a.size[1] > b.size[1] + 100  # a camera row above the BEV
            a.seek(a.n_frames - 1)
            rgb = np.asarray(a.convert("RGB")).astype(int)
            # the image's colour is in the picture (the GIF's palette may move it a little)
            assert (np.abs(rgb - (90, 120, 150)).max(axis=2) <= 3).sum() > 10_000


def test_without_ground_truth_only_the_tracker_is_drawn(scene: Path, tmp_path: Path) -> None:
    root = tmp_path / "root" / "training"
    for part in ("calib", "velodyne"):
        (root / part).mkdir(parents=True)
    src = scene / "root" / "training"
    (root / "calib" / "0000.txt").write_bytes((src / "calib" / "0000.txt").read_bytes())
    (root / "velodyne" / "0000").mkdir()
    for f in range(FRAMES):
        name = f"{f:06d}.bin"
        (root / "velodyne" / "0000" / name).write_bytes((src / "velodyne" / "0000" / name).read_bytes())
    (r,) = track_show(tmp_path / "root", scene / "trackers", "0000", tmp_path / "out", frames="0:3",
                      config=ShowConfig(video="none"))
    assert r.counts == (0, 0, 0, 0) and (tmp_path / "out" / "edited_0000.png").is_file()
    assert pd.read_csv(r.files[-1]).empty


def test_refusals(scene: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root, trackers = scene / "root", scene / "trackers"
    with pytest.raises(DftInputError, match="inside the KITTI root"):
        track_show(root, trackers, "0000", root / "pictures")
    with pytest.raises(DftInputError, match="inside the trackers folder"):
        track_show(root, trackers, "0000", trackers / "edited" / "pictures")
    with pytest.raises(DftInputError, match="sequence 0001 has no labels, scans"):
        track_show(root, trackers, "0001", tmp_path / "x")
    (tmp_path / "other" / "data").mkdir(parents=True)
    (tmp_path / "other" / "data" / "0001.txt").write_text("")
    with pytest.raises(DftInputError, match="no result file for sequence 0000"):
        track_show(root, tmp_path / "other", "0000", tmp_path / "x")
    with pytest.raises(DftInputError, match="no tracker 'other'"):
        track_show(root, trackers, "0000", tmp_path / "x", tracker="other")
    monkeypatch.setattr(sys.modules[track_show.__module__], "find_ffmpeg", lambda: None)
    with pytest.raises(DftInputError, match="needs ffmpeg"):
        track_show(root, trackers, "0000", tmp_path / "x", config=ShowConfig(video="mp4"))
    assert not (tmp_path / "x").exists()


def test_ffmpeg_found_on_the_path_or_in_the_video_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    """The PATH's ffmpeg first; without one, the imageio-ffmpeg wheel's (installed by make's venv)."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    monkeypatch.setattr("shutil.which", lambda name: "/opt/bin/ffmpeg")
    assert find_ffmpeg() == "/opt/bin/ffmpeg"
    monkeypatch.setattr("shutil.which", lambda name: None)
    assert find_ffmpeg() == imageio_ffmpeg.get_ffmpeg_exe()
    assert Path(find_ffmpeg()).is_file()


@pytest.mark.skipif(find_ffmpeg() is None, reason="neither ffmpeg nor the video extra is installed")
def test_mp4_through_ffmpeg(scene: Path, tmp_path: Path) -> None:
    (r,) = track_show(scene / "root", scene / "trackers", "0000", tmp_path, frames="0:5",
                      config=ShowConfig(video="mp4"))
    video = tmp_path / "edited_0000.mp4"
    assert video in r.files and video.read_bytes()[4:8] == b"ftyp"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_frame_ranges_and_strip_frames() -> None:
    assert parse_frames(None, 20) == range(20) and parse_frames("2:5", 20) == range(2, 5)
    assert parse_frames(":3", 20) == range(3) and parse_frames("15:", 20) == range(15, 20)
    assert parse_frames("7", 20) == range(7, 8)
    for bad in ("a:b", "5:2", "0:21", "1:2:3", "-1:4"):
        with pytest.raises(DftInputError):
            parse_frames(bad, 20)
    assert strip_frames(range(20), 4) == [0, 6, 13, 19] and strip_frames(range(3, 5), 4) == [3, 4]
    assert strip_frames(range(20), 4, (12, 3)) == [3, 12]
    with pytest.raises(DftInputError, match="not among the chosen frames"):
        strip_frames(range(5, 10), 4, (3,))


def test_view_and_colours() -> None:
    assert choose_view(np.zeros((0, 7))) == View((0.0, 60.0), (-20.0, 20.0))
    v = choose_view(np.array([[30.0, 2.0, 0, 4, 2, 1.5, 0], [45.0, -8.0, 0, 4, 2, 1.5, 0]]))
    assert v.x == (0.0, 50.0) and v.y[1] - v.y[0] == 20.0 and v.y[0] <= -13.0 and v.y[1] >= 7.0
    far = choose_view(np.array([[150.0, 90.0, 0, 4, 2, 1.5, 0], [-60.0, -90.0, 0, 4, 2, 1.5, 0]]))
    assert far.x == (-20.0, 80.0) and far.y == (-40.0, 40.0)
    assert track_colour("car", 3) == track_colour("car", 3)
    assert len({track_colour("car", i) for i in range(16)}) == 16
    assert all(c[:3] != (0.5, 0.5, 0.5) for c in (track_colour("car", i) for i in range(40)))


def _app() -> typer.Typer:
    app = typer.Typer()
    app.callback()(lambda: None)
    viz_cmd.register(app)
    return app


def test_cli(scene: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["track-show", str(scene / "root"), str(scene / "trackers"), "--seq", "0",
            "--out", str(tmp_path / "o"), "--frames", "0:3", "--video", "none", "--strip", "2"]
    res = runner.invoke(_app(), args)
    assert res.exit_code == 0, res.output
    assert "TP" in res.output and (tmp_path / "o" / "edited_0000.png").is_file()
    bad = runner.invoke(_app(), [*args[:-4], "--frames", "9:2"])
    assert bad.exit_code == 2 and "error:" in bad.output and "--frames" in bad.output
    bad = runner.invoke(_app(), [*args, "--sim", "4d"])
    assert bad.exit_code == 2 and "sim must be one of" in bad.output
