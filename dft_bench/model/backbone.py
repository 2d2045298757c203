"""Point-feature backbones behind one interface: ``backbone(points (N, 4), keypoints (M, 3)) -> (M, C)``.

The paper uses PV-RCNN's voxel set abstraction; here a light PointNet++-style set abstraction that
trains on a CPU, and (:mod:`dft_bench.model.bev`) a pillar BEV backbone whose map the key points gather.
Any module with the :class:`PointBackbone` signature and an ``out_channels`` attribute can replace them
through :func:`dft_bench.model.network.build_backbone`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch
from torch import Tensor, nn

from dft_bench.model.config import BackboneConfig
from dft_bench.model.ops import knn


class PointBackbone(Protocol):
    """Features of key points from a frame's points (all in that frame's lidar coordinates)."""

    out_channels: int

    def __call__(self, points: Tensor, keypoints: Tensor) -> Tensor:
        """points (N, 4) x y z reflectance, keypoints (M, 3) -> features (M, out_channels)."""
        ...


def mlp(channels: Sequence[int], last_act: bool = True) -> nn.Sequential:
    """Shared MLP of Linear + ReLU over the last axis, e.g. ``mlp([4, 32, 64])``."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        layers.append(nn.Linear(channels[i], channels[i + 1]))
        if last_act or i < len(channels) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One set-abstraction stage: group the k nearest ``source`` points around every centre, embed
    ``[source - centre, source features]`` with a shared MLP and max-pool over the group."""

    def __init__(self, in_channels: int, channels: Sequence[int], k: int) -> None:
        super().__init__()
        self.k = k
        self.mlp = mlp([in_channels + 3, *channels])
        self.out_channels = channels[-1]

    def forward(self, centres: Tensor, source: Tensor, source_features: Tensor) -> Tensor:
        """centres (M, 3), source (N, 3), source_features (N, C) -> (M, out_channels)."""
        _, idx = knn(centres, source, min(self.k, source.shape[0]))
        rel = source[idx] - centres[:, None, :]
        grouped = torch.cat([rel, source_features[idx]], dim=-1)
        return self.mlp(grouped).max(dim=1).values


class SetAbstractionBackbone(nn.Module):
    """Two stages: raw points (xyz offsets + reflectance) around each key point, then key points around
    each key point; the output is ``[stage 1, stage 2, key point height z]``."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        self.sa1 = SetAbstraction(1, cfg.sa1_channels, cfg.sa1_k)
        self.sa2 = SetAbstraction(self.sa1.out_channels, cfg.sa2_channels, cfg.sa2_k)
        self.out_channels = self.sa1.out_channels + self.sa2.out_channels + 1

    def forward(self, points: Tensor, keypoints: Tensor) -> Tensor:
        f1 = self.sa1(keypoints, points[:, :3], points[:, 3:4])
        f2 = self.sa2(keypoints, keypoints, f1)
        return torch.cat([f1, f2, keypoints[:, 2:3]], dim=-1)
