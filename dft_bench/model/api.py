"""Inference runner of the joint model: detections of a scan and the scene flow of a scan pair.

``load_bundled_model()`` gives the runner with the weights shipped in ``dft_bench/weights``.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from dft_bench.model.bev import decode_centers, rotated_nms
from dft_bench.model.checkpoint import one_line, read_state
from dft_bench.model.config import CLASSES, Config, config_from_dict
from dft_bench.model.data import bev_input, select_points
from dft_bench.model.heads import MEAN_SIZES, vote_and_nms
from dft_bench.model.network import DetFlowNet, FrameEncoding, build_network
from dft_bench.model.yaw_fit import fit_yaws
from dft_data.errors import DftInputError

BUNDLED_WEIGHTS = "detflownet.pt"
BUNDLED_CONFIG = "detflownet.json"
#: Encodings a runner keeps by default: enough for ``flow(t-1, t)`` then ``detect(t)`` in a stream.
CACHE_FRAMES = 4


@dataclass(frozen=True)
class Detections:
    """Boxes (M, 7) lidar frame, scores (M,) in [0, 1], class names (M,)."""

    boxes: NDArray[np.float64]
    scores: NDArray[np.float64]
    classes: list[str]


def _as_scan(points: NDArray[np.floating], what: str) -> NDArray[np.float32]:
    """A writable float32 (N, 4) array (read-only memory-mapped scans are copied: torch needs writable)."""
    p = np.asarray(points, dtype=np.float32)
    if not p.flags.writeable:
        p = p.copy()
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"{what} must be (N, 4) x y z reflectance, got {p.shape}")
    return p


class ModelRunner:
    """Runs a trained :class:`DetFlowNet` on numpy scans (N, 4) float32 in the lidar frame.

    The network reads the points of ``cfg.point_range`` (thinned to ``cfg.input_points``, and to
    ``cfg.bev_points`` for the pillar encoder when set); flow is interpolated from its key points to every
    point given. ``run_config`` is the whole run's config (model and training) when loaded from files. The
    encodings of the last ``cache_frames`` scans are kept (keyed by a hash of the points read, about 1 MB
    each), so ``detect(scan_t)`` after ``flow(scan_tm1, scan_t)`` does not run the backbone again, nor does
    the flow of a sequence whose scans were all just detected when it holds the sequence.
    """

    def __init__(
        self, model: DetFlowNet, device: str | torch.device = "cpu", run_config: Config | None = None
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = model.cfg
        self.run_config = run_config
        self.cache_frames = CACHE_FRAMES
        self._cache: OrderedDict[bytes, tuple[torch.Tensor, FrameEncoding]] = OrderedDict()

    def clear_cache(self) -> None:
        """Forget the kept encodings (for timing runs)."""
        self._cache.clear()

    def _encode(self, points: NDArray[np.float32]) -> tuple[torch.Tensor, FrameEncoding]:
        sel = np.ascontiguousarray(points[select_points(points, self.cfg)])
        if sel.shape[0] < max(self.cfg.cost_k, self.cfg.flow_k, self.cfg.interp_k):
            raise ValueError(
                f"only {sel.shape[0]} points inside the model's point range {self.cfg.point_range}"
            )
        bev = bev_input(points, sel, self.cfg)
        digest = hashlib.blake2b(sel.tobytes(), digest_size=16)
        if self.cfg.bev_points:
            digest.update(bev.tobytes())
        key = digest.digest()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        x = torch.from_numpy(sel).to(self.device)
        with torch.inference_mode():
            enc = self.model.encode(x, torch.from_numpy(bev).to(self.device) if self.cfg.bev_points else None)
        self._cache[key] = (x, enc)
        while len(self._cache) > max(self.cache_frames, 1):
            self._cache.popitem(last=False)
        return x, enc

    def _detections(self, enc: FrameEncoding, points: NDArray[np.float32]) -> Detections:
        """The frame's detections, car yaws refit to the scan's points (N, 4) when ``cfg.yaw_fit_deg``."""
        d = self._network_detections(enc)
        c = self.cfg
        if c.yaw_fit_deg <= 0:
            return d
        cars = np.array([k == "Car" for k in d.classes], dtype=bool)
        boxes = d.boxes.copy()
        boxes[cars, 6] = fit_yaws(points, boxes[cars], c.yaw_fit_deg, c.yaw_fit_min_points)
        return Detections(boxes, d.scores, d.classes)

    def _network_detections(self, enc: FrameEncoding) -> Detections:
        c = self.cfg
        if enc.heatmap is not None and enc.center_codes is not None:
            boxes, scores, cls = decode_centers(
                enc.heatmap,
                enc.center_codes,
                self.model.backbone.grid,
                MEAN_SIZES,
                c.center_max_objects,
                c.center_score_threshold,
            )
            keep = rotated_nms(boxes, scores, cls, c.center_nms_iou)
            return Detections(boxes[keep], scores[keep], [CLASSES[int(k)] for k in cls[keep]])
        boxes, scores, classes = vote_and_nms(
            enc.boxes.cpu().double().numpy(),
            enc.scores.cpu().double().numpy(),
            enc.classes.cpu().numpy(),
            c.score_threshold,
            c.nms_iou,
            c.min_votes,
        )
        return Detections(boxes, scores, classes)

    def detect(
        self, points: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        """Objects in a scan (N, 4): boxes (M, 7) lidar frame, scores (M,), class names."""
        p = _as_scan(points, "points")
        _, enc = self._encode(p)
        d = self._detections(enc, p)
        return d.boxes, d.scores, d.classes

    def flow(self, points1: NDArray[np.floating], points2: NDArray[np.floating]) -> NDArray[np.float32]:
        """Scene flow (N1, 3) float32 of every point of frame t-1 (points1 (N1, 4)) into frame t's lidar
        coordinates (points2 (N2, 4)), ego motion included."""
        p1, p2 = _as_scan(points1, "points1"), _as_scan(points2, "points2")
        e1, _, kp_flow = self._keypoint_flow(p1, p2)
        return self._interpolate(p1, e1, kp_flow)

    def flow_at(
        self, points1: NDArray[np.floating], points2: NDArray[np.floating], index: NDArray[np.integer]
    ) -> NDArray[np.float32]:
        """Scene flow (Q, 3) float32 of the points ``points1[index]`` only: the same values as
        ``flow(points1, points2)[index]`` (each point's flow is interpolated from the key points on its
        own), without interpolating the whole scan."""
        p1, p2 = _as_scan(points1, "points1"), _as_scan(points2, "points2")
        e1, _, kp_flow = self._keypoint_flow(p1, p2)
        return self._interpolate(p1[np.asarray(index, dtype=np.intp)], e1, kp_flow)

    def detect_and_flow(
        self, points1: NDArray[np.floating], points2: NDArray[np.floating]
    ) -> tuple[Detections, Detections, NDArray[np.float32]]:
        """Detections of both frames and the flow (N1, 3) of every point of frame t-1."""
        p1, p2 = _as_scan(points1, "points1"), _as_scan(points2, "points2")
        e1, e2, kp_flow = self._keypoint_flow(p1, p2)
        flow = self._interpolate(p1, e1, kp_flow)
        return self._detections(e1, p1), self._detections(e2, p2), flow

    def _keypoint_flow(
        self, p1: NDArray[np.float32], p2: NDArray[np.float32]
    ) -> tuple[FrameEncoding, FrameEncoding, torch.Tensor]:
        """Both frames' encodings (computed, or from the cache) and frame t-1's key points' flow into t."""
        _, e1 = self._encode(p1)
        _, e2 = self._encode(p2)
        with torch.inference_mode():
            return e1, e2, self.model.keypoint_flow(e1, e2)

    def _interpolate(
        self, query: NDArray[np.float32], e1: FrameEncoding, kp_flow: torch.Tensor
    ) -> NDArray[np.float32]:
        """The flow (Q, 3) of frame t-1's points ``query`` (Q, 4), interpolated from its key points'."""
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(query)).to(self.device)
            return self.model.dense_flow(x, e1, kp_flow).cpu().numpy().astype(np.float32)


def load_model(weights: str | Path, config: str | Path, device: str = "cpu") -> ModelRunner:
    """A runner from a state dict (``weights.pt`` of ``dft train``) and its config JSON."""
    cpath, wpath = Path(config), Path(weights)
    try:
        data = json.loads(cpath.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise DftInputError(cpath, f"cannot read model config: {e}") from None
    cfg = config_from_dict(data, cpath)
    model = build_network(cfg.model)
    state = read_state(wpath, what="weights")
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise DftInputError(wpath, f"weights do not fit the config {cpath.name}: {one_line(e)}") from None
    return ModelRunner(model, device, cfg)


def bundled_paths() -> tuple[Path, Path]:
    """(weights, config) of the bundled model inside the installed package."""
    base = Path(str(resources.files("dft_bench") / "weights"))
    return base / BUNDLED_WEIGHTS, base / BUNDLED_CONFIG


def load_bundled_model(device: str = "cpu") -> ModelRunner:
    """The runner with the weights trained on the synthetic world and shipped with the package."""
    weights, config = bundled_paths()
    return load_model(weights, config, device)
