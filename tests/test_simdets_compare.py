"""The realism report: histogram helpers by hand, a report of identical inputs (zero gaps), a degraded
simulation (the gaps have the right sign), the files written, and the CLI with bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from dft_cli.main import app
from helpers import make_label_root, write_dets
from typer.testing import CliRunner

from dft_bench.simdets_compare import compare, length_hist, length_labels, miss_streaks
from dft_data.kitti import TrackingRoot

runner = CliRunner()


def test_miss_streaks_and_length_bins_by_hand() -> None:
    # track 1: d d m m m d m d d d -> streaks 3, 1; track 2 never detected: no streaks;
    # track 3: d m | (frame 2 unlabelled) m -> the gap ends the first streak: 1, 1
    track = np.array([1] * 10 + [2] * 3 + [3] * 3)
    frame = np.array(list(range(10)) + [0, 1, 2] + [0, 1, 3])
    det = np.array([1, 1, 0, 0, 0, 1, 0, 1, 1, 1] + [0, 0, 0] + [1, 0, 0], dtype=bool)
    assert sorted(miss_streaks(track, frame, det)) == [1, 1, 1, 3]
    assert length_hist([1, 1, 2, 3, 4, 5, 6, 10, 11, 20, 21, 100]) == [2, 1, 1, 2, 2, 2, 2]
    assert length_labels() == ["1", "2", "3", "4-5", "6-10", "11-20", ">20"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrackingRoot, Path]:
    """Four cars and a pedestrian in front of the camera for 40 frames, and their perfect detections."""
    base = tmp_path_factory.mktemp("cmp")
    tracks = [
        {
            "id": i,
            "type": "Car",
            "frames": range(40),
            "start": (10.0 + 8 * i, (-1) ** i * 3.0),
            "v": (0.4, 0.0),
        }
        for i in range(4)
    ]
    tracks.append(
        {"id": 7, "type": "Pedestrian", "frames": range(40), "start": (9.0, 5.0), "v": (0.0, -0.05)}
    )
    root = make_label_root(base / "root", tracks)
    write_dets(root, base / "real", "0000")
    return root, base


def test_identical_detections_have_no_gap(scene: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    root, base = scene
    shutil.copytree(base / "real", tmp_path / "sim")
    report = compare(root, base / "real", tmp_path / "sim", tmp_path / "out", ["0000"], command="test")
    for c, d in report["tracking"]["delta"].items():
        assert d == {"HOTA": 0.0, "DetA": 0.0, "AssA": 0.0}, c
    assert report["tracking"]["real"]["car"]["HOTA"] > 80
    car = report["detection"]["Car"]
    assert car["real"] == car["sim"]
    assert car["real"]["recall"] == 1.0 and car["real"]["never_detected_tracks"] == 0.0
    assert car["real"]["counts"]["false_positives"] == 0 and sum(car["real"]["miss_streaks"]) == 0
    for name in ("report.json", "report.md", "report.png", "report.pdf"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert json.loads((tmp_path / "out" / "report.json").read_text())["inputs"]["command"] == "test"
    assert "| car | delta | 0.00 | 0.00 | 0.00 |" in (tmp_path / "out" / "report.md").read_text()
    assert (tmp_path / "out" / "trackers" / "sim" / "ab3dmot" / "data" / "0000.txt").is_file()


def test_a_degraded_simulation_shows_its_gaps(scene: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    """Simulated detections missing car 0 in frames 10-19 and car 1 in every odd frame: recall, streaks
    and the tracker-level gaps say so."""
    root, base = scene
    write_dets(
        root, tmp_path / "sim", "0000", keep={0: set(range(40)) - set(range(10, 20)), 1: set(range(0, 40, 2))}
    )
    report = compare(root, base / "real", tmp_path / "sim", tmp_path / "out", ["0000"])
    sim = report["detection"]["Car"]["sim"]
    assert sim["recall"] == pytest.approx((160 - 10 - 20) / 160)
    # 20 one-frame streaks (car 1; the last frame 39 is odd), one streak of 10 (car 0)
    assert sim["miss_streaks"] == [20, 0, 0, 0, 1, 0, 0]
    assert report["tracking"]["delta"]["car"]["DetA"] < 0
    assert report["tracking"]["delta"]["car"]["HOTA"] < 0


def test_cli_compare_and_bad_input(scene: tuple[TrackingRoot, Path], tmp_path: Path) -> None:
    root, base = scene
    shutil.copytree(base / "real", tmp_path / "sim")
    r = runner.invoke(
        app,
        [
            "simdets",
            "compare",
            str(root.path),
            str(base / "real"),
            str(tmp_path / "sim"),
            "--out",
            str(tmp_path / "rep"),
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "car: real HOTA" in r.output and (tmp_path / "rep" / "report.png").is_file()
    r = runner.invoke(app, ["simdets", "compare", str(root.path), str(base / "real"), str(tmp_path / "sim")])
    assert r.exit_code == 2 and "--out" in r.output
    r = runner.invoke(
        app,
        [
            "simdets",
            "compare",
            str(root.path),
            str(base / "real"),
            str(tmp_path / "sim"),
            "--out",
            str(tmp_path / "sim" / "rep"),
        ],
    )
    assert r.exit_code == 2 and "is inside the input" in r.output and not (tmp_path / "sim" / "rep").exists()
    r = runner.invoke(
        app,
        [
            "simdets",
            "compare",
            str(root.path),
            str(base / "real"),
            str(tmp_path / "nope"),
            "--out",
            str(tmp_path / "rep2"),
        ],
    )
    assert r.exit_code == 2 and "detection folder missing" in r.output and not (tmp_path / "rep2").exists()
