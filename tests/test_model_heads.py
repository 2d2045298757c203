"""Detection head decoding, detection-guided weights (both switch positions), cost layer, voting + NMS."""

from __future__ import annotations

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.extra.numpy import arrays

torch = pytest.importorskip("torch")

from dft_bench.model.heads import (  # noqa: E402
    MEAN_SIZES,
    CostLayer,
    decode_boxes,
    detection_vectors,
    guidance_weights,
    vote_and_nms,
)


def test_guidance_weights_hand_computed() -> None:
    # one point, K = 2 neighbours at 1 m and 3 m; detection distances 2 and 0.5 (eps tiny)
    geo = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
    det = torch.tensor([[2.0, 0.5]], dtype=torch.float64)
    w = guidance_weights(geo, det, eps=1e-12)
    # w_e = (1, 1/3) -> (0.75, 0.25); w_o = (0.5, 2) -> (0.2, 0.8); mean -> (0.475, 0.525)
    np.testing.assert_allclose(w.numpy(), [[0.475, 0.525]], rtol=1e-9)
    np.testing.assert_allclose(w.sum(1).numpy(), [1.0])


def test_guidance_eps_enters_both_reciprocals() -> None:
    w = guidance_weights(torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 1.0]]), eps=1.0)
    # w_e = (1, 0.5) -> (2/3, 1/3); w_o equal -> (0.5, 0.5)
    np.testing.assert_allclose(w.numpy(), [[(2 / 3 + 0.5) / 2, (1 / 3 + 0.5) / 2]], rtol=1e-6)


def _cost_inputs() -> tuple[torch.Tensor, ...]:
    p1 = torch.tensor([[0.0, 0, 0]], dtype=torch.float64)
    p2 = torch.tensor([[1.0, 0, 0], [0, 2, 0], [0, 0, 4], [9, 9, 9]], dtype=torch.float64)
    f1 = torch.ones(1, 2, dtype=torch.float64)
    f2 = torch.arange(8, dtype=torch.float64).reshape(4, 2)
    o1 = torch.zeros(1, 8, dtype=torch.float64)
    o2 = torch.zeros(4, 8, dtype=torch.float64)
    o2[0, 7], o2[1, 7], o2[2, 7] = 4.0, 1.0, 2.0  # detection distances 4, 1, 2
    return p1, f1, p2, f2, o1, o2


def test_cost_layer_with_guidance_uses_the_formula() -> None:
    p1, f1, p2, f2, o1, o2 = _cost_inputs()
    layer = CostLayer(2, [5], k=3, guidance=True, eps=1e-9).double()
    idx = torch.tensor([[0, 1, 2]])
    w = layer.weights(p1, p2, o1, o2, idx)
    we = np.array([1.0, 0.5, 0.25])
    wo = np.array([0.25, 1.0, 0.5])
    want = 0.5 * (we / we.sum() + wo / wo.sum())
    np.testing.assert_allclose(w.detach().numpy()[0], want, rtol=1e-7)
    # the cost volume is the weighted sum of h over the 3 nearest points (the far 4th is left out)
    rel = p1[:, None] - p2[idx]
    h = layer.h(torch.cat([f1[:, None].expand(-1, 3, -1), f2[idx], rel], -1))
    want_cost = (torch.from_numpy(want)[None, :, None] * h).sum(1)
    torch.testing.assert_close(layer(p1, f1, p2, f2, o1, o2), want_cost)
    assert layer.weight_net is None


def test_cost_layer_without_guidance_learns_the_weight_from_offsets() -> None:
    p1, f1, p2, f2, o1, o2 = _cost_inputs()
    layer = CostLayer(2, [5], k=3, guidance=False, eps=1e-9).double()
    idx = torch.tensor([[0, 1, 2]])
    w = layer.weights(p1, p2, o1, o2, idx)
    want = layer.weight_net(p1[:, None] - p2[idx])[..., 0]
    torch.testing.assert_close(w, want)
    # detection results play no part when guidance is off
    o2_changed = o2 + 100.0
    torch.testing.assert_close(layer(p1, f1, p2, f2, o1, o2_changed), layer(p1, f1, p2, f2, o1, o2))
    # the learned weight gets gradients
    layer(p1, f1, p2, f2, o1, o2).sum().backward()
    assert layer.weight_net[0].weight.grad is not None


def test_decode_boxes_hand_case() -> None:
    kp = torch.tensor([[1.0, 2.0, 0.0]])
    codes = torch.zeros(1, 14)
    codes[0, :3] = torch.tensor([0.5, -0.5, 0.25])
    codes[0, 6:9] = torch.log(torch.tensor([2.0, 1.0, 1.0]))  # pedestrian residual: length doubled
    codes[0, 12], codes[0, 13] = 1.0, 0.0  # sin 1, cos 0: yaw pi / 2
    box = decode_boxes(kp, codes, torch.tensor([1]))[0].numpy()
    ped = MEAN_SIZES[1].numpy()
    np.testing.assert_allclose(box, [1.5, 1.5, 0.25, 2 * ped[0], ped[1], ped[2], np.pi / 2], rtol=1e-6)


def test_detection_vectors_scale_box_by_score() -> None:
    boxes = torch.tensor([[10.0, 0, 0, 4, 2, 1.5, 0.3]])
    o = detection_vectors(boxes, torch.tensor([0.5]))
    np.testing.assert_allclose(o.numpy(), [[5.0, 0, 0, 2, 1, 0.75, 0.15, 0.5]], rtol=1e-6)


def test_vote_and_nms_clusters_two_objects() -> None:
    car = np.array([10.0, 0, -1, 4, 1.8, 1.5, 0.0])
    rng = np.random.default_rng(0)
    votes_a = car + np.r_[rng.normal(0, 0.05, (6, 3)).T, np.zeros((4, 6))].T
    votes_b = car + np.array([0, 8.0, 0, 0, 0, 0, 0])
    votes = np.vstack([votes_a, votes_b[None].repeat(3, 0), car[None] + [0, -20, 0, 0, 0, 0, 0]])
    scores = np.r_[np.full(6, 0.9), np.full(3, 0.8), 0.95]  # the lone vote has the top score
    classes = np.zeros(10, dtype=np.int64)
    boxes, s, names = vote_and_nms(votes, scores, classes, 0.5, 0.1, min_votes=3)
    assert names == ["Car", "Car"]  # the single-vote cluster is dropped
    np.testing.assert_allclose(boxes[0, :3], votes_a[:, :3].mean(0), atol=1e-9)
    np.testing.assert_allclose(boxes[1], votes_b, atol=1e-9)
    np.testing.assert_allclose(s, [0.9, 0.8])


def test_vote_and_nms_threshold_and_empty() -> None:
    b = np.array([[0.0, 0, 0, 1, 1, 1, 0]] * 3)
    boxes, s, names = vote_and_nms(b, np.array([0.1, 0.2, 0.3]), np.zeros(3, np.int64), 0.5, 0.1, 1)
    assert boxes.shape == (0, 7) and s.shape == (0,) and names == []


@settings(max_examples=40, deadline=None)
@given(
    geo=arrays(np.float64, (3, 5), elements=st.floats(0.0, 50.0)),
    det=arrays(np.float64, (3, 5), elements=st.floats(0.0, 100.0)),
    perm=st.permutations(range(5)),
)
def test_guidance_weights_properties(geo: np.ndarray, det: np.ndarray, perm: list[int]) -> None:
    w = guidance_weights(torch.from_numpy(geo), torch.from_numpy(det), eps=1e-3).numpy()
    assert np.all(w > 0)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-9)
    # the weights follow their neighbours under a reordering
    wp = guidance_weights(torch.from_numpy(geo[:, perm]), torch.from_numpy(det[:, perm]), eps=1e-3).numpy()
    np.testing.assert_allclose(wp, w[:, perm], rtol=1e-9)
    # a neighbour closer in both spaces never weighs less
    for r in range(3):
        for a in range(5):
            for b in range(5):
                if geo[r, a] <= geo[r, b] and det[r, a] <= det[r, b]:
                    assert w[r, a] >= w[r, b] - 1e-12
