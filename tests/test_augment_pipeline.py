"""`dft augment` end to end on a synthetic root: invariants of every written pair, determinism across
workers, resumption, labels from a `dft flow` folder, real track motion, previews and the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import typer
from dft_cli import augment_cmd, gtdb_cmd
from test_augment_steps import assert_pair_invariants
from typer.testing import CliRunner

from dft_data.augment import (
    AugmentConfig,
    AugmentedDataset,
    GTSampling,
    PairAugmentor,
    RandomFlip,
    RandomRotation,
)
from dft_data.augment.run import choose_pairs, root_pairs, run_augment
from dft_data.flow.pairs import load_pair
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.gtdb import GTDatabase, build_gtdb
from dft_data.kitti.root import TrackingRoot
from dft_data.synth import SynthConfig, synthesize

ANY_DIFFICULTY = GTSampling(difficulties=(-1, 0, 1, 2), min_points=5)
CONFIG = AugmentConfig(steps=(ANY_DIFFICULTY, RandomFlip(), RandomRotation()))

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
app.callback()(lambda: None)
gtdb_cmd.register(app)
augment_cmd.register(app)
runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("augworld")
    root = synthesize(base / "root", SynthConfig(n_seqs=1, n_frames=4, first_seq=1), seed=1)
    build_gtdb(root, base / "gtdb", "tracking", progress=False)
    return root, base / "gtdb"


def test_every_written_pair_is_consistent(world: tuple[Path, Path], tmp_path: Path) -> None:
    root, db = world
    m = run_augment(root, db, tmp_path / "out", 3, seed=4, config=CONFIG, progress=False)
    assert m["complete"] and m["counts"]["written"] == 3 and m["counts"]["pasted"] > 0
    ds = AugmentedDataset(tmp_path / "out")
    assert len(ds) == 3
    for k in range(3):
        pair = ds[k]
        assert_pair_invariants(pair)
        s = m["samples"][k]
        source = load_pair(root, s["seq"], s["frame_tm1"])
        assert len(pair.boxes1) > len(source.boxes1)
        assert pair.points1.dtype == np.float32 and pair.flow.shape == (len(pair.points1), 3)


def test_same_bytes_any_workers_and_resume(world: tuple[Path, Path], tmp_path: Path) -> None:
    root, db = world
    run_augment(root, db, tmp_path / "a", 2, seed=9, config=CONFIG, progress=False)
    run_augment(root, db, tmp_path / "b", 2, seed=9, config=CONFIG, workers=2, progress=False)
    for k in range(2):
        name = f"{k:06d}.npz"
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    before = (tmp_path / "a" / "000000.npz").stat().st_mtime_ns
    again = run_augment(root, db, tmp_path / "a", 2, seed=9, config=CONFIG, progress=False)
    assert again["counts"]["skipped"] == 2 and again["counts"]["written"] == 0
    assert (tmp_path / "a" / "000000.npz").stat().st_mtime_ns == before
    other = run_augment(root, db, tmp_path / "a", 2, seed=10, config=CONFIG, progress=False)
    assert other["counts"]["written"] == 2


def test_flow_folder_gives_the_same_samples(world: tuple[Path, Path], tmp_path: Path) -> None:
    root, db = world
    tr = TrackingRoot(root)
    run_flow(tr, tmp_path / "flow", tr.sequences(), FlowConfig(), progress=False)
    run_augment(root, db, tmp_path / "x", 2, seed=3, config=CONFIG, progress=False)
    run_augment(
        root, db, tmp_path / "y", 2, seed=3, config=CONFIG, flow_dir=tmp_path / "flow", progress=False
    )
    for k in range(2):
        name = f"{k:06d}.npz"
        assert (tmp_path / "x" / name).read_bytes() == (tmp_path / "y" / name).read_bytes()


def test_real_track_motion_and_occlusion(world: tuple[Path, Path]) -> None:
    root, db_path = world
    db = GTDatabase.open(db_path)
    cfg = AugmentConfig(steps=(GTSampling(difficulties=(-1, 0, 1, 2), motion="database", occlusion=True),))
    aug = PairAugmentor(cfg, db)
    for frame in (0, 1, 2):
        out = aug.augment(load_pair(root, "0001", frame), np.random.default_rng([1, frame]))
        assert_pair_invariants(out)


def test_pair_choice() -> None:
    avail = [("0000", f) for f in range(5)]
    a = choose_pairs(avail, 12, 0)
    assert len(a) == 12 and sorted(a[:5]) == avail and sorted(a[5:10]) == avail
    assert choose_pairs(avail, 3, 0) == a[:3] and choose_pairs([], 3, 0) == []


def test_root_pairs_skip_gaps(world: tuple[Path, Path]) -> None:
    root, _ = world
    assert root_pairs(TrackingRoot(root)) == [("0001", 0), ("0001", 1), ("0001", 2)]


def test_cli(world: tuple[Path, Path], kitti_object: Path, tmp_path: Path) -> None:
    env = {"COLUMNS": "200"}
    r = runner.invoke(app, ["gtdb", str(kitti_object), str(tmp_path / "db"), "--no-progress"], env=env)
    assert r.exit_code == 0, r.output
    assert "Pedestrian" in r.output and "1889" in r.output and "moderate" in r.output
    root, db = world
    r = runner.invoke(
        app,
        [
            "augment",
            str(root),
            str(db),
            str(tmp_path / "aug"),
            "--pairs",
            "2",
            "--seed",
            "1",
            "--preview",
            str(tmp_path / "prev"),
            "--preview-count",
            "1",
            "--no-progress",
            "--placement",
            "original",
            "--no-scaling",
        ],
        env=env,
    )
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "aug").iterdir()) == [
        "000000.npz",
        "000001.npz",
        "manifest.json",
    ]
    png = (tmp_path / "prev" / "000000.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and not (tmp_path / "prev" / "000001.png").exists()
    assert sorted(p.name for p in (tmp_path / "prev").iterdir()) == ["000000.pdf", "000000.png"]
    from PIL import Image  # an independent PNG reader: 200 dpi, two panels (whole view and zoom)

    with Image.open(tmp_path / "prev" / "000000.png") as im:
        assert round(im.info["dpi"][0]) == 200 and im.size == (2600, 1520)
    assert (tmp_path / "prev" / "000000.pdf").read_bytes()[:5] == b"%PDF-"
    r = runner.invoke(app, ["augment", str(root), str(tmp_path / "nodb"), str(tmp_path / "bad")], env=env)
    assert r.exit_code == 2 and "not a GT database" in r.output
    r = runner.invoke(
        app,
        ["augment", str(root), str(tmp_path / "db"), str(tmp_path / "bad"), "--motion", "database"],
        env=env,
    )
    assert r.exit_code == 2 and "--source tracking" in r.output
    (tmp_path / "cfg.json").write_text('{"steps": [{"name": "random_flip", "probability": 2}]}')
    r = runner.invoke(
        app,
        ["augment", str(root), str(db), str(tmp_path / "bad"), "--config", str(tmp_path / "cfg.json")],
        env=env,
    )
    assert r.exit_code == 2 and "cfg.json" in r.output and "probability" in r.output
    args = ["augment", str(root), str(db), str(tmp_path / "bad"), "--flow-dir", str(tmp_path)]
    r = runner.invoke(app, args, env=env)
    assert r.exit_code == 2 and "no flow labels" in r.output and not (tmp_path / "bad").exists()
    r = runner.invoke(
        app, ["gtdb", str(kitti_object), str(tmp_path / "db2"), "--source", "nuscenes"], env=env
    )
    assert r.exit_code == 2 and "--source" in r.output
