"""flow-check metrics (hand-computed and against a plain reimplementation), residuals, plots, PLY, CLI."""

from __future__ import annotations

import dataclasses
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import open3d as o3d
import pandas as pd
import pytest
import typer
from dft_cli import flow_cmd
from helpers import OBJECTS, build_world
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from dft_data.errors import DftInputError
from dft_data.flow.check import _Acc, check_flow, point_errors, scene_flow_metrics, summarise_objects
from dft_data.flow.pairs import load_pair
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.flow.plots import plot_error_vs_yaw, plot_pair_bev
from dft_data.flow.ply import PLY_DTYPE, pair_vertices, read_ply, write_pair_ply
from dft_data.kitti.root import TrackingRoot
from dft_data.plotting import DPI, save_figure

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_info(path: Path) -> tuple[int, int, float]:
    """Width and height (pixels) and the resolution (dpi, from the pHYs chunk) of a PNG, read by hand."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    pos, width, height, dpi = 8, 0, 0, 0.0
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            width, height = struct.unpack(">II", body[:8])
        elif kind == b"pHYs":
            x_per_m, y_per_m, unit = struct.unpack(">IIB", body)
            assert unit == 1 and x_per_m == y_per_m  # pixels per metre, square pixels
            dpi = x_per_m * 0.0254
        pos += 12 + length
    return width, height, dpi


def assert_figure(paths: list[Path], base: Path, size_in: tuple[float, float] | None = None) -> None:
    """``paths`` are BASE.pdf and BASE.png, a real PDF and a PNG of DPI (and of ``size_in`` inches)."""
    assert paths == [base.parent / f"{base.name}.pdf", base.parent / f"{base.name}.png"]
    assert paths[0].read_bytes()[:5] == b"%PDF-"
    width, height, dpi = png_info(paths[1])
    assert DPI >= 200 and round(dpi) == DPI
    if size_in is not None:
        assert (width, height) == (round(size_in[0] * DPI), round(size_in[1] * DPI))


def test_metrics_hand_computed() -> None:
    flow = np.array([[0.0, 0, 0], [0.04, 0, 0], [1.2, 0, 0], [1.0, 0.09, 0]])
    truth = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    # EPE 0, 0.04, 0.2, 0.09; relative 0, 400, 0.2, 0.09
    m = scene_flow_metrics(flow, truth)
    assert m["points"] == 4
    assert m["epe3d"] == pytest.approx((0 + 0.04 + 0.2 + 0.09) / 4)
    assert m["acc_strict"] == pytest.approx(2 / 4)  # 0 and 0.04 m
    assert m["acc_relax"] == pytest.approx(3 / 4)  # + 0.09 m
    assert m["outliers"] == pytest.approx(2 / 4)  # relative 400 and 0.2


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_group_sums_match_plain_metrics(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = rng.normal(0, 1, (500, 3))
    flow = truth + rng.normal(0, rng.uniform(0.01, 0.3), (500, 3))
    acc = _Acc()
    for part in np.array_split(np.arange(500), 3):
        acc.add(*point_errors(flow[part], truth[part]))
    row, ref = acc.row(), scene_flow_metrics(flow, truth)
    for k in ("points", "epe3d", "acc_strict", "acc_relax", "outliers"):
        assert row[k] == pytest.approx(ref[k])
    epe = np.sort(np.linalg.norm(flow - truth, axis=1))
    # 1 mm histogram bins: the median lies within a bin of the two middle order statistics
    assert epe[249] - 0.001 <= row["epe_median"] <= epe[250] + 0.001


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("check")
    build_world(base / "root", frames=5)
    run_flow(TrackingRoot(base / "root"), base / "tf", FlowConfig(), sequences=["0000"])
    run_flow(TrackingRoot(base / "root"), base / "tr", FlowConfig(method="translation"), sequences=["0000"])
    return base


def test_check_with_truth_separates_the_methods(labelled: Path) -> None:
    res = check_flow(labelled / "root", [labelled / "tf", labelled / "tr"])
    assert res.has_truth
    m = res.metrics.set_index(["source", "group", "value"])
    tf, tr = m.loc[("transformation", "all", "all")], m.loc[("translation", "all", "all")]
    assert tf["acc_strict"] == 1.0 and tf["outliers"] == 0.0 and tf["epe3d"] < 0.01
    assert tr["epe3d"] > 5 * tf["epe3d"]
    assert m.loc[("transformation", "class", "background"), "epe3d"] < 1e-4
    moving, static = m.loc[("translation", "motion", "moving")], m.loc[("translation", "motion", "static")]
    assert moving["epe3d"] > 10 * static["epe3d"]
    yaw = res.metrics[(res.metrics["group"] == "yaw") & (res.metrics["source"] == "translation")]
    assert len(yaw) >= 3 and yaw["epe3d"].iloc[-2:].max() > 2 * yaw["epe3d"].iloc[0]
    # the same surface points are scanned in both frames: each labelled point's true position is a point
    # of frame t, so the NN residual is a lower bound of the EPE, and equal to it for small errors
    obj = res.objects
    assert len(obj) == 2 * (4 * len(OBJECTS) - 1)
    assert (obj["residual_m"] <= obj["epe3d"] + 1e-6).all()
    tf_obj = obj[obj["source"] == "transformation"]
    np.testing.assert_allclose(tf_obj["residual_m"], tf_obj["epe3d"], atol=1e-3)
    summary = summarise_objects(obj)
    assert summary.groupby("source")["objects"].sum().to_dict() == {"transformation": 19, "translation": 19}


def test_compare_without_truth_computes_the_other_method(labelled: Path, tmp_path: Path) -> None:
    shutil.copytree(labelled / "root", tmp_path / "root")
    shutil.rmtree(tmp_path / "root" / "training" / "sim_flow")
    res = check_flow(tmp_path / "root", [labelled / "tf"], compare=True)
    assert not res.has_truth and res.metrics.empty
    per = res.objects.groupby("source")["residual_m"].mean()
    assert set(per.index) == {"transformation", "translation"}
    assert per["translation"] > 5 * per["transformation"]
    with pytest.raises(DftInputError, match="manifest"):
        check_flow(tmp_path / "root", [tmp_path])


def test_plots_and_ply(labelled: Path, tmp_path: Path) -> None:
    res = check_flow(labelled / "root", [labelled / "tf", labelled / "tr"])
    assert_figure(plot_error_vs_yaw(res, tmp_path / "yaw"), tmp_path / "yaw", (12.5, 5.2))  # EPE + residual
    no_truth = dataclasses.replace(res, has_truth=False, metrics=res.metrics.iloc[:0])
    assert_figure(plot_error_vs_yaw(no_truth, tmp_path / "yaw1"), tmp_path / "yaw1", (6.5, 5.2))  # one panel
    empty = dataclasses.replace(res, objects=res.objects.iloc[:0])
    assert plot_error_vs_yaw(empty, tmp_path / "none") == [] and not list(tmp_path.glob("none*"))
    pair = load_pair(labelled / "root", "0000", 1, flow_dir=labelled / "tf")
    # moving objects: the whole view and a zoom; a suffix on the path is dropped
    assert_figure(plot_pair_bev(pair, tmp_path / "bev.png"), tmp_path / "bev", (13.0, 7.6))
    ego = pair.lidar_t_SE3_lidar_tm1
    assert ego is not None
    m = ego.as_matrix()  # the ego motion by hand, not through SE3.transform_from
    p1 = pair.points1[:, :3]
    still = dataclasses.replace(pair, flow=p1 @ m[:3, :3].T + m[:3, 3] - p1)
    assert_figure(plot_pair_bev(still, tmp_path / "still"), tmp_path / "still", (7.5, 7.6))  # no zoom panel
    write_pair_ply(tmp_path / "pair.ply", pair)
    back = read_ply(tmp_path / "pair.ply")
    np.testing.assert_array_equal(back, pair_vertices(pair))
    n1 = len(pair.points1)
    assert len(back) == n1 + len(pair.points2) and back.dtype == PLY_DTYPE
    flow_back = np.column_stack([back["flow_x"], back["flow_y"], back["flow_z"]])
    np.testing.assert_allclose(flow_back[:n1], pair.flow)
    want = pair.points1[:, :3] @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose(np.column_stack([back["x"], back["y"], back["z"]])[:n1], want, atol=1e-4)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "pair.ply"))  # an independent reader
    assert len(cloud.points) == len(back) and cloud.has_colors()
    np.testing.assert_allclose(np.asarray(cloud.colors)[:n1] * 255, np.column_stack(
        [back["red"], back["green"], back["blue"]])[:n1], atol=0.5)
    mag = np.linalg.norm(pair.flow, axis=1)
    fastest, slowest = np.argmax(np.where(pair.valid, mag, -1)), np.argmin(np.where(pair.valid, mag, np.inf))
    assert tuple(back[["red", "green", "blue"]][fastest]) != tuple(back[["red", "green", "blue"]][slowest])
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(DftInputError, match="binary"):
        read_ply(tmp_path / "bad.ply")


def _app() -> typer.Typer:
    app = typer.Typer()
    flow_cmd.register(app)
    return app


def test_save_figure_is_stable(tmp_path: Path) -> None:
    from dft_data.plotting import new_figure, style

    with style():
        fig = new_figure(3, 2)
        fig.subplots().plot([0, 1], [1, 0])
    a = save_figure(fig, tmp_path / "a" / "fig")
    b = save_figure(fig, tmp_path / "b" / "fig.pdf")
    assert [p.name for p in a] == [p.name for p in b] == ["fig.pdf", "fig.png"]
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]  # no creation date: same bytes
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["fig.pdf", "fig.png"]  # no temporaries
    assert_figure(a, tmp_path / "a" / "fig", (3, 2))


def test_cli_flow_check_show_and_bad_input(labelled: Path, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    runner, app = CliRunner(), _app()
    root = labelled / "root"
    r = runner.invoke(app, ["flow", str(root), str(tmp_path / "f"), "--seqs", "0", "--workers", "2",
                            "--box-margin", "0.05", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "f" / "manifest.json").read_text())["counts"]["pairs"] == 4
    r = runner.invoke(app, ["flow-check", str(root), str(tmp_path / "f"), "--compare", "--out",
                            str(tmp_path / "c"), "--plots", str(tmp_path / "p"), "--plot-pairs", "2",
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    metrics = pd.read_csv(tmp_path / "c" / "flow_check_metrics.csv")
    assert set(metrics["source"]) == {"transformation", "translation"}
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "flow_check_metrics.csv", "flow_check_objects.csv", "flow_check_yaw.pdf", "flow_check_yaw.png"]
    yaw = tmp_path / "c" / "flow_check_yaw"
    assert_figure([yaw.with_suffix(".pdf"), yaw.with_suffix(".png")], yaw)
    assert len(pd.read_csv(tmp_path / "c" / "flow_check_objects.csv")) == 2 * 19
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == [
        f"0000_00000{i}_bev.{x}" for i in (0, 1) for x in ("pdf", "png")]
    # without --out: the tables only, nothing written anywhere (not into the cwd, not into FLOW_DIR)
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    r = runner.invoke(app, ["flow-check", str(root), str(tmp_path / "f"), "--seqs", "0", "--no-progress"],
                      env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "per object" in r.output and "no files written" in r.output
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    for option, folder in (("--out", tmp_path / "f" / "check"), ("--plots", root / "plots"),
                           ("--out", tmp_path / "f")):
        r = runner.invoke(app, ["flow-check", str(root), str(tmp_path / "f"), option, str(folder),
                                "--no-progress"])
        assert r.exit_code == 2 and "is inside the input" in r.output, r.output
        assert not list(folder.glob("flow_check*")) and not list(folder.glob("*_bev.*"))
    assert not (tmp_path / "f" / "check").exists() and not (root / "plots").exists()
    r = runner.invoke(app, ["flow-check", str(root), str(tmp_path / "f"), "--split", "nope", "--no-progress"])
    assert r.exit_code == 2 and "unknown split 'nope'" in r.output
    r = runner.invoke(app, ["flow-show", str(root), "0", "2", "--out", str(tmp_path / "s"), "--method",
                            "translation"])
    assert r.exit_code == 0, r.output
    assert read_ply(tmp_path / "s" / "0000_000002.ply").shape[0] > 0
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        "0000_000002.ply", "0000_000002_bev.pdf", "0000_000002_bev.png"]
    r = runner.invoke(app, ["flow-show", str(root), "0", "2"])
    assert r.exit_code == 2 and "Missing option '--out'" in r.output
    for folder in (root / "show", tmp_path / "f" / "show"):
        r = runner.invoke(app, ["flow-show", str(root), "0", "2", "--flow-dir", str(tmp_path / "f"), "--out",
                                str(folder)])
        assert r.exit_code == 2 and "is inside the input" in r.output and not folder.exists(), r.output
    r = runner.invoke(app, ["flow", str(root), str(root / "flow"), "--no-progress"])
    assert r.exit_code == 2 and "is inside the input ROOT" in r.output and not (root / "flow").exists()
    r = runner.invoke(app, ["flow", str(root), str(tmp_path / "g"), "--method", "icp"])
    assert r.exit_code == 2 and "--method" in r.output
    r = runner.invoke(app, ["flow", str(root), str(tmp_path / "g"), "--classes", "Car,Boat"])
    assert r.exit_code == 2 and "Boat" in r.output
    shutil.copytree(root, tmp_path / "bad")
    scan = tmp_path / "bad" / "training" / "velodyne" / "0000" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-6])
    r = runner.invoke(app, ["flow", str(tmp_path / "bad"), str(tmp_path / "g"), "--no-progress"])
    assert r.exit_code == 2 and "000001.bin" in r.output and "multiple of 16" in r.output
    assert not (tmp_path / "g" / "0000" / "000001.npz").exists()
