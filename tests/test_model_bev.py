"""The pillar BEV backbone and the centre head: CornerNet's radius by hand, targets that decode back to
their boxes, the pillar max-pool and the bilinear gather against plain loops, the focal and L1 losses
against a numpy transcription, rotated NMS by hand, and a pillar model that trains, detects and reloads."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from helpers import SMALL_MODEL  # noqa: E402

from dft_bench.model.api import ModelRunner, load_model  # noqa: E402
from dft_bench.model.bev import (  # noqa: E402
    OUT_STRIDE,
    REG_CODE,
    BevGrid,
    CenterTargets,
    PillarEncoder,
    PillarVSABackbone,
    center_loss,
    center_targets,
    decode_centers,
    gaussian_radius,
    rotated_nms,
)
from dft_bench.model.config import BackboneConfig, Config, TrainConfig, config_from_dict  # noqa: E402
from dft_bench.model.data import TrainingPair, build_training_pair  # noqa: E402
from dft_bench.model.heads import MEAN_SIZES  # noqa: E402
from dft_bench.model.network import build_network  # noqa: E402
from dft_bench.model.train import CHECKPOINT, CONFIG, LOSS_NAMES, WEIGHTS, train  # noqa: E402
from dft_data.errors import DftInputError  # noqa: E402
from dft_data.flow.labels import compute_flow  # noqa: E402
from dft_data.flow.pairs import FramePair  # noqa: E402
from dft_data.geometry import SE3  # noqa: E402

RANGE = (0.0, -40.0, -3.0, 70.4, 40.0, 1.0)
GRID = BevGrid.from_range(RANGE, 0.4)
SIZES = MEAN_SIZES.numpy()


def test_grid_of_the_default_range() -> None:
    assert (GRID.nx, GRID.ny, GRID.out_shape, GRID.out_cell) == (176, 200, (100, 88), 0.8)
    odd = BevGrid.from_range((0.0, 0.0, 0.0, 10.0, 9.0, 1.0), 1.0)
    assert (odd.nx, odd.ny) == (12, 12)  # rounded up to whole multiples of 4


def test_gaussian_radius_by_hand() -> None:
    # a 10 x 10 cell box at CornerNet's 0.7 overlap: the third case, (-28 + sqrt(28^2 - 4 * 2.8 * -30)) / 2
    assert gaussian_radius(np.array([10.0]), np.array([10.0]), 0.7)[0] == pytest.approx(2.733201, abs=1e-6)
    r = gaussian_radius(np.array([2.0, 4.0, 8.0]), np.array([1.0, 2.0, 4.0]))
    assert np.all(np.diff(r) > 0)  # larger boxes tolerate larger shifts


def test_one_box_draws_a_gaussian_peaking_at_its_centre_cell() -> None:
    box = np.array([[10.3, -5.2, -0.8, 4.1, 1.7, 1.5, 0.3]])
    t = center_targets(box, np.array([0]), GRID, 2, SIZES)
    row, col = int(t.cell[0]) // 88, int(t.cell[0]) % 88
    assert (row, col) == (43, 12)  # floor((-5.2 + 40) / 0.8), floor(10.3 / 0.8)
    h = t.heatmap.numpy()
    assert h[0, row, col] == 1.0 and (h == 1.0).sum() == 1 and h[1:].max() == 0.0
    r = max(2, int(gaussian_radius(np.array([4.1 / 0.8]), np.array([1.7 / 0.8]))[0]))
    sigma = (2 * r + 1) / 6.0
    assert h[0, row, col + 1] == pytest.approx(np.exp(-1 / (2 * sigma**2)), rel=1e-6)
    assert h[0, row, col + r + 1] == 0.0 and h[0, row + r, col] > 0.0
    np.testing.assert_allclose(
        t.code[0].numpy(),
        [
            10.3 / 0.8 - 12,
            34.8 / 0.8 - 43,
            -0.8,
            *np.log([4.1 / 3.9, 1.7 / 1.6, 1.5 / 1.56]),
            np.sin(0.3),
            np.cos(0.3),
        ],
        rtol=1e-5,
        atol=1e-6,
    )


def test_boxes_outside_the_grid_give_no_target() -> None:
    boxes = np.array([[-3.0, 0.0, -1.0, 4.0, 1.6, 1.5, 0.0], [30.0, 41.0, -1.0, 4.0, 1.6, 1.5, 0.0]])
    t = center_targets(boxes, np.array([0, 0]), GRID, 2, SIZES)
    assert t.cell.shape == (0,) and float(t.heatmap.max()) == 0.0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_ideal_head_outputs_decode_to_the_boxes(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    cells = rng.choice(100 * 88, n, replace=False)  # distinct centre cells
    row, col = cells // 88, cells % 88
    cls = rng.integers(0, 3, n)
    boxes = np.c_[
        (col + rng.uniform(0.01, 0.99, n)) * 0.8,
        -40.0 + (row + rng.uniform(0.01, 0.99, n)) * 0.8,
        rng.uniform(-2, 0, n),
        SIZES[cls] * rng.uniform(0.7, 1.4, (n, 3)),
        rng.uniform(-np.pi, np.pi, n),
    ]
    t = center_targets(boxes, cls, GRID, 2, SIZES)
    logits = torch.full(t.heatmap.shape, -8.0)
    logits[t.heatmap == 1.0] = 6.0
    reg = torch.zeros(REG_CODE, *GRID.out_shape)
    reg.reshape(REG_CODE, -1)[:, t.cell] = t.code.t()
    got, scores, got_cls = decode_centers(logits, reg, GRID, MEAN_SIZES, 64, 0.5)
    assert got.shape == (n, 7) and np.all(scores > 0.99)
    order = np.lexsort((got[:, 1], got[:, 0]))
    want = np.lexsort((boxes[:, 1], boxes[:, 0]))
    np.testing.assert_allclose(got[order, :6], boxes[want, :6], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.cos(got[order, 6] - boxes[want, 6]), 1.0, atol=1e-6)
    np.testing.assert_array_equal(got_cls[order], cls[want])


def test_decode_keeps_local_maxima_above_the_threshold() -> None:
    logits = torch.full((3, *GRID.out_shape), -8.0)
    logits[0, 10, 10], logits[0, 10, 11] = 2.0, 1.0  # the neighbour is not a peak
    logits[2, 50, 50] = -1.0  # a peak below the threshold
    boxes, scores, cls = decode_centers(
        logits, torch.zeros(REG_CODE, *GRID.out_shape), GRID, MEAN_SIZES, 64, 0.3
    )
    assert boxes.shape == (1, 7) and cls.tolist() == [0]
    assert scores[0] == pytest.approx(1 / (1 + np.exp(-2.0)), rel=1e-6)
    np.testing.assert_allclose(boxes[0, :2], [8.0, -32.0], atol=1e-6)  # the cell's corner: offsets 0
    np.testing.assert_allclose(boxes[0, 3:6], SIZES[0], rtol=1e-6)


def test_pillar_encoder_max_pools_each_pillar() -> None:
    grid = BevGrid.from_range((0.0, 0.0, -3.0, 4.0, 4.0, 1.0), 1.0)
    enc = PillarEncoder(grid, 5)
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 2.9, (40, 2)), rng.uniform(-2, 0, 40), rng.uniform(0, 1, 40)].astype(
        np.float32
    )
    with torch.no_grad():
        out = enc(torch.from_numpy(pts)).numpy()
    assert out.shape == (5, 4, 4)
    for i in range(4):
        for j in range(4):
            inside = (np.floor(pts[:, 1]) == i) & (np.floor(pts[:, 0]) == j)
            if not inside.any():
                assert np.all(out[:, i, j] == 0.0)
                continue
            p = pts[inside].astype(np.float64)
            feats = np.c_[
                p[:, 0] - (j + 0.5), p[:, 1] - (i + 0.5), p[:, 2], p[:, 3], p[:, :3] - p[:, :3].mean(0)
            ]
            with torch.no_grad():
                emb = enc.mlp(torch.from_numpy(feats.astype(np.float32))).numpy()
            np.testing.assert_allclose(out[:, i, j], emb.max(0), rtol=1e-5, atol=1e-6)


def test_key_points_gather_the_map_bilinearly() -> None:
    cfg = BackboneConfig(
        name="pillar_vsa", sa1_k=4, sa1_channels=(4,), pillar_channels=4, bev_channels=(4, 4, 4)
    )
    bb = PillarVSABackbone(cfg, RANGE)
    rows, cols = GRID.out_shape
    ramp = torch.zeros(bb.bev_channels, rows, cols)
    ramp[0] = torch.arange(cols, dtype=torch.float32)[None, :]  # value = column index at cell centres
    ramp[1] = torch.arange(rows, dtype=torch.float32)[:, None]
    rng = np.random.default_rng(1)
    kp = np.c_[rng.uniform(2, 68, 20), rng.uniform(-38, 38, 20), rng.uniform(-2, 0, 20)].astype(np.float32)
    pts = np.c_[kp, np.zeros(20)].astype(np.float32)
    with torch.no_grad():
        f = bb.gather(torch.from_numpy(pts), torch.from_numpy(kp), ramp).numpy()
    sa = bb.sa1.out_channels
    np.testing.assert_allclose(f[:, sa], kp[:, 0] / 0.8 - 0.5, atol=1e-4)
    np.testing.assert_allclose(f[:, sa + 1], (kp[:, 1] + 40) / 0.8 - 0.5, atol=1e-4)
    np.testing.assert_allclose(f[:, -1], kp[:, 2])
    assert f.shape == (20, bb.out_channels) and np.all(f[:, sa + 2 : sa + bb.bev_channels] == 0.0)


def test_center_loss_matches_a_numpy_transcription() -> None:
    rng = np.random.default_rng(2)
    heat = np.zeros((3, 6, 5), np.float32)
    heat[1, 2, 3] = 1.0
    heat[1, 2, 2], heat[1, 3, 3] = 0.6, 0.3
    code = rng.normal(size=(1, REG_CODE)).astype(np.float32)
    t = CenterTargets(
        torch.from_numpy(heat), torch.tensor([2 * 5 + 3]), torch.tensor([1]), torch.from_numpy(code)
    )
    logits = rng.normal(size=(3, 6, 5)).astype(np.float32)
    reg = rng.normal(size=(REG_CODE, 6, 5)).astype(np.float32)
    hm, l1 = center_loss(torch.from_numpy(logits), torch.from_numpy(reg), t)
    p = 1 / (1 + np.exp(-logits.astype(np.float64)))
    pos = heat == 1.0
    want = (
        -(np.log(p[pos]) * (1 - p[pos]) ** 2).sum()
        - (np.log(1 - p[~pos]) * p[~pos] ** 2 * (1 - heat[~pos]) ** 4).sum()
    )
    assert float(hm) == pytest.approx(want, rel=1e-5)
    assert float(l1) == pytest.approx(np.abs(reg[:, 2, 3] - code[0]).sum(), rel=1e-5)
    empty = CenterTargets(
        torch.zeros(3, 6, 5),
        torch.zeros(0, dtype=torch.long),
        torch.zeros(0, dtype=torch.long),
        torch.zeros(0, REG_CODE),
    )
    hm0, l10 = center_loss(torch.from_numpy(logits), torch.from_numpy(reg), empty)
    assert float(l10) == 0.0 and float(hm0) == pytest.approx(-(np.log(1 - p) * p**2).sum(), rel=1e-5)


def test_rotated_nms_suppresses_within_a_class_only() -> None:
    boxes = np.array(
        [
            [10.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0],
            [10.5, 0.0, -1.0, 4.0, 2.0, 1.5, 0.1],  # overlaps the first: IoU ~ 0.8
            [10.2, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0],  # overlaps too, but another class
            [20.0, 5.0, -1.0, 4.0, 2.0, 1.5, 0.0],  # alone
        ]
    )
    scores = np.array([0.6, 0.9, 0.5, 0.4])
    assert rotated_nms(boxes, scores, np.array([0, 0, 1, 0]), 0.1).tolist() == [1, 2, 3]
    assert rotated_nms(boxes, scores, np.array([0, 0, 0, 0]), 0.1).tolist() == [1, 3]
    assert rotated_nms(boxes[:0], scores[:0], np.zeros(0, int), 0.1).tolist() == []


def test_config_names_the_known_backbones(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="known: set_abstraction, pillar_vsa"):
        config_from_dict({"model": {"backbone": {"name": "voxel"}}}, tmp_path / "c.json")
    with pytest.raises(DftInputError, match="bev_channels"):
        config_from_dict({"model": {"backbone": {"bev_channels": [8, 8]}}}, tmp_path / "c.json")


PILLAR = replace(
    SMALL_MODEL,
    input_points=1400,
    point_range=(-16.0, -16.0, -3.0, 16.0, 16.0, 1.0),
    backbone=BackboneConfig(
        name="pillar_vsa",
        sa1_k=8,
        sa1_channels=(8, 16),
        pillar_size=0.5,
        pillar_channels=8,
        bev_channels=(8, 16, 16),
    ),
    min_votes=3,
    center_hidden=16,
    center_score_threshold=0.05,
)


def _surface(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    local = rng.uniform(-0.5, 0.5, (n, 3)) * box[3:6]
    face = rng.integers(0, 2, n)
    local[face == 0, 0] = np.sign(local[face == 0, 0]) * box[3] / 2
    local[face == 1, 1] = np.sign(local[face == 1, 1]) * box[4] / 2
    return SE3.from_yaw(box[6], box[:3]).transform_from(local)


def _pair(seed: int) -> FramePair:
    """Ground and a car moving 0.8 m forward, static ego."""
    rng = np.random.default_rng(seed)
    b1 = np.array([[5.0 + seed, 2.0, -0.95, 3.9, 1.6, 1.5, 0.3]])
    b2 = b1.copy()
    b2[0, 0] += 0.8

    def scan(b: np.ndarray) -> np.ndarray:
        ground = np.c_[rng.uniform(-15, 15, (1000, 2)), np.full(1000, -1.7)]
        xyz = np.vstack([ground, _surface(rng, b[0], 300)])
        return np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)

    p1, p2 = scan(b1), scan(b2)
    flow = compute_flow(p1, b1, np.arange(1), b2, np.arange(1), SE3.identity())
    cls = np.array(["Car"])
    ids = np.arange(1)
    return FramePair(p1, p2, b1, b2, ids, ids, cls, cls, flow.flow, flow.valid, SE3.identity())


class _Source:
    def __init__(self) -> None:
        self.pairs = [build_training_pair(_pair(i), PILLAR) for i in range(2)]

    def __len__(self) -> int:
        return len(self.pairs)

    def sample(self, index: int, rng: np.random.Generator) -> TrainingPair:
        return self.pairs[index]


def _cfg(steps: int) -> Config:
    return Config(
        PILLAR, TrainConfig(steps=steps, lr=3e-3, checkpoint_every=5, device="cpu", seed=0, threads=1)
    )


def test_pillar_model_trains_detects_and_reloads(tmp_path: Path) -> None:
    source = _Source()
    assert source.pairs[0].box_points1.tolist() == [300]
    result = train(_cfg(40), tmp_path / "run", source)
    h = result.history
    assert h.shape == (40, len(LOSS_NAMES))
    centre = h[:, LOSS_NAMES.index("center")]
    assert centre[-5:].mean() < 0.5 * centre[:5].mean()
    runner = load_model(tmp_path / "run" / WEIGHTS, tmp_path / "run" / CONFIG)
    pair = _pair(0)
    det1, det2, flow = runner.detect_and_flow(pair.points1, pair.points2)
    assert flow.shape == (pair.points1.shape[0], 3)
    assert len(det1.classes) >= 1 and det1.classes[0] == "Car"
    assert det1.boxes.shape[1] == 7 and np.all(np.diff(det1.scores) <= 0)
    assert np.linalg.norm(det1.boxes[0, :2] - pair.boxes1[0, :2]) < 2.0
    again = ModelRunner(build_network(PILLAR), "cpu")
    again.model.load_state_dict(torch.load(tmp_path / "run" / WEIGHTS, weights_only=True))
    np.testing.assert_array_equal(again.detect(pair.points1)[0], runner.detect(pair.points1)[0])


def test_a_run_from_before_the_centre_head_resumes(tmp_path: Path) -> None:
    source = _Source()
    train(_cfg(4), tmp_path / "r", source, stop_after=2)
    ckpt = tmp_path / "r" / CHECKPOINT
    state = torch.load(ckpt, weights_only=True)
    state["history"] = state["history"][:, :4]  # the four loss columns of older runs
    torch.save(state, ckpt)
    result = train(_cfg(4), tmp_path / "r", source)
    assert result.history.shape == (4, len(LOSS_NAMES))
    assert np.all(result.history[:2, -1] == 0.0) and np.all(result.history[2:, -1] > 0.0)


def test_pillar_grid_is_whole_cells_of_the_output_stride() -> None:
    g = BevGrid.from_range(PILLAR.point_range, 0.5)
    assert g.nx % (2 * OUT_STRIDE) == 0 and g.out_shape == (32, 32)


THINNED = replace(PILLAR, input_points=400, bev_points=2000)


def test_bev_points_must_not_thin_more_than_the_input_points(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="bev_points"):
        config_from_dict({"model": {"input_points": 4096, "bev_points": 1000}}, tmp_path / "c.json")
    cfg = config_from_dict({"model": {"input_points": 4096, "bev_points": 0}}, tmp_path / "c.json")
    assert cfg.model.bev_points == 0
    with pytest.raises(DftInputError, match="needs the pillar_vsa backbone"):
        config_from_dict({"model": {"backbone": {"name": "set_abstraction"}, "bev_points": 65536}},
                         tmp_path / "c.json")
    pillar = {"model": {"backbone": {"name": "pillar_vsa"}, "bev_points": 65536}}
    assert config_from_dict(pillar, tmp_path / "c.json").model.bev_points == 65536


def test_bev_points_give_the_pillar_encoder_the_whole_scan() -> None:
    pair = _pair(0)
    s = build_training_pair(pair, THINNED)
    assert s.points1.shape == (400, 4) and s.seg1.shape == (400,)
    np.testing.assert_array_equal(s.bev_points1, pair.points1)  # all 1300 points lie in the range
    np.testing.assert_array_equal(s.bev_points2, pair.points2)
    assert s.box_points1.tolist() == [300]  # the car's points that the BEV map sees, not the 400's
    off = build_training_pair(pair, replace(THINNED, bev_points=0))
    assert off.bev_points1 is off.points1 and 0 < off.box_points1[0] < 300


def test_the_centre_head_reads_the_bev_points() -> None:
    pair = _pair(0)
    s = build_training_pair(pair, THINNED)
    net = build_network(THINNED).eval()
    x, bev = torch.from_numpy(s.points1), torch.from_numpy(s.bev_points1)
    with torch.inference_mode():
        e = net.encode(x, bev)
        heatmap, _ = net.center_head(net.backbone.bev_map(bev))
        thinned = net.encode(x)
    torch.testing.assert_close(e.heatmap, heatmap, rtol=0, atol=0)
    assert not torch.equal(e.heatmap, thinned.heatmap)
    torch.testing.assert_close(e.keypoints, thinned.keypoints, rtol=0, atol=0)  # key points: the 400
    _, runner_enc = ModelRunner(net, "cpu")._encode(pair.points1)
    torch.testing.assert_close(runner_enc.heatmap, heatmap, rtol=0, atol=0)
