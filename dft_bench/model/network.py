"""The joint network: FPS key points, backbone, the two parallel feature MLPs, the detection head and the
detection-guided scene-flow head."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dft_bench.model.backbone import SetAbstractionBackbone, mlp
from dft_bench.model.bev import CenterHead, PillarVSABackbone
from dft_bench.model.config import ModelConfig
from dft_bench.model.heads import (
    CostLayer,
    DetectionHead,
    FlowCalculation,
    detection_vectors,
    point_detections,
)
from dft_bench.model.ops import above_ground, farthest_point_sample, interpolate


@dataclass(frozen=True)
class FrameEncoding:
    """One frame through the backbone and the detection head (M key points, lidar frame of that scan).

    keypoint_index (M,) into the input points; keypoints (M, 3); flow_features (M, Cf); logits (M, 4);
    box_codes (M, BOX_CODE); boxes (M, 7) per-point boxes; scores (M,) foreground; classes (M,) 0..2;
    detections (M, 8) the detection result vectors o_i; with the ``pillar_vsa`` backbone, the centre
    head's heatmap logits (3, H, W) and box codes (REG_CODE, H, W) (None otherwise).
    """

    keypoint_index: Tensor
    keypoints: Tensor
    flow_features: Tensor
    logits: Tensor
    box_codes: Tensor
    boxes: Tensor
    scores: Tensor
    classes: Tensor
    detections: Tensor
    heatmap: Tensor | None = None
    center_codes: Tensor | None = None


def build_backbone(cfg: ModelConfig) -> nn.Module:
    """The backbone named by ``cfg.backbone.name``."""
    if cfg.backbone.name == "set_abstraction":
        return SetAbstractionBackbone(cfg.backbone)
    if cfg.backbone.name == "pillar_vsa":
        return PillarVSABackbone(cfg.backbone, cfg.point_range)
    raise ValueError(f"unknown backbone {cfg.backbone.name!r}")


class DetFlowNet(nn.Module):
    """Detection and scene flow in one network (the paper's framework): a set-abstraction or pillar-BEV
    backbone; with the latter, a centre head on the BEV map gives the detections (PV-RCNN's first stage)
    while the key points keep their own detection head, whose results o_i guide the cost layer."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = build_backbone(cfg)
        c = self.backbone.out_channels
        self.center_head = (
            CenterHead(self.backbone.bev_channels, cfg.center_hidden)
            if isinstance(self.backbone, PillarVSABackbone)
            else None
        )
        self.det_mlp = mlp([c, cfg.det_channels])
        self.flow_mlp = mlp([c, cfg.flow_channels])
        self.det_head = DetectionHead(cfg.det_channels)
        self.cost = CostLayer(
            cfg.flow_channels, cfg.cost_channels, cfg.cost_k, cfg.guidance, cfg.guidance_eps
        )
        self.flow_calc = FlowCalculation(
            self.cost.out_channels + cfg.flow_channels,
            cfg.flow_k,
            cfg.flow_conv_weights,
            cfg.flow_conv_channels,
            cfg.flow_mlp_channels,
        )

    def encode(self, points: Tensor, bev_points: Tensor | None = None) -> FrameEncoding:
        """points (N, 4) x y z reflectance of one frame -> its :class:`FrameEncoding`; with the pillar
        backbone, ``bev_points`` (B, 4) of the same frame are what its pillar encoder reads (default
        ``points``)."""
        idx = self.keypoint_index(points[:, :3])
        kp = points[idx, :3]
        heatmap = center_codes = None
        if self.center_head is not None:
            bev = self.backbone.bev_map(points if bev_points is None else bev_points)
            features = self.backbone.gather(points, kp, bev)
            heatmap, center_codes = self.center_head(bev)
        else:
            features = self.backbone(points, kp)
        det_f, flow_f = self.det_mlp(features), self.flow_mlp(features)
        logits, codes = self.det_head(det_f)
        boxes, scores, classes = point_detections(kp, logits, codes)
        return FrameEncoding(
            idx,
            kp,
            flow_f,
            logits,
            codes,
            boxes,
            scores,
            classes,
            detection_vectors(boxes, scores),
            heatmap,
            center_codes,
        )

    def keypoint_index(self, xyz: Tensor) -> Tensor:
        """Indices (M,) into ``xyz`` (N, 3) of the key points: FPS, above the ground when configured."""
        m, c = self.cfg.num_keypoints, self.cfg
        if c.keypoint_ground_height > 0:
            high = above_ground(xyz, c.keypoint_ground_cell, c.keypoint_ground_height)
            candidates = torch.nonzero(high)[:, 0]
            if candidates.shape[0] >= m:
                return candidates[farthest_point_sample(xyz[candidates], m)]
        return farthest_point_sample(xyz, m)

    def keypoint_flow(self, e1: FrameEncoding, e2: FrameEncoding) -> Tensor:
        """Flow (M1, 3) of frame t-1's key points into frame t's lidar coordinates."""
        cost = self.cost(
            e1.keypoints, e1.flow_features, e2.keypoints, e2.flow_features, e1.detections, e2.detections
        )
        return self.flow_calc(e1.keypoints, torch.cat([cost, e1.flow_features], dim=1))

    def forward(
        self,
        points1: Tensor,
        points2: Tensor,
        bev_points1: Tensor | None = None,
        bev_points2: Tensor | None = None,
    ) -> tuple[FrameEncoding, FrameEncoding, Tensor]:
        """Both frames' encodings (:meth:`encode`) and the key-point flow of frame t-1."""
        e1, e2 = self.encode(points1, bev_points1), self.encode(points2, bev_points2)
        return e1, e2, self.keypoint_flow(e1, e2)

    def dense_flow(self, points1: Tensor, e1: FrameEncoding, keypoint_flow: Tensor) -> Tensor:
        """Flow (N1, 3) of every point of ``points1`` by inverse-distance interpolation of the key points'."""
        return interpolate(points1[:, :3], e1.keypoints, keypoint_flow, self.cfg.interp_k)


def build_network(cfg: ModelConfig, seed: int = 0) -> DetFlowNet:
    """A freshly initialised network, seeded by ``seed`` without touching torch's global RNG state."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return DetFlowNet(cfg)
