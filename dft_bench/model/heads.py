"""The two heads of the joint model: per-key-point detection (class scores and a voted box) and the
scene-flow head (cost layer with detection guidance, then the point-conv flow calculation layer)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from dft_bench.model.backbone import mlp
from dft_bench.model.config import CLASSES
from dft_bench.model.ops import knn
from dft_data.geometry import bev_iou, wrap_angle

MEAN_SIZES = torch.tensor([[3.9, 1.6, 1.56], [0.8, 0.6, 1.73], [1.76, 0.6, 1.73]])
"""Per-class mean box size (l, w, h) in m (KITTI statistics), the anchors of the size regression."""

NUM_SEG = len(CLASSES) + 1
BOX_CODE = 3 + 3 * len(CLASSES) + 2  # centre offset, log-size residual per class, sin / cos yaw


class DetectionHead(nn.Module):
    """Per key point: class logits (NUM_SEG,: background, Car, Pedestrian, Cyclist) and a box code
    (BOX_CODE,: offset from the key point to the box centre, log-size residual to the class mean size for
    each class, sin and cos of yaw)."""

    def __init__(self, in_channels: int, hidden: int = 64) -> None:
        super().__init__()
        self.cls = nn.Sequential(mlp([in_channels, hidden]), nn.Linear(hidden, NUM_SEG))
        self.box = nn.Sequential(mlp([in_channels, hidden]), nn.Linear(hidden, BOX_CODE))
        # focal-loss prior (RetinaNet): start at P(background) = 0.99 so the many background points do not
        # swamp the first steps
        with torch.no_grad():
            self.cls[-1].bias.zero_()
            self.cls[-1].bias[0] = float(np.log(0.99 / (0.01 / len(CLASSES))))

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """features (M, C) -> (logits (M, NUM_SEG), box codes (M, BOX_CODE))."""
        return self.cls(features), self.box(features)


def decode_boxes(keypoints: Tensor, codes: Tensor, cls: Tensor) -> Tensor:
    """Boxes (M, 7) lidar frame from key points (M, 3), box codes (M, BOX_CODE) and foreground class
    indices (M,) in 0..2 (which size residual to use)."""
    centre = keypoints + codes[:, :3]
    res = codes[:, 3 : 3 + 3 * len(CLASSES)].reshape(-1, len(CLASSES), 3)
    res = res.gather(1, cls[:, None, None].expand(-1, 1, 3))[:, 0]
    size = MEAN_SIZES.to(codes)[cls] * torch.exp(res.clamp(-3.0, 3.0))
    yaw = torch.atan2(codes[:, -2], codes[:, -1])
    return torch.cat([centre, size, yaw[:, None]], dim=1)


def point_detections(keypoints: Tensor, logits: Tensor, codes: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The per-point detection result: (boxes (M, 7), foreground score (M,) = 1 - P(background),
    foreground class (M,) in 0..2, the most likely of Car / Pedestrian / Cyclist)."""
    prob = torch.softmax(logits, dim=1)
    cls = prob[:, 1:].argmax(dim=1)
    return decode_boxes(keypoints, codes, cls), 1.0 - prob[:, 0], cls


def detection_vectors(boxes: Tensor, scores: Tensor) -> Tensor:
    """The detection result o_i (M, 8) of each point: ``[s_i * b_i, s_i]`` with the box b_i (7,) scaled by
    its foreground score s_i, so that background points (whose regressed boxes are untrained) gather near
    the origin of the detection space instead of scattering."""
    return torch.cat([scores[:, None] * boxes, scores[:, None]], dim=1)


def guidance_weights(geo_dist: Tensor, det_dist: Tensor, eps: float) -> Tensor:
    """Detection-guided aggregation weights (eq. 4-6) of each point's K neighbours.

    geo_dist (M, K) = ||p_i - p_j||, det_dist (M, K) = ||o_i - o_j||; with w_e = 1 / (geo + eps) and
    w_o = 1 / (det + eps), returns ``(w_e / sum_j w_e + w_o / sum_j w_o) / 2`` (M, K), rows summing to 1.
    """
    we = 1.0 / (geo_dist + eps)
    wo = 1.0 / (det_dist + eps)
    return 0.5 * (we / we.sum(dim=1, keepdim=True) + wo / wo.sum(dim=1, keepdim=True))


class CostLayer(nn.Module):
    """Cost volume of each point of frame t-1 over its K nearest points of frame t (eq. 1-2):
    ``c_i = sum_j w(i, j) h(f_i, f_j, p_i - p_j)``, h a shared MLP; w the detection-guided weight when
    ``guidance`` is on, else the learned ``w = MLP(p_i - p_j)`` of eq. 3."""

    def __init__(
        self, flow_channels: int, channels: Sequence[int], k: int, guidance: bool, eps: float
    ) -> None:
        super().__init__()
        self.k, self.guidance, self.eps = k, guidance, eps
        self.h = mlp([2 * flow_channels + 3, *channels])
        self.weight_net = None if guidance else mlp([3, 16, 1], last_act=False)
        self.out_channels = channels[-1]

    def weights(self, p1: Tensor, p2: Tensor, o1: Tensor, o2: Tensor, idx: Tensor) -> Tensor:
        """Weights (M1, K) of the neighbours ``idx`` (M1, K) of frame t (points p2, results o2) for the
        points p1 (M1, 3) with results o1 of frame t-1."""
        rel = p1[:, None, :] - p2[idx]
        if self.weight_net is not None:
            return self.weight_net(rel)[..., 0]
        geo = rel.norm(dim=-1)
        det = (o1.detach()[:, None, :] - o2.detach()[idx]).norm(dim=-1)
        return guidance_weights(geo, det, self.eps)

    def forward(self, p1: Tensor, f1: Tensor, p2: Tensor, f2: Tensor, o1: Tensor, o2: Tensor) -> Tensor:
        """p1 (M1, 3), f1 (M1, C), o1 (M1, 8) of frame t-1; p2 (M2, 3), f2 (M2, C), o2 (M2, 8) of frame t,
        both frames' lidar coordinates. Returns the cost volume (M1, out_channels)."""
        _, idx = knn(p1, p2, self.k)
        rel = p1[:, None, :] - p2[idx]
        h = self.h(torch.cat([f1[:, None, :].expand(-1, self.k, -1), f2[idx], rel], dim=-1))
        w = self.weights(p1, p2, o1, o2, idx)
        return (w[..., None] * h).sum(dim=1)


class PointConv(nn.Module):
    """PointConv-style local aggregation (efficient form): for each point, the K nearest points' features
    F (K, C) and weights W = WeightNet(p_j - p_i) (K, Cw) give ``vec(F^T W)`` (C * Cw,), then a Linear."""

    def __init__(self, in_channels: int, out_channels: int, n_weights: int) -> None:
        super().__init__()
        self.weight_net = mlp([3, 16, n_weights])
        self.linear = nn.Linear(in_channels * n_weights, out_channels)
        self.act = nn.ReLU()

    def forward(self, xyz: Tensor, features: Tensor, idx: Tensor) -> Tensor:
        """xyz (M, 3), features (M, C), neighbour indices (M, K) -> (M, out_channels)."""
        w = self.weight_net(xyz[idx] - xyz[:, None, :])
        agg = torch.einsum("mkc,mkw->mcw", features[idx], w).reshape(xyz.shape[0], -1)
        return self.act(self.linear(agg))


class FlowCalculation(nn.Module):
    """Scene flow of the key points of frame t-1 from ``[cost volume, flow feature]``: point-conv layers
    over the key points' K nearest neighbours in frame t-1, then an MLP to 3 values (m, frame t axes)."""

    def __init__(
        self,
        in_channels: int,
        k: int,
        n_weights: int,
        conv_channels: Sequence[int],
        mlp_channels: Sequence[int],
    ) -> None:
        super().__init__()
        self.k = k
        convs, c = [], in_channels
        for out in conv_channels:
            convs.append(PointConv(c, out, n_weights))
            c = out
        self.convs = nn.ModuleList(convs)
        self.head = nn.Sequential(
            mlp([c, *mlp_channels]), nn.Linear(mlp_channels[-1] if mlp_channels else c, 3)
        )

    def forward(self, xyz: Tensor, features: Tensor) -> Tensor:
        """xyz (M, 3), features (M, C) -> flow (M, 3)."""
        _, idx = knn(xyz, xyz, min(self.k, xyz.shape[0]))
        x = features
        for conv in self.convs:
            x = conv(xyz, x, idx)
        return self.head(x)


def vote_and_nms(
    boxes: NDArray[np.floating],
    scores: NDArray[np.floating],
    classes: NDArray[np.integer],
    score_threshold: float,
    nms_iou: float,
    min_votes: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
    """Object boxes from per-point boxes by voting and rotated NMS (BEV IoU).

    boxes (M, 7), scores (M,) foreground scores, classes (M,) in 0..2. Points scoring at least
    ``score_threshold`` vote; taking the best remaining box in turn, every remaining box of BEV IoU above
    ``nms_iou`` with it joins its cluster and is removed; a cluster of at least ``min_votes`` points gives
    one box: the score-weighted mean centre and size, the circular mean yaw (sin, cos weighted), the most
    voted class and the cluster's mean score. Returns (boxes (D, 7), scores (D,), class names).
    """
    b = np.asarray(boxes, dtype=np.float64)
    s = np.asarray(scores, dtype=np.float64)
    c = np.asarray(classes, dtype=np.int64)
    keep = s >= score_threshold
    b, s, c = b[keep], s[keep], c[keep]
    order = np.argsort(-s, kind="stable")
    b, s, c = b[order], s[order], c[order]
    if b.shape[0] == 0:
        return np.zeros((0, 7)), np.zeros(0), []
    iou = bev_iou(b, b)
    alive = np.ones(b.shape[0], dtype=bool)
    out_boxes, out_scores, out_classes = [], [], []
    for i in range(b.shape[0]):
        if not alive[i]:
            continue
        members = alive & (iou[i] > nms_iou)
        members[i] = True
        alive &= ~members
        if members.sum() < min_votes:
            continue
        w = s[members] / s[members].sum()
        mb = b[members]
        box = np.empty(7)
        box[:6] = (w[:, None] * mb[:, :6]).sum(0)
        box[6] = float(wrap_angle(np.arctan2((w * np.sin(mb[:, 6])).sum(), (w * np.cos(mb[:, 6])).sum())))
        out_boxes.append(box)
        out_scores.append(float(s[members].mean()))
        out_classes.append(CLASSES[int(np.bincount(c[members], minlength=len(CLASSES)).argmax())])
    if not out_boxes:
        return np.zeros((0, 7)), np.zeros(0), []
    return np.stack(out_boxes), np.asarray(out_scores), out_classes
