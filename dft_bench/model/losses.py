"""Training losses: L = L_det + L_sceneflow (eq. 7), with L_det = key-point segmentation (softmax focal loss)
+ box regression (smooth L1 on foreground key points) and the in-box RMSE scene-flow loss (eq. 8)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dft_bench.model.heads import MEAN_SIZES

FOCAL_GAMMA = 2.0


def segmentation_loss(logits: Tensor, labels: Tensor, gamma: float = FOCAL_GAMMA) -> Tensor:
    """Softmax focal loss ``-(1 - p_t)^gamma log p_t`` summed over key points with labels (M,) >= 0
    (label -1 is ignored), divided by max(1, number of foreground key points), as PV-RCNN normalises."""
    keep = labels >= 0
    if not bool(keep.any()):
        return logits.sum() * 0.0
    logp = F.log_softmax(logits[keep], dim=1).gather(1, labels[keep][:, None])[:, 0]
    loss = -((1.0 - logp.exp()) ** gamma) * logp
    return loss.sum() / (labels > 0).sum().clamp_min(1)


def box_targets(keypoints: Tensor, boxes: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Regression targets for key points (M, 3) inside boxes (M, 7): centre offset (M, 3), box size
    (M, 3) and yaw as (sin, cos) (M, 2)."""
    return (
        boxes[:, :3] - keypoints,
        boxes[:, 3:6],
        torch.stack([torch.sin(boxes[:, 6]), torch.cos(boxes[:, 6])], 1),
    )


def box_loss(keypoints: Tensor, codes: Tensor, labels: Tensor, boxes: Tensor) -> Tensor:
    """Smooth L1 (beta 1/9) of the box codes of foreground key points (labels (M,) > 0) against their
    boxes (M, 7): centre offset, log(size / class mean size) for the point's class, sin / cos yaw;
    mean over foreground points of the per-point sum."""
    fg = labels > 0
    if not bool(fg.any()):
        return codes.sum() * 0.0
    kp, c, b, cls = keypoints[fg], codes[fg], boxes[fg], labels[fg] - 1
    offset, size, yaw = box_targets(kp, b)
    res = c[:, 3:12].reshape(-1, 3, 3).gather(1, cls[:, None, None].expand(-1, 1, 3))[:, 0]
    target_res = torch.log(size.clamp_min(1e-3) / MEAN_SIZES.to(size)[cls])
    pred = torch.cat([c[:, :3], res, c[:, -2:]], dim=1)
    target = torch.cat([offset, target_res, yaw], dim=1)
    return F.smooth_l1_loss(pred, target, beta=1.0 / 9.0, reduction="none").sum(1).mean()


def flow_loss(pred: Tensor, target: Tensor, inbox: Tensor) -> Tensor:
    """The in-box RMSE of eq. 8: ``sqrt(sum_i M_i ||d_i - d^_i||^2 / N_inbox)`` over flows (M, 3) with the
    in-box mask (M,); 0 when no point is in a box."""
    n = inbox.sum()
    if int(n) == 0:
        return pred.sum() * 0.0
    sq = ((pred - target) ** 2).sum(dim=1)
    return torch.sqrt((sq * inbox).sum() / n + 1e-12)
