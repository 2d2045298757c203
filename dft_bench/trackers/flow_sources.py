"""Scene-flow sources for the flow-based trackers, behind one interface
(:class:`dft_bench.records.FlowSource`).

A source answers: for the points ``prev.points[point_index]`` of frame t-1 (each inside track box
``box_index`` of ``boxes_tm1``), where are they at frame t, as flow (P, 3) in frame t's lidar coordinates
(ego motion included, SPEC convention).

- ``oracle``: the flow labels of ``dft_data.flow.labels.compute_flow`` from the ground-truth tracklets
  (an upper bound; needs labels and, for ego motion, poses).
- ``icp``: model-free; per track box, open3d point-to-point ICP of the box's points at t-1 onto the scan
  points of frame t near the box.
- ``model``: the joint network's flow head (``dft_bench.model.api.load_bundled_model``; needs torch).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from dft_bench.constants import FLOW_SOURCES
from dft_bench.records import FlowSource, FrameInput
from dft_data.errors import DftInputError
from dft_data.geometry import points_in_boxes


class OracleFlow:
    """Flow labels from the ground truth (box transformation of each labelled object, ego motion for the
    rest), computed on the selected points only."""

    name = "oracle"
    needs_gt = True
    needs_target_scan = False

    def __init__(self, method: str = "transformation") -> None:
        from dft_data.flow.labels import compute_flow

        self._compute = compute_flow
        self.method = method

    def flow(
        self,
        prev: FrameInput,
        cur: FrameInput,
        point_index: NDArray[np.intp],
        box_index: NDArray[np.intp],
        boxes_tm1: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        if prev.gt is None or cur.gt is None or prev.points is None:
            raise ValueError("oracle flow needs the ground truth and the scan of both frames")
        pts = np.asarray(prev.points[point_index, :3], dtype=np.float64)
        labels = self._compute(
            pts,
            prev.gt.boxes,
            prev.gt.track_ids,
            cur.gt.boxes,
            cur.gt.track_ids,
            cur.lidar_t_SE3_lidar_tm1,
            method=self.method,
        )
        return np.asarray(labels.flow, dtype=np.float64)


@dataclass(frozen=True)
class IcpConfig:
    """ICP flow: search margin (m) around the box at t-1 for target points at t, the correspondence
    distance (m), iterations, and the height trimmed off the box bottom to keep ground points out."""

    search_margin: float = 1.5
    max_correspondence: float = 0.8
    max_iterations: int = 30
    ground_trim: float = 0.15
    min_points: int = 5


class IcpFlow:
    """Model-free flow: per track, open3d point-to-point ICP of its in-box points at t-1 onto the points
    of frame t inside the box grown by ``search_margin``; starts from the ego motion when known.
    Boxes with too few points on either side move with the ego motion (or stay)."""

    name = "icp"
    needs_gt = False
    needs_target_scan = True

    def __init__(self, config: IcpConfig | None = None) -> None:
        self.config = config or IcpConfig()

    def flow(
        self,
        prev: FrameInput,
        cur: FrameInput,
        point_index: NDArray[np.intp],
        box_index: NDArray[np.intp],
        boxes_tm1: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        if prev.points is None or cur.points is None:
            raise ValueError("icp flow needs the scans of both frames")
        cfg = self.config
        src_all = np.asarray(prev.points[point_index, :3], dtype=np.float64)
        init = np.eye(4) if cur.lidar_t_SE3_lidar_tm1 is None else cur.lidar_t_SE3_lidar_tm1.as_matrix()
        flow = src_all @ init[:3, :3].T + init[:3, 3] - src_all
        if len(src_all) == 0:
            return flow
        # Search regions at t: each box carried by the ego motion, grown in x/y, its bottom trimmed.
        search = np.asarray(boxes_tm1, dtype=np.float64).copy()
        search[:, :3] = search[:, :3] @ init[:3, :3].T + init[:3, 3]
        search[:, 6] += np.arctan2(init[1, 0], init[0, 0])
        search[:, 3:5] += 2.0 * cfg.search_margin
        search[:, 2] += 0.5 * cfg.ground_trim
        search[:, 5] -= cfg.ground_trim
        tgt_pts = np.asarray(cur.points[:, :3], dtype=np.float64)
        tgt_box = points_in_boxes(tgt_pts, search)
        criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=cfg.max_iterations)
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        order = np.argsort(box_index, kind="stable")
        starts = np.searchsorted(box_index[order], np.arange(len(boxes_tm1) + 1))
        tgt_order = np.argsort(tgt_box, kind="stable")
        tgt_starts = np.searchsorted(tgt_box[tgt_order], np.arange(len(boxes_tm1) + 1))
        for k in range(len(boxes_tm1)):
            sel = order[starts[k] : starts[k + 1]]
            tsel = tgt_order[tgt_starts[k] : tgt_starts[k + 1]]
            if len(sel) < cfg.min_points or len(tsel) < cfg.min_points:
                continue
            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_all[sel]))
            tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt_pts[tsel]))
            reg = o3d.pipelines.registration.registration_icp(
                src, tgt, cfg.max_correspondence, init, estimation, criteria
            )
            t = np.asarray(reg.transformation)
            flow[sel] = src_all[sel] @ t[:3, :3].T + t[:3, 3] - src_all[sel]
        return flow


class ModelFlow:
    """The joint model's flow head on the full scans of the pair, read at the selected points."""

    name = "model"
    needs_gt = False
    needs_target_scan = True

    def __init__(self, model: Any | None = None) -> None:
        if model is None:
            from dft_bench.model.api import load_bundled_model

            model = load_bundled_model()
        self.model = model

    def flow(
        self,
        prev: FrameInput,
        cur: FrameInput,
        point_index: NDArray[np.intp],
        box_index: NDArray[np.intp],
        boxes_tm1: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        if prev.points is None or cur.points is None:
            raise ValueError("model flow needs the scans of both frames")
        return np.asarray(self.model.flow_at(prev.points, cur.points, point_index), dtype=np.float64)


def make_flow_source(name: str) -> FlowSource:
    """A flow source by name: oracle, icp or model."""
    if name == "oracle":
        return OracleFlow()
    if name == "icp":
        return IcpFlow()
    if name == "model":
        try:
            return ModelFlow()
        except ImportError as e:
            raise DftInputError("--flow", f"model flow needs torch (detflowtrack[model]): {e}") from None
    raise ValueError(f"unknown flow source {name!r} ({', '.join(FLOW_SOURCES)})")
