"""`dft augment` end to end on a synthetic root: invariants of every written pair, determinism across
workers, resumption, labels from a `dft flow` folder, real track motion, previews and the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from dft_cli import augment_cmd, gtdb_cmd
from helpers import assert_pair_invariants
from typer.testing import CliRunner

from dft_data.augment import (
    AugmentConfig,
    AugmentedDataset,
    GTSampling,
    PairAugmentor,
    RandomFlip,
    RandomRotation,
)
from dft_data.augment import run as run_module
from dft_data.augment.run import AugmentRun, choose_pairs, root_pairs, run_augment
from dft_data.errors import DftInputError
from dft_data.flow.pairs import load_pair
from dft_data.flow.pipeline import FlowConfig, run_flow
from dft_data.gtdb import GTDatabase, build_gtdb
from dft_data.jobs import JobResult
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
    # fixed actor counts: the database needs objects of every class for the sampler to paste
    counts = {"n_moving_cars": 4, "n_parked_cars": 2, "n_pedestrians": 6, "n_cyclists": 4}
    root = synthesize(base / "root", SynthConfig(n_seqs=1, n_frames=4, first_seq=1, **counts), seed=1)
    build_gtdb(TrackingRoot(root), base / "gtdb")
    return root, base / "gtdb"


def _augment(world: tuple[Path, Path], out: Path, pairs: int, seed: int, **kw: Any) -> JobResult:
    root, db = world
    run = AugmentRun(pairs=pairs, seed=seed, augment=CONFIG, flow_dir=kw.pop("flow_dir", None))
    return run_augment(TrackingRoot(root), GTDatabase.open(db), out, run, **kw)


def _files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_every_written_pair_is_consistent(world: tuple[Path, Path], tmp_path: Path) -> None:
    root, _ = world
    result = _augment(world, tmp_path / "out", 3, 4)
    m = result.manifest
    assert m["complete"] and result.ran == 3 and m["counts"]["pairs"] == 3 and m["counts"]["pasted"] > 0
    ds = AugmentedDataset(tmp_path / "out")
    assert len(ds) == 3
    for k in range(3):
        pair = ds[k]
        assert_pair_invariants(pair)
        s = m["samples"][k]
        assert m["units"][f"{k:06d}"]["record"]["boxes1"] == len(pair.boxes1)
        source = load_pair(root, s["seq"], s["frame_tm1"])
        assert len(pair.boxes1) > len(source.boxes1)
        assert pair.points1.dtype == np.float32 and pair.flow.shape == (len(pair.points1), 3)


def test_same_bytes_on_one_or_two_workers_and_dask(
    world: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The samples and the manifest are the same bytes serially, on a forced pool of two and on Dask."""
    from dask.distributed import LocalCluster

    monkeypatch.setattr("dft_data.jobs.local.MIN_POOL_SECONDS", 0.0)
    _augment(world, tmp_path / "a", 3, 9)
    _augment(world, tmp_path / "b", 3, 9, workers=2)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        _augment(world, tmp_path / "c", 3, 9, scheduler=cluster.scheduler_address)
    assert sorted(_files(tmp_path / "a")) == ["000000.npz", "000001.npz", "000002.npz", "manifest.json"]
    assert _files(tmp_path / "a") == _files(tmp_path / "b") == _files(tmp_path / "c")


def test_rerun_resumes_other_options_refused_overwrite_replaces(
    world: tuple[Path, Path], tmp_path: Path
) -> None:
    out = tmp_path / "a"
    _augment(world, out, 2, 9)
    before = (out / "000000.npz").stat().st_mtime_ns
    again = _augment(world, out, 2, 9)
    assert again.skipped == 2 and again.ran == 0 and again.manifest["counts"]["pairs"] == 2
    assert (out / "000000.npz").stat().st_mtime_ns == before
    with pytest.raises(DftInputError, match=r"manifest.json: written with other options \(seed 9 -> 10\)"):
        _augment(world, out, 2, 10)
    assert (out / "000000.npz").stat().st_mtime_ns == before
    other = _augment(world, out, 1, 10, overwrite=True)
    assert other.ran == 1 and sorted(_files(out)) == ["000000.npz", "manifest.json"]
    _augment(world, tmp_path / "fresh", 1, 10)
    assert _files(out) == _files(tmp_path / "fresh")


def test_interrupted_then_resumed_counts_the_whole_job(
    world: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run stopped after 3 of 5 samples and resumed writes the manifest (counts over all 5 samples) and
    the files of one uninterrupted run."""
    full = _augment(world, tmp_path / "full", 5, 2).manifest
    real = run_module.augment_job

    def stop_at_three(job: run_module.AugmentJob) -> dict:
        if job.index == 3:
            raise KeyboardInterrupt
        return real(job)

    with monkeypatch.context() as m:
        m.setattr(run_module, "augment_job", stop_at_three)
        with pytest.raises(KeyboardInterrupt):
            _augment(world, tmp_path / "cut", 5, 2)
    cut = json.loads((tmp_path / "cut" / "manifest.json").read_text())
    assert not cut["complete"] and cut["counts"]["pairs"] == 3
    resumed = _augment(world, tmp_path / "cut", 5, 2)
    assert resumed.ran == 2 and resumed.skipped == 3
    assert resumed.manifest == full and full["counts"]["pairs"] == 5
    assert full["counts"]["pasted"] == sum(u["record"]["pasted"] for u in full["units"].values())
    assert _files(tmp_path / "cut") == _files(tmp_path / "full")


def test_flow_folder_gives_the_same_samples(world: tuple[Path, Path], tmp_path: Path) -> None:
    root, _ = world
    tr = TrackingRoot(root)
    run_flow(tr, tmp_path / "flow", FlowConfig())
    _augment(world, tmp_path / "x", 2, 3)
    _augment(world, tmp_path / "y", 2, 3, flow_dir=tmp_path / "flow")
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
    quick = ["augment", str(root), str(db), str(tmp_path / "aug"), "--pairs", "2", "--placement", "original",
             "--no-scaling", "--no-progress"]
    narrow = {"COLUMNS": "80"}  # what rich takes a pipe for: messages longer than that stay one line
    refused = runner.invoke(app, [*quick, "--seed", "2"], env=narrow)
    assert refused.exit_code == 2 and len(refused.output.strip().splitlines()) == 1
    assert "manifest.json" in refused.output and "seed 1 -> 2" in refused.output
    same = runner.invoke(app, [*quick, "--seed", "1"], env=narrow)
    (said,) = [line for line in same.output.splitlines() if "pairs written" in line]
    assert same.exit_code == 0 and len(said) > 80
    assert "0 pairs written" in said and "(2 already there)" in said and said.endswith("in all")
    replaced = runner.invoke(app, [*quick, "--seed", "2", "--overwrite", "--workers", "2"], env=env)
    assert replaced.exit_code == 0 and "2 pairs written" in replaced.output, replaced.output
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
