"""The one frame-pair record (flow pictures, augmentation and training all read it) and loading a labelled
pair of a tracking root: both scans, boxes, flow, valid and track ids."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.flow.constants import DEFAULT_BOX_MARGIN
from dft_data.flow.labels import FlowLabels, Method, compute_flow
from dft_data.flow.pipeline import FlowConfig, read_flow_npz, read_manifest
from dft_data.flow.tracklets import DEFAULT_CLASSES, SequenceBoxes, sequence_boxes
from dft_data.geometry import SE3, as_boxes
from dft_data.kitti.oxts import ego_motion
from dft_data.kitti.root import TrackingRoot


def _boxes(b: NDArray[np.floating]) -> NDArray[np.float64]:
    return as_boxes(b) if len(b) else np.zeros((0, 7))


def _optional(value: NDArray[Any] | None, n: int, name: str, what: str, dtype: type) -> NDArray[Any] | None:
    """``value`` as a (n,) array of ``dtype``, None kept; a length other than n (of ``what``) is refused."""
    if value is None:
        return None
    out = np.asarray(value, dtype=dtype).reshape(-1)
    if out.shape[0] != n:
        raise ValueError(f"{name} has {out.shape[0]} entries for {n} {what}")
    return out


@dataclass(frozen=True)
class FramePair:
    """Frames t-1 (``1``) and t (``2``), each in its own lidar frame, with the labels of frame t-1's points.

    points1 (N1, 4) / points2 (N2, 4) float32 x y z reflectance; boxes1 (M1, 7) / boxes2 (M2, 7) float64;
    track_ids1 (M1,) / track_ids2 (M2,) int64; classes1 / classes2 (M1,) / (M2,) str; flow (N1, 3) float32
    such that ``points1[:, :3] + flow`` lies in frame t's lidar coordinates; valid (N1,) bool.
    ``lidar_t_SE3_lidar_tm1``: the ego motion, None when unknown. ``point_track_id`` (N1,) int32: the track
    of the box holding each point of t-1 (-1 none), None where not recorded (a pair read back from an
    augmented-pair file). ``pasted1`` (M1,) / ``pasted2`` (M2,) bool: the boxes augmentation pasted from
    the GT database, None before augmentation. Arrays are converted to these dtypes and shapes checked.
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
    lidar_t_SE3_lidar_tm1: SE3 | None = None
    point_track_id: NDArray[np.int32] | None = None
    pasted1: NDArray[np.bool_] | None = None
    pasted2: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        conv: dict[str, Any] = {
            "points1": np.asarray(self.points1, dtype=np.float32).reshape(-1, 4),
            "points2": np.asarray(self.points2, dtype=np.float32).reshape(-1, 4),
            "boxes1": _boxes(self.boxes1),
            "boxes2": _boxes(self.boxes2),
            "track_ids1": np.asarray(self.track_ids1, dtype=np.int64).reshape(-1),
            "track_ids2": np.asarray(self.track_ids2, dtype=np.int64).reshape(-1),
            "classes1": np.asarray(self.classes1, dtype=np.str_).reshape(-1),
            "classes2": np.asarray(self.classes2, dtype=np.str_).reshape(-1),
            "flow": np.asarray(self.flow, dtype=np.float32).reshape(-1, 3),
            "valid": np.asarray(self.valid, dtype=bool).reshape(-1),
        }
        n1, m1, m2 = conv["points1"].shape[0], conv["boxes1"].shape[0], conv["boxes2"].shape[0]
        if conv["flow"].shape[0] != n1 or conv["valid"].shape[0] != n1:
            raise ValueError(f"flow {conv['flow'].shape} / valid {conv['valid'].shape} for {n1} points")
        if conv["track_ids1"].shape[0] != m1 or conv["classes1"].shape[0] != m1:
            raise ValueError(
                f"frame 1: {m1} boxes, {conv['track_ids1'].shape[0]} ids, {conv['classes1'].shape[0]} classes"
            )
        if conv["track_ids2"].shape[0] != m2 or conv["classes2"].shape[0] != m2:
            raise ValueError(
                f"frame 2: {m2} boxes, {conv['track_ids2'].shape[0]} ids, {conv['classes2'].shape[0]} classes"
            )
        conv["point_track_id"] = _optional(self.point_track_id, n1, "point_track_id", "points", np.int32)
        conv["pasted1"] = _optional(self.pasted1, m1, "pasted1", "boxes", bool)
        conv["pasted2"] = _optional(self.pasted2, m2, "pasted2", "boxes", bool)
        for name, value in conv.items():
            object.__setattr__(self, name, value)

    def with_(self, **changes: Any) -> FramePair:
        """A copy with some fields replaced (nothing modifies a pair in place)."""
        return replace(self, **changes)


def pair_labels(
    points_tm1: NDArray[np.floating],
    boxes: SequenceBoxes,
    frame_tm1: int,
    frame_t: int,
    lidar_t_SE3_lidar_tm1: SE3 | None,
    config: FlowConfig,
) -> FlowLabels:
    """The labels `dft flow` gives the points (N, >=3) of frame ``frame_tm1`` for the pair (frame_tm1,
    frame_t): the sequence's ``boxes`` of both frames (the excluded classes' boxes of t-1 made invalid),
    the ego motion (None when unknown) and the method, margin and ground clearance of ``config``."""
    b0, b1 = boxes.at(frame_tm1), boxes.at(frame_t)
    return compute_flow(points_tm1, b0.boxes, b0.track_ids, b1.boxes, b1.track_ids, lidar_t_SE3_lidar_tm1,
                        method=config.method, box_margin=config.box_margin,
                        exclude_boxes_tm1=boxes.excluded_at(frame_tm1).boxes,
                        ground_clearance=config.ground_clearance)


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
    (:func:`pair_labels`) with ``method``, ``classes`` (default every type but DontCare) and ``box_margin``.
    The ego motion comes from the oxts (from the npz with ``flow_dir``), None when unknown.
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
    df = root.labels(seq)
    boxes = sequence_boxes(df[df["frame"].isin((frame_tm1, frame_t))], root.calib(seq), config.classes,
                           root.label_path(seq))

    ego: SE3 | None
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
        ego = SE3.from_matrix(d["lidar_t_SE3_lidar_tm1"]) if ego_known else None
    else:
        poses = root.lidar_poses(seq)
        ego = None if poses is None else ego_motion(poses, frame_tm1, frame_t)
        labels = pair_labels(points1, boxes, frame_tm1, frame_t, ego, config)
    b1, b2 = boxes.at(frame_tm1), boxes.at(frame_t)
    return FramePair(
        points1=points1, points2=points2, boxes1=b1.boxes, boxes2=b2.boxes,
        track_ids1=b1.track_ids, track_ids2=b2.track_ids, classes1=b1.classes, classes2=b2.classes,
        flow=labels.flow, valid=labels.valid, lidar_t_SE3_lidar_tm1=ego, point_track_id=labels.track_id,
    )
