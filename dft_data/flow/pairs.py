"""Loading a labelled frame pair for training code: both scans, boxes, flow, valid and track ids."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.flow.labels import DEFAULT_BOX_MARGIN, FlowLabels, Method
from dft_data.flow.pipeline import FlowConfig, job_labels, make_job, read_flow_npz, read_manifest
from dft_data.flow.tracklets import DEFAULT_CLASSES, SequenceBoxes, sequence_boxes
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import TrackingRoot


@dataclass(frozen=True)
class FramePair:
    """Frames t-1 (``1``) and t (``2``) with the labels of frame t-1's points.

    points1: (N1, 4) / points2: (N2, 4) float32 x y z reflectance in their own lidar frames;
    boxes1: (M1, 7) / boxes2: (M2, 7) lidar boxes with track_ids1 / track_ids2 (int64) and classes1 /
    classes2 (str); flow: (N1, 3) float32 (p + flow is the point at t, lidar t); valid: (N1,) bool;
    point_track_id: (N1,) int32 (-1 background); lidar_t_SE3_lidar_tm1: (4, 4), identity when
    ``ego_known`` is False.
    """

    points1: NDArray[np.float32]
    points2: NDArray[np.float32]
    boxes1: NDArray[np.float64]
    boxes2: NDArray[np.float64]
    track_ids1: NDArray[np.int64]
    track_ids2: NDArray[np.int64]
    classes1: NDArray[np.str_]
    classes2: NDArray[np.str_]
    flow: NDArray[np.float32]
    valid: NDArray[np.bool_]
    point_track_id: NDArray[np.int32]
    lidar_t_SE3_lidar_tm1: NDArray[np.float64]
    ego_known: bool


def _pair_boxes(root: TrackingRoot, seq: str, frames: tuple[int, int], config: FlowConfig) -> SequenceBoxes:
    df = root.labels(seq)
    return sequence_boxes(df[df["frame"].isin(frames)], root.calib(seq), config.classes, root.label_path(seq))


def load_pair(
    root: TrackingRoot | str | Path,
    seq: str,
    frame_tm1: int,
    flow_dir: Path | None = None,
    stride: int = 1,
    method: Method = "transformation",
    classes: Sequence[str] | None = None,
    box_margin: float = DEFAULT_BOX_MARGIN,
) -> FramePair:
    """The pair (frame_tm1, frame_tm1 + stride) of sequence ``seq``.

    With ``flow_dir`` (the OUT of `dft flow`) the labels are read from its npz and the boxes use the
    classes of its manifest (``stride`` must match the file's); otherwise they are computed on the fly
    with ``method``, ``classes`` (default every type but DontCare) and ``box_margin``.
    """
    root = root if isinstance(root, TrackingRoot) else TrackingRoot(root)
    frame_t = frame_tm1 + stride
    config = FlowConfig(method=method, classes=DEFAULT_CLASSES if classes is None else tuple(classes),
                        box_margin=box_margin, stride=stride)
    ego_known = root.has_oxts(seq)
    manifest = read_manifest(Path(flow_dir)) if flow_dir is not None else None
    if manifest is not None:
        try:
            config = dataclasses.replace(FlowConfig.from_options(manifest["options"]), stride=stride)
            ego_known = bool(manifest["ego_known"].get(seq, ego_known))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise DftInputError(Path(flow_dir) / "manifest.json", f"malformed flow manifest: {e}") from e
    points1 = np.array(root.read_scan(seq, frame_tm1))
    points2 = np.array(root.read_scan(seq, frame_t))
    boxes = _pair_boxes(root, seq, (frame_tm1, frame_t), config)
    b1, b2 = boxes.at(frame_tm1), boxes.at(frame_t)

    if flow_dir is not None:
        path = Path(flow_dir) / seq / f"{frame_tm1:06d}.npz"
        if not path.is_file():
            raise DftInputError(path, f"no flow labels for sequence {seq} frame {frame_tm1}")
        d = read_flow_npz(path)
        if d["frame_to"] != frame_t:
            raise DftInputError(path, f"labels go to frame {d['frame_to']}, not {frame_t} (stride {stride})")
        if d["flow"].shape[0] != points1.shape[0]:
            raise DftInputError(path, f"{d['flow'].shape[0]} labels for a scan of {points1.shape[0]} points")
        labels = FlowLabels(d["flow"], d["valid"], d["track_id"])
        ego = d["lidar_t_SE3_lidar_tm1"]
    else:
        poses = root.lidar_poses(seq)
        ego = None if poses is None else ego_motion(poses, frame_tm1, frame_t).as_matrix()
        job = make_job(seq, frame_tm1, frame_t, boxes, ego, config)
        labels = job_labels(job, points1)
        ego = np.eye(4) if ego is None else ego
    return FramePair(
        points1=points1, points2=points2, boxes1=b1.boxes, boxes2=b2.boxes,
        track_ids1=b1.track_ids, track_ids2=b2.track_ids, classes1=b1.classes, classes2=b2.classes,
        flow=labels.flow, valid=labels.valid, point_track_id=labels.track_id,
        lidar_t_SE3_lidar_tm1=np.asarray(ego, dtype=np.float64), ego_known=ego_known,
    )
