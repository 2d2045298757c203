"""Training: shapes through the network, a few steps lower the loss, checkpoint resume is exact,
training samples from pairs, and the `dft train` CLI on bad input."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dft_cli.main import app  # noqa: E402
from helpers import SMALL_MODEL as SMALL  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from dft_bench.model.config import Config, ModelConfig, TrainConfig  # noqa: E402
from dft_bench.model.data import (  # noqa: E402
    IGNORE,
    RootPairs,
    TrainingPair,
    build_training_pair,
    crop_fov,
    in_fov,
    select_points,
)
from dft_bench.model.heads import BOX_CODE, NUM_SEG  # noqa: E402
from dft_bench.model.network import build_network  # noqa: E402
from dft_bench.model.train import CHECKPOINT, LOSS_NAMES, WEIGHTS, train  # noqa: E402
from dft_data.flow.labels import compute_flow  # noqa: E402
from dft_data.flow.pairs import FramePair  # noqa: E402
from dft_data.geometry import SE3, box_motion  # noqa: E402


@dataclass(frozen=True)
class ToyPair:
    points1: np.ndarray
    points2: np.ndarray
    boxes1: np.ndarray
    boxes2: np.ndarray
    classes1: np.ndarray
    classes2: np.ndarray
    flow: np.ndarray
    valid: np.ndarray


def _box_surface(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    """n points on the sides and top of a box (7,), lidar frame."""
    local = rng.uniform(-0.5, 0.5, (n, 3)) * box[3:6]
    face = rng.integers(0, 3, n)
    local[face == 0, 0] = np.sign(local[face == 0, 0]) * box[3] / 2
    local[face == 1, 1] = np.sign(local[face == 1, 1]) * box[4] / 2
    local[face == 2, 2] = box[5] / 2
    return SE3.from_yaw(box[6], box[:3]).transform_from(local)


def toy_pair(seed: int) -> ToyPair:
    """Ground plus a moving car, a pedestrian and a van; the ego moves 0.5 m forward."""
    rng = np.random.default_rng(seed)
    boxes1 = np.array(
        [
            [8.0, 3.0, -0.9, 3.9, 1.6, 1.5, 0.2],
            [-5.0, 4.0, -0.8, 0.8, 0.6, 1.7, 0.0],
            [0, -8, -0.6, 5, 2, 2.2, 0],
        ]
    )
    classes = np.array(["Car", "Pedestrian", "Van"])
    ego = SE3.from_yaw(0.0, [-0.5, 0.0, 0.0])  # lidar_t_SE3_lidar_tm1: the world slides back
    moved = boxes1.copy()
    moved[0, :2] += [0.8, 0.1]
    moved[0, 6] += 0.05
    boxes2 = moved.copy()
    boxes2[:, :3] = ego.transform_from(moved[:, :3])

    def scan(boxes: np.ndarray, shift: float) -> np.ndarray:
        ground = np.c_[rng.uniform(-20, 20, (800, 2)), np.full(800, -1.7)]
        ground[:, 0] += shift
        objs = [_box_surface(rng, b, 120) for b in boxes]
        xyz = np.vstack([ground, *objs])
        return np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)

    p1, p2 = scan(boxes1, 0.0), scan(boxes2, -0.5)
    labels = compute_flow(p1, boxes1, np.arange(3), boxes2, np.arange(3), ego)
    assert np.allclose(box_motion(boxes1[0], boxes2[0]).transform_from(boxes1[0, :3]), boxes2[0, :3])
    return ToyPair(p1, p2, boxes1, boxes2, classes, classes, labels.flow, labels.valid)


class ToySource:
    def __init__(self, n: int, cfg: ModelConfig) -> None:
        self.pairs = [build_training_pair(toy_pair(i), cfg) for i in range(n)]

    def __len__(self) -> int:
        return len(self.pairs)

    def sample(self, index: int, rng: np.random.Generator) -> TrainingPair:
        return self.pairs[index]


def test_training_pair_labels() -> None:
    pair = toy_pair(0)
    s = build_training_pair(pair, SMALL)
    assert s.points1.shape == (900, 4) and s.flow.shape == (900, 3)
    # car points get label 1, pedestrian 2, van points are ignored, ground 0
    assert {0, 1, 2, IGNORE} == set(np.unique(s.seg1).tolist())
    car = s.seg1 == 1
    np.testing.assert_allclose(s.point_boxes1[car], np.repeat(pair.boxes1[:1], car.sum(), 0), rtol=1e-6)
    assert s.inbox[car].all() and not s.inbox[s.seg1 == 0].any()
    assert s.boxes1.shape == (2, 7) and list(s.classes1) == ["Car", "Pedestrian"]  # the van is not a class
    assert s.box_points1.tolist() == [int((s.seg1 == 1).sum()), int((s.seg1 == 2).sum())]
    assert s.box_points1.min() > 0


def test_select_points_crops_and_thins_deterministically() -> None:
    pts = np.c_[np.linspace(-50, 50, 1001), np.zeros((1001, 3))].astype(np.float32)
    cfg = ModelConfig(input_points=100, num_keypoints=50, point_range=(-40.0, -40.0, -3.0, 40.0, 40.0, 1.0))
    idx = select_points(pts, cfg)
    assert len(idx) == 100 and np.all((pts[idx, 0] >= -40.0) & (pts[idx, 0] < 40.0))
    np.testing.assert_array_equal(idx, select_points(pts, cfg))


def test_in_fov_known_azimuths() -> None:
    # azimuths 0, 30, 44.9, 45.1, 90, 180, -44.9, -60 deg at 10 m
    az = np.deg2rad([0.0, 30.0, 44.9, 45.1, 90.0, 180.0, -44.9, -60.0])
    pts = np.c_[10 * np.cos(az), 10 * np.sin(az)]
    assert in_fov(pts, 90.0).tolist() == [True, True, True, False, False, False, True, False]
    assert in_fov(pts, 0.0).all() and in_fov(pts, 360.0).all()


def test_select_points_reads_only_the_field_of_view() -> None:
    pair = toy_pair(0)
    cfg = ModelConfig(input_points=10**5, num_keypoints=50, point_range=(-40.0, -40.0, -3.0, 40.0, 40.0, 1.0))
    idx = select_points(pair.points1, dataclasses.replace(cfg, fov_deg=80.0))
    az = np.degrees(np.arctan2(pair.points1[:, 1], pair.points1[:, 0]))
    np.testing.assert_array_equal(idx, np.flatnonzero(np.abs(az) <= 40.0))
    np.testing.assert_array_equal(select_points(pair.points1, cfg), np.arange(len(pair.points1)))


def test_crop_fov_keeps_the_rows_of_frame_t_minus_1_together() -> None:
    toy = toy_pair(1)
    pair = FramePair(
        toy.points1, toy.points2, toy.boxes1, toy.boxes2, np.arange(3), np.arange(3), toy.classes1,
        toy.classes2, toy.flow, toy.valid, point_track_id=np.arange(len(toy.points1), dtype=np.int32),
    )
    out = crop_fov(pair, 60.0)
    keep = np.flatnonzero(in_fov(toy.points1, 60.0))
    assert 0 < len(keep) < len(toy.points1)
    np.testing.assert_array_equal(out.point_track_id, keep)  # the ids name the original rows
    np.testing.assert_array_equal(out.points1, toy.points1[keep])
    np.testing.assert_array_equal(out.flow, toy.flow[keep])
    np.testing.assert_array_equal(out.valid, toy.valid[keep])
    np.testing.assert_array_equal(out.points2, toy.points2[in_fov(toy.points2, 60.0)])
    np.testing.assert_array_equal(out.boxes1, pair.boxes1)  # boxes kept; the empty ones drop out later
    assert crop_fov(pair, 0.0) is pair


def test_training_samples_are_cropped_before_augmentation() -> None:
    """A 180 deg flip about z after the crop: with the crop first, no point of the sample lies in the
    wedge behind the sensor that the crop removed (the rotated wedge is the crop's mirror image)."""
    from dft_data.augment.augmentor import PairAugmentor
    from dft_data.augment.config import AugmentConfig, RandomRotation

    toy = toy_pair(2)
    pair = FramePair(toy.points1, toy.points2, toy.boxes1, toy.boxes2, np.arange(3), np.arange(3),
                     toy.classes1, toy.classes2, toy.flow, toy.valid)
    cfg = ModelConfig(input_points=100000, num_keypoints=50, fov_deg=90.0,
                      point_range=(-40.0, -40.0, -3.0, 40.0, 40.0, 1.0))

    class OnePair(RootPairs):
        def __init__(self) -> None:
            self.cfg, self.flow_dir = cfg, None
            half_turn = AugmentConfig(steps=(RandomRotation(range_deg=(180.0, 180.0)),))
            self.augmentor = PairAugmentor(half_turn, None)

        def pair(self, index: int) -> FramePair:
            return pair

    s = OnePair().sample(0, np.random.default_rng(0))
    # cropped to +-45 deg, rotated by 180 deg: every point left the wedge that select_points then keeps
    assert s.points1.shape[0] == 0 and s.points2.shape[0] == 0


@pytest.mark.parametrize("guidance", [True, False])
def test_network_shapes(guidance: bool) -> None:
    cfg = ModelConfig(**{**SMALL.__dict__, "guidance": guidance})
    net = build_network(cfg)
    s = build_training_pair(toy_pair(1), cfg)
    e1, e2, flow = net(torch.from_numpy(s.points1), torch.from_numpy(s.points2))
    assert e1.keypoints.shape == (96, 3) and e1.logits.shape == (96, NUM_SEG)
    assert e1.box_codes.shape == (96, BOX_CODE) and e1.detections.shape == (96, 8)
    assert flow.shape == (96, 3)
    dense = net.dense_flow(torch.from_numpy(s.points1), e1, flow)
    assert dense.shape == (900, 3)


def _cfg(steps: int, **train: object) -> Config:
    return Config(SMALL, TrainConfig(steps=steps, lr=3e-3, checkpoint_every=2, seed=3, threads=1, **train))


def test_a_few_steps_reduce_the_loss(tmp_path: Path) -> None:
    source = ToySource(1, SMALL)
    result = train(_cfg(30), tmp_path / "run", source)
    h = result.history
    assert h.shape == (30, len(LOSS_NAMES))
    assert h[-5:, 0].mean() < 0.7 * h[:5, 0].mean()
    assert h[-5:, 3].mean() < h[:5, 3].mean()  # the flow loss too
    assert (tmp_path / "run" / WEIGHTS).is_file()


def test_resume_gives_identical_results(tmp_path: Path) -> None:
    source = ToySource(2, SMALL)
    cfg = _cfg(6)
    whole = train(cfg, tmp_path / "a", source)
    first = train(cfg, tmp_path / "b", source, stop_after=3)
    assert first.steps_run == 3 and not (tmp_path / "b" / WEIGHTS).exists()
    second = train(cfg, tmp_path / "b", source)
    assert second.steps_run == 3
    np.testing.assert_array_equal(whole.history, second.history)
    wa = torch.load(tmp_path / "a" / WEIGHTS, weights_only=True)
    wb = torch.load(tmp_path / "b" / WEIGHTS, weights_only=True)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    # a finished run is skipped
    assert train(cfg, tmp_path / "b", source).steps_run == 0
    assert "optimizer" in torch.load(tmp_path / "b" / CHECKPOINT, weights_only=True)


def test_a_different_config_in_the_same_folder_is_refused(tmp_path: Path) -> None:
    source = ToySource(1, SMALL)
    train(_cfg(2), tmp_path / "r", source)
    from dft_data.errors import DftInputError

    with pytest.raises(DftInputError, match="different config"):
        train(_cfg(4), tmp_path / "r", source)


def test_cli_train_bad_config_is_one_line_exit_2(tmp_path: Path) -> None:
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": {"stepz": 3}}))
    result = CliRunner().invoke(app, ["train", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "unknown key" in result.output and str(cfg) in result.output.replace("\n", "")
    cfg.write_text(json.dumps({"train": {"root": str(tmp_path / "nowhere"), "augment": False}}))
    result = CliRunner().invoke(app, ["train", "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
