"""Losses on known cases: in-box RMSE flow loss (eq. 8), focal segmentation loss, box regression."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dft_bench.model.heads import MEAN_SIZES  # noqa: E402
from dft_bench.model.losses import box_loss, flow_loss, segmentation_loss  # noqa: E402


def test_flow_loss_is_the_inbox_rmse() -> None:
    pred = torch.tensor([[1.0, 0, 0], [0, 0, 0], [5, 5, 5], [0, 2, 0]])
    target = torch.tensor([[0.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    inbox = torch.tensor([1.0, 1.0, 0.0, 1.0])
    # squared errors of the in-box points: 1, 0, 4 over 3 points; the out-of-box 75 is ignored
    assert float(flow_loss(pred, target, inbox)) == pytest.approx(np.sqrt(5 / 3), rel=1e-6)
    assert float(flow_loss(pred, target, torch.zeros(4))) == 0.0


def test_flow_loss_gradient_only_reaches_inbox_points() -> None:
    pred = torch.tensor([[1.0, 0, 0], [3, 0, 0]], requires_grad=True)
    flow_loss(pred, torch.zeros(2, 3), torch.tensor([1.0, 0.0])).backward()
    assert pred.grad is not None
    assert torch.count_nonzero(pred.grad[1]) == 0
    np.testing.assert_allclose(pred.grad[0].numpy(), [1.0, 0, 0], atol=1e-6)  # d sqrt(x^2) / dx = 1


def test_segmentation_focal_loss_hand_case() -> None:
    logits = torch.tensor([[0.0, 0, 0, 0], [np.log(3.0), 0, 0, 0], [0.0, 0, 0, 0]])
    labels = torch.tensor([2, 0, -1])
    # point 0: p_t = 1/4; point 1: p_t = 3/6 = 1/2; point 2 ignored; one foreground point
    want = -(0.75**2) * np.log(0.25) - (0.5**2) * np.log(0.5)
    assert float(segmentation_loss(logits, labels)) == pytest.approx(want, rel=1e-6)
    assert float(segmentation_loss(logits, torch.full((3,), -1))) == 0.0


def test_box_loss_is_zero_for_exact_codes_and_grows_with_error() -> None:
    kp = torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    boxes = torch.tensor([[2.0, 0.5, 0.2, 3.9, 1.6, 1.56, 0.4], [0, 0, 0, 0, 0, 0, 0]])
    labels = torch.tensor([1, 0])  # a car point and a background point
    codes = torch.zeros(2, 14)
    codes[0, :3] = boxes[0, :3] - kp[0]
    codes[0, 3:6] = torch.log(boxes[0, 3:6] / MEAN_SIZES[0])
    codes[0, 12], codes[0, 13] = np.sin(0.4), np.cos(0.4)
    codes[1] = 100.0  # background codes are not regressed
    assert float(box_loss(kp, codes, labels, boxes)) == pytest.approx(0.0, abs=1e-6)
    codes[0, 0] += 2.0  # 2 m off in x: smooth L1 (beta 1/9) = 2 - 1/18
    assert float(box_loss(kp, codes, labels, boxes)) == pytest.approx(2.0 - 1.0 / 18.0, rel=1e-5)
    assert float(box_loss(kp, codes, torch.tensor([0, 0]), boxes)) == 0.0
