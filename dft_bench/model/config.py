"""Typed, frozen configuration of the joint detection + scene-flow model and its training, read from JSON.

Plain dataclasses with no torch import, so configs can be read and checked anywhere.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from dft_data.errors import DftInputError

BACKBONES: tuple[str, ...] = ("set_abstraction", "pillar_vsa")
"""The backbones a config can name."""

CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
"""Foreground classes; segmentation label 0 is background, label k is ``CLASSES[k - 1]``."""


@dataclass(frozen=True)
class BackboneConfig:
    """The key-point backbone.

    name: ``set_abstraction`` (two grouping stages around the key points, :mod:`dft_bench.model.backbone`)
    or ``pillar_vsa`` (a pillar BEV CNN whose map the key points gather, beside the first grouping stage,
    with a centre-based detection head on the map, :mod:`dft_bench.model.bev`); sa1_k: raw points grouped
    per key point; sa2_k: key points grouped per key point (set_abstraction only); channels of the shared
    MLPs; pillar_size (m): side of a BEV pillar; pillar_channels: the pillar encoder's width;
    bev_channels: widths of the CNN's three stages (strides 1, 2 and 4 of the pillar grid).
    """

    name: str = "set_abstraction"
    sa1_k: int = 16
    sa1_channels: tuple[int, ...] = (32, 64)
    sa2_k: int = 16
    sa2_channels: tuple[int, ...] = (64, 128)
    pillar_size: float = 0.4
    pillar_channels: int = 32
    bev_channels: tuple[int, ...] = (32, 64, 128)


@dataclass(frozen=True)
class ModelConfig:
    """The network.

    num_keypoints: key points per frame by farthest point sampling; input_points: points kept (uniform
    stride over the scan order) inside point_range (x0, y0, z0, x1, y1, z1, lidar frame, m) before FPS;
    det_channels / flow_channels: widths of the two parallel feature MLPs; cost_k: the K nearest points
    of frame t per point of frame t-1 in the cost layer; guidance: detection-guided weights (eq. 4-6)
    or, off, the learned weight w = MLP(p_i - p_j) of eq. 3; guidance_eps (m): added to both distances
    before the reciprocal; flow_k: neighbours of the point-conv flow calculation layer; center_*: the
    centre head of the ``pillar_vsa`` backbone (hidden width, smallest heatmap radius in output cells, most
    objects a frame, score threshold and rotated-NMS IoU of its boxes), whose boxes are then the model's
    detections (else the key points' voted boxes: score_threshold, nms_iou, min_votes);
    keypoint_ground_height (m): when > 0, key points are sampled only among the points more than this
    above the lowest point of their BEV cell (``keypoint_ground_cell`` m square), so that the ground
    does not take most of them (all points when fewer remain than key points); 0: FPS over all points.
    fov_deg: when > 0, only the points within ``fov_deg / 2`` of azimuth of the lidar's x axis are read
    (OpenPCDet's KITTI ``FOV_POINTS_ONLY``, calibration-free): KITTI labels only what the front camera
    sees, so the objects beside the car are unlabelled, and training pairs are cropped to the same wedge
    before augmentation rotates it; 0: the whole ``point_range``.
    bev_points: with the ``pillar_vsa`` backbone, the points its pillar encoder reads: 0, the input points;
    else up to this many points of the range and view (thinned by the same stride rule), so that the BEV
    map sees the scan at full density (PV-RCNN's voxel CNN reads every point) while the key points and
    the set abstraction keep ``input_points``.
    yaw_fit_deg: when > 0, each car detection's yaw is refit to the scan's points in its box, within
    +-``yaw_fit_deg`` of the network's (:mod:`dft_bench.model.yaw_fit`: the closeness criterion of
    search-based L-shape fitting), when the box holds at least ``yaw_fit_min_points`` points above its
    bottom; 0: the network's yaw as it is. Inference only: training never sees it.
    """

    num_keypoints: int = 2048
    input_points: int = 16384
    keypoint_ground_height: float = 0.0
    keypoint_ground_cell: float = 2.0
    fov_deg: float = 0.0
    bev_points: int = 0
    yaw_fit_deg: float = 0.0
    yaw_fit_min_points: int = 10
    point_range: tuple[float, ...] = (0.0, -40.0, -3.0, 70.4, 40.0, 1.0)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    det_channels: int = 64
    flow_channels: int = 64
    cost_k: int = 8
    cost_channels: tuple[int, ...] = (64, 64)
    guidance: bool = True
    guidance_eps: float = 1e-3
    flow_k: int = 16
    flow_conv_weights: int = 8
    flow_conv_channels: tuple[int, ...] = (64, 64)
    flow_mlp_channels: tuple[int, ...] = (64,)
    interp_k: int = 3
    score_threshold: float = 0.5
    nms_iou: float = 0.1
    min_votes: int = 3
    center_hidden: int = 64
    center_min_radius: int = 2
    center_max_objects: int = 64
    center_score_threshold: float = 0.1
    center_nms_iou: float = 0.1


@dataclass(frozen=True)
class TrainConfig:
    """Training: pairs of ``root`` (a KITTI tracking root) for the sequences ``seqs`` (or ``split``).

    augment: paired-frame augmentation (dft_data.augment) with the GT database ``gtdb`` and the JSON
    ``augment_config`` (both paths, relative to the config file's folder when not absolute);
    steps: optimiser steps of ``batch_pairs`` pairs each; Adam with a one-cycle cosine schedule peaking
    at ``lr``; seg_weight / box_weight / flow_weight: loss weights; checkpoint_every: steps between
    checkpoints; device: "auto" (CUDA when there), "cpu" or "cuda"; threads: torch CPU threads (0 = torch's
    default).
    """

    root: str = ""
    split: str = "paper"
    seqs: tuple[str, ...] = ()
    val_seqs: tuple[str, ...] = ()
    augment: bool = True
    gtdb: str = ""
    augment_config: str = ""
    steps: int = 1000
    batch_pairs: int = 1
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seg_weight: float = 1.0
    box_weight: float = 1.0
    flow_weight: float = 1.0
    center_weight: float = 1.0
    center_box_weight: float = 0.25
    checkpoint_every: int = 100
    seed: int = 0
    device: str = "auto"
    threads: int = 0


@dataclass(frozen=True)
class Config:
    """A whole run: the model and how it is trained."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return _to_jsonable(dataclasses.asdict(self))


T = TypeVar("T")


def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_jsonable(v) for v in obj]
    return obj


def _convert(tp: Any, value: Any, where: str, path: Path) -> Any:
    """Check and convert a JSON value to the annotated type ``tp``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise DftInputError(path, f"{where}: expected an object, got {type(value).__name__}")
        return _from_dict(tp, value, where, path)
    if origin is tuple:
        if not isinstance(value, list):
            raise DftInputError(path, f"{where}: expected a list, got {type(value).__name__}")
        (item,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        return tuple(_convert(item, v, f"{where}[{i}]", path) for i, v in enumerate(value))
    if origin is types.UnionType:
        raise TypeError(f"unsupported config type {tp}")
    if tp is bool:
        if not isinstance(value, bool):
            raise DftInputError(path, f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DftInputError(path, f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DftInputError(path, f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise DftInputError(path, f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp}")


def _from_dict(cls: type[T], data: dict[str, Any], where: str, path: Path) -> T:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise DftInputError(
            path, f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}"
        )
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}" if where else k, path) for k, v in data.items()}
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any], path: str | Path = "<config>") -> Config:
    """A :class:`Config` from a parsed JSON object; missing keys take their defaults."""
    p = Path(path)
    if not isinstance(data, dict):
        raise DftInputError(p, "a config must be a JSON object")
    cfg = _from_dict(Config, data, "", p)
    validate(cfg, p)
    return cfg


def read_config(path: str | Path) -> Config:
    """Read a config JSON file; bad JSON, unknown keys or wrong types raise :class:`DftInputError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise DftInputError(p, f"cannot read config: {e.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise DftInputError(p, f"invalid JSON: {e.msg}", line=e.lineno) from None
    return config_from_dict(data, p)


def validate(cfg: Config, path: Path) -> None:
    """Range checks that the types alone cannot express."""
    m, t = cfg.model, cfg.train
    checks = [
        (m.num_keypoints >= max(m.cost_k, m.flow_k, m.backbone.sa2_k), "model.num_keypoints too small for k"),
        (m.input_points >= m.num_keypoints, "model.input_points must be >= model.num_keypoints"),
        (
            len(m.point_range) == 6 and all(m.point_range[i] < m.point_range[i + 3] for i in range(3)),
            "model.point_range must be (x0, y0, z0, x1, y1, z1) with x0 < x1, y0 < y1, z0 < z1",
        ),
        (m.cost_k >= 1 and m.flow_k >= 1 and m.interp_k >= 1, "model k values must be >= 1"),
        (m.guidance_eps > 0, "model.guidance_eps must be > 0"),
        (m.keypoint_ground_height >= 0, "model.keypoint_ground_height must be >= 0"),
        (m.keypoint_ground_cell > 0, "model.keypoint_ground_cell must be > 0"),
        (0.0 <= m.fov_deg <= 360.0, "model.fov_deg must be in [0, 360]"),
        (
            m.bev_points == 0 or m.bev_points >= m.input_points,
            "model.bev_points must be 0 (the input points) or >= model.input_points",
        ),
        (
            m.bev_points == 0 or m.backbone.name == "pillar_vsa",
            "model.bev_points needs the pillar_vsa backbone (the set-abstraction one has no pillars)",
        ),
        (0.0 <= m.yaw_fit_deg <= 90.0, "model.yaw_fit_deg must be in [0, 90]"),
        (m.yaw_fit_min_points >= 3, "model.yaw_fit_min_points must be >= 3"),
        (0.0 < m.score_threshold < 1.0, "model.score_threshold must be in (0, 1)"),
        (
            m.backbone.name in BACKBONES,
            f"unknown backbone {m.backbone.name!r}; known: {', '.join(BACKBONES)}",
        ),
        (
            m.backbone.pillar_size > 0 and len(m.backbone.bev_channels) == 3,
            "model.backbone: pillar_size must be > 0 and bev_channels three widths",
        ),
        (0.0 < m.center_score_threshold < 1.0, "model.center_score_threshold must be in (0, 1)"),
        (
            m.center_max_objects >= 1 and m.center_min_radius >= 0,
            "model.center_max_objects must be >= 1 and model.center_min_radius >= 0",
        ),
        (
            t.steps >= 1 and t.batch_pairs >= 1 and t.checkpoint_every >= 1,
            "train steps/batch/checkpoint >= 1",
        ),
        (t.lr > 0, "train.lr must be > 0"),
        (t.device in ("auto", "cpu", "cuda"), "train.device must be auto, cpu or cuda"),
    ]
    for ok, message in checks:
        if not ok:
            raise DftInputError(path, message)
