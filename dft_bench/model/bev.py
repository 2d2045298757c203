"""Pillar bird's-eye-view backbone and a centre-based detection head on its map.

PV-RCNN's first stage in CPU size: points are scattered into pillars (PointPillars' encoder), a small 2D
CNN turns the pillar grid into a BEV feature map, key points gather that map by bilinear interpolation
together with their own raw-point set abstraction (the BEV and raw-point parts of PV-RCNN's voxel set
abstraction), and a CenterPoint head on the map gives the object boxes (a class heatmap of box centres
and, at each centre, the box's offset, height, size and yaw).

Maps are (C, H, W) with rows along lidar y and columns along lidar x: cell (row i, column j) of a map of
stride s covers ``x in [x0 + j * c, x0 + (j + 1) * c)``, ``y in [y0 + i * c, y0 + (i + 1) * c)`` with
``c = pillar_size * s`` and (x0, y0) the corner of the model's point range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from dft_bench.model.backbone import SetAbstraction, mlp
from dft_bench.model.config import CLASSES, BackboneConfig
from dft_data.geometry import bev_iou

OUT_STRIDE = 2
"""Stride of the backbone's output map (and of the heatmap) over the pillar grid."""

REG_CODE = 8
"""Box code at a centre cell: sub-cell offset dx, dy; centre z; log(size / class mean size) l, w, h;
sin, cos yaw."""


@dataclass(frozen=True)
class BevGrid:
    """The pillar grid over the model's point range: corner (x0, y0) m, pillar ``size`` m, ``nx`` columns
    (along x) and ``ny`` rows (along y)."""

    x0: float
    y0: float
    size: float
    nx: int
    ny: int

    @staticmethod
    def from_range(point_range: tuple[float, ...], size: float) -> BevGrid:
        """The grid of whole pillars covering (x0, y0, z0, x1, y1, z1); both cell counts are rounded up to
        a multiple of 4 so that the two stride-2 stages divide them exactly."""
        nx = int(np.ceil((point_range[3] - point_range[0]) / size / 4.0)) * 4
        ny = int(np.ceil((point_range[4] - point_range[1]) / size / 4.0)) * 4
        return BevGrid(float(point_range[0]), float(point_range[1]), float(size), nx, ny)

    @property
    def out_cell(self) -> float:
        """Side (m) of a cell of the output map."""
        return self.size * OUT_STRIDE

    @property
    def out_shape(self) -> tuple[int, int]:
        """(rows, columns) of the output map."""
        return self.ny // OUT_STRIDE, self.nx // OUT_STRIDE


class PillarEncoder(nn.Module):
    """Points (N, 4) -> pillar map (C, ny, nx): each point is described by its offset from its pillar's
    centre (x, y), its z and reflectance and its offset from the mean of its pillar's points (x, y, z),
    embedded by a shared MLP and max-pooled per pillar; empty pillars are 0."""

    def __init__(self, grid: BevGrid, channels: int) -> None:
        super().__init__()
        self.grid = grid
        self.mlp = mlp([7, channels, channels])
        self.out_channels = channels

    def forward(self, points: Tensor) -> Tensor:
        g = self.grid
        col = ((points[:, 0] - g.x0) / g.size).floor().long().clamp(0, g.nx - 1)
        row = ((points[:, 1] - g.y0) / g.size).floor().long().clamp(0, g.ny - 1)
        cell = row * g.nx + col
        count = torch.zeros(g.nx * g.ny, device=points.device, dtype=points.dtype)
        count.index_add_(0, cell, torch.ones_like(points[:, 0]))
        total = torch.zeros((g.nx * g.ny, 3), device=points.device, dtype=points.dtype)
        total.index_add_(0, cell, points[:, :3])
        mean = total[cell] / count[cell, None]
        centre_x = g.x0 + (col.to(points.dtype) + 0.5) * g.size
        centre_y = g.y0 + (row.to(points.dtype) + 0.5) * g.size
        feats = torch.stack(
            [points[:, 0] - centre_x, points[:, 1] - centre_y, points[:, 2], points[:, 3]], dim=1
        )
        feats = self.mlp(torch.cat([feats, points[:, :3] - mean], dim=1))
        pooled = torch.zeros((g.nx * g.ny, feats.shape[1]), device=points.device, dtype=feats.dtype)
        pooled = pooled.scatter_reduce(0, cell[:, None].expand_as(feats), feats, reduce="amax")
        return pooled.t().reshape(feats.shape[1], g.ny, g.nx)


def conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 convolution, batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU()
    )


class BevNet(nn.Module):
    """The 2D CNN: a stage at the pillar resolution, one at stride 2 and one at stride 4 (each starting
    with a strided convolution), the stride-4 stage upsampled to stride 2 and concatenated with the
    stride-2 stage. (C_in, ny, nx) -> (out_channels, ny / 2, nx / 2)."""

    def __init__(self, c_in: int, channels: tuple[int, ...]) -> None:
        super().__init__()
        c0, c1, c2 = channels
        self.stage0 = conv_bn(c_in, c0)
        self.stage1 = nn.Sequential(conv_bn(c0, c1, 2), conv_bn(c1, c1), conv_bn(c1, c1))
        self.stage2 = nn.Sequential(conv_bn(c1, c2, 2), conv_bn(c2, c2), conv_bn(c2, c2))
        self.up2 = nn.Sequential(
            nn.ConvTranspose2d(c2, c1, 2, stride=2, bias=False), nn.BatchNorm2d(c1), nn.ReLU()
        )
        self.out_channels = 2 * c1

    def forward(self, x: Tensor) -> Tensor:
        s1 = self.stage1(self.stage0(x[None]))
        return torch.cat([s1, self.up2(self.stage2(s1))], dim=1)[0]


class PillarVSABackbone(nn.Module):
    """Key-point features from the BEV map and the raw points: ``[raw-point set abstraction around the key
    point, the BEV map interpolated at the key point's (x, y), key point height z]``.

    ``bev_map(points)`` is exposed so that the centre head can read the same map;
    ``forward(points, keypoints)`` is the :class:`~dft_bench.model.backbone.PointBackbone` signature.
    """

    def __init__(self, cfg: BackboneConfig, point_range: tuple[float, ...]) -> None:
        super().__init__()
        self.grid = BevGrid.from_range(point_range, cfg.pillar_size)
        self.pillars = PillarEncoder(self.grid, cfg.pillar_channels)
        self.net = BevNet(cfg.pillar_channels, cfg.bev_channels)
        self.sa1 = SetAbstraction(1, cfg.sa1_channels, cfg.sa1_k)
        self.bev_channels = self.net.out_channels
        self.out_channels = self.sa1.out_channels + self.bev_channels + 1

    def bev_map(self, points: Tensor) -> Tensor:
        """points (N, 4) inside the point range -> BEV features (bev_channels, H, W) at OUT_STRIDE."""
        return self.net(self.pillars(points))

    def gather(self, points: Tensor, keypoints: Tensor, bev: Tensor) -> Tensor:
        """Features (M, out_channels) of keypoints (M, 3) from the points (N, 4) and their map ``bev``."""
        g = self.grid
        u = 2.0 * (keypoints[:, 0] - g.x0) / (g.nx * g.size) - 1.0
        v = 2.0 * (keypoints[:, 1] - g.y0) / (g.ny * g.size) - 1.0
        where = torch.stack([u, v], dim=1)[None, :, None, :]
        sampled = F.grid_sample(bev[None], where, mode="bilinear", align_corners=False)[0, :, :, 0].t()
        f1 = self.sa1(keypoints, points[:, :3], points[:, 3:4])
        return torch.cat([f1, sampled, keypoints[:, 2:3]], dim=-1)

    def forward(self, points: Tensor, keypoints: Tensor) -> Tensor:
        return self.gather(points, keypoints, self.bev_map(points))


class CenterHead(nn.Module):
    """CenterPoint's head on the BEV map: a shared 3x3 convolution, then a class heatmap of box centres
    (logits (len(CLASSES), H, W)) and the box code (REG_CODE, H, W) read at the centres."""

    def __init__(self, in_channels: int, hidden: int) -> None:
        super().__init__()
        self.shared = conv_bn(in_channels, hidden)
        self.heatmap = nn.Sequential(conv_bn(hidden, hidden), nn.Conv2d(hidden, len(CLASSES), 1))
        self.reg = nn.Sequential(conv_bn(hidden, hidden), nn.Conv2d(hidden, REG_CODE, 1))
        with torch.no_grad():  # CenterPoint's prior: every cell starts at P(centre) = 0.1
            self.heatmap[-1].bias.fill_(-2.19)

    def forward(self, bev: Tensor) -> tuple[Tensor, Tensor]:
        x = self.shared(bev[None])
        return self.heatmap(x)[0], self.reg(x)[0]


def gaussian_radius(
    length: NDArray[np.floating], width: NDArray[np.floating], min_overlap: float = 0.1
) -> NDArray[np.float64]:
    """CornerNet's radius (cells) around a box centre within which a shifted box of size length x width
    (cells) still overlaps the true one by ``min_overlap`` IoU: the smallest of its three cases."""
    h, w, o = np.asarray(length, np.float64), np.asarray(width, np.float64), min_overlap
    b1, c1 = h + w, w * h * (1 - o) / (1 + o)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2, c2 = 2 * (h + w), (1 - o) * w * h
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3, b3, c3 = 4 * o, -2 * o * (h + w), (o - 1) * w * h
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return np.minimum(np.minimum(r1, r2), r3)


@dataclass(frozen=True)
class CenterTargets:
    """Training targets of one frame on the output map (H, W).

    heatmap (len(CLASSES), H, W) in [0, 1], 1 exactly at the objects' centre cells; cell (K,) flat index
    ``row * W + column`` of each object's centre cell; cls (K,) class index 0..2; code (K, REG_CODE) the box
    code there.
    """

    heatmap: Tensor
    cell: Tensor
    cls: Tensor
    code: Tensor


def center_targets(
    boxes: NDArray[np.floating],
    cls: NDArray[np.integer],
    grid: BevGrid,
    min_radius: int,
    mean_sizes: NDArray[np.floating],
) -> CenterTargets:
    """Targets of boxes (B, 7) lidar frame with class indices (B,) 0..2: each box whose centre falls in the
    grid draws a Gaussian of CenterPoint's radius (at least ``min_radius`` cells, sigma = (2r + 1) / 6)
    around its centre cell into its class's heatmap (the maximum where objects overlap). mean_sizes
    (len(CLASSES), 3) are the anchors of the log-size code."""
    rows, cols = grid.out_shape
    c = grid.out_cell
    heat = np.zeros((len(CLASSES), rows, cols), dtype=np.float32)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    k = np.asarray(cls, dtype=np.int64).reshape(-1)
    fx, fy = (b[:, 0] - grid.x0) / c, (b[:, 1] - grid.y0) / c
    keep = (fx >= 0) & (fx < cols) & (fy >= 0) & (fy < rows)
    b, k, fx, fy = b[keep], k[keep], fx[keep], fy[keep]
    col, row = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    radius = np.maximum(min_radius, gaussian_radius(b[:, 3] / c, b[:, 4] / c).astype(np.int64))
    for i in range(b.shape[0]):
        r = int(radius[i])
        sigma = (2 * r + 1) / 6.0
        d = np.arange(-r, r + 1)
        g = np.exp(-(d[:, None] ** 2 + d[None, :] ** 2) / (2 * sigma**2)).astype(np.float32)
        r0, r1 = max(0, row[i] - r), min(rows, row[i] + r + 1)
        c0, c1 = max(0, col[i] - r), min(cols, col[i] + r + 1)
        patch = g[r0 - row[i] + r : r1 - row[i] + r, c0 - col[i] + r : c1 - col[i] + r]
        np.maximum(heat[k[i], r0:r1, c0:c1], patch, out=heat[k[i], r0:r1, c0:c1])
    code = np.concatenate(
        [
            np.stack([fx - col, fy - row, b[:, 2]], axis=1),
            np.log(np.maximum(b[:, 3:6], 1e-3) / np.asarray(mean_sizes, np.float64)[k]),
            np.stack([np.sin(b[:, 6]), np.cos(b[:, 6])], axis=1),
        ],
        axis=1,
    )
    return CenterTargets(
        torch.from_numpy(heat),
        torch.from_numpy(row * cols + col),
        torch.from_numpy(k),
        torch.from_numpy(code.astype(np.float32)),
    )


def center_loss(heatmap: Tensor, reg: Tensor, t: CenterTargets) -> tuple[Tensor, Tensor]:
    """(heatmap loss, box-code loss) of one frame: CornerNet's penalty-reduced focal loss over every cell
    (alpha 2, beta 4), divided by max(1, objects); the L1 loss of the box code at the centre cells, summed
    over the code and averaged over the objects (0 without objects)."""
    target = t.heatmap.to(heatmap)
    p = torch.sigmoid(heatmap).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0
    pos_loss = -(torch.log(p) * (1 - p) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - p) * p**2 * (1 - target) ** 4)[~pos].sum()
    n = max(1, int(t.cell.shape[0]))
    hm = (pos_loss + neg_loss) / n
    if t.cell.shape[0] == 0:
        return hm, reg.sum() * 0.0
    pred = reg.reshape(REG_CODE, -1)[:, t.cell.to(reg.device)].t()
    return hm, F.l1_loss(pred, t.code.to(reg), reduction="none").sum(1).mean()


def decode_centers(
    heatmap: Tensor, reg: Tensor, grid: BevGrid, mean_sizes: Tensor, max_objects: int, score_threshold: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Boxes from the head's outputs: local maxima of the sigmoid heatmap (3x3), the ``max_objects`` best
    over all classes, those scoring at least ``score_threshold``, each decoded from the box code at its
    cell. Returns boxes (D, 7) lidar frame, scores (D,) and class indices (D,), best first."""
    prob = torch.sigmoid(heatmap)
    peaks = prob * (F.max_pool2d(prob[None], 3, stride=1, padding=1)[0] == prob)
    scores, flat = peaks.reshape(-1).topk(min(max_objects, peaks.numel()))
    keep = scores >= score_threshold
    scores, flat = scores[keep], flat[keep]
    rows, cols = grid.out_shape
    cls = flat // (rows * cols)
    cell = flat % (rows * cols)
    row, col = cell // cols, cell % cols
    code = reg.reshape(REG_CODE, -1)[:, cell].t()
    c = grid.out_cell
    x = grid.x0 + (col.to(code) + code[:, 0]) * c
    y = grid.y0 + (row.to(code) + code[:, 1]) * c
    size = mean_sizes.to(code)[cls] * torch.exp(code[:, 3:6].clamp(-3.0, 3.0))
    yaw = torch.atan2(code[:, 6], code[:, 7])
    boxes = torch.cat([x[:, None], y[:, None], code[:, 2:3], size, yaw[:, None]], dim=1)
    return (
        boxes.detach().cpu().double().numpy(),
        scores.detach().cpu().double().numpy(),
        cls.detach().cpu().numpy().astype(np.int64),
    )


def rotated_nms(
    boxes: NDArray[np.floating], scores: NDArray[np.floating], cls: NDArray[np.integer], iou: float
) -> NDArray[np.int64]:
    """Indices of the boxes (D, 7) kept by greedy non-maximum suppression within each class: in
    descending score, a box is dropped when its BEV IoU with a kept box of its class exceeds ``iou``."""
    order = np.argsort(-np.asarray(scores), kind="stable")
    b, k = np.asarray(boxes)[order], np.asarray(cls)[order]
    if b.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    overlap = (bev_iou(b, b) > iou) & (k[:, None] == k[None, :])
    alive = np.ones(b.shape[0], dtype=bool)
    kept = []
    for i in range(b.shape[0]):
        if alive[i]:
            kept.append(i)
            alive &= ~overlap[i]
    return order[np.asarray(kept, dtype=np.int64)]
