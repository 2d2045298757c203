"""The sample the augmentation steps pass along: one frame pair with its boxes, ids and flow."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dft_data.flow.pairs import FramePair
from dft_data.geometry import SE3, as_boxes


def _boxes(b: NDArray[np.floating]) -> NDArray[np.float64]:
    return as_boxes(b) if len(b) else np.zeros((0, 7))


@dataclass(frozen=True)
class AugmentedPair:
    """A frame pair (t-1, t) in lidar coordinates of each frame.

    points1 (N1, 4) / points2 (N2, 4) float32 x y z reflectance; boxes1 (M1, 7) / boxes2 (M2, 7)
    float64; track_ids1 (M1,) / track_ids2 (M2,) int64; classes1 / classes2 str arrays; flow (N1, 3)
    float32 such that ``points1[:, :3] + flow`` lies in frame t's lidar coordinates; valid (N1,) bool.
    ``lidar_t_SE3_lidar_tm1``: the ego motion, None when unknown. ``pasted1`` (M1,) / ``pasted2``
    (M2,) bool mark boxes pasted from the GT database; None for pairs read back from disk.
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
        for name, value in conv.items():
            object.__setattr__(self, name, value)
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
        for name, m in (("pasted1", m1), ("pasted2", m2)):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=bool).reshape(-1)
                if value.shape[0] != m:
                    raise ValueError(f"{name} has {value.shape[0]} entries for {m} boxes")
                object.__setattr__(self, name, value)

    @staticmethod
    def from_frame_pair(pair: FramePair) -> AugmentedPair:
        """The starting sample of a :class:`dft_data.flow.pairs.FramePair` (nothing pasted yet)."""
        ego = SE3.from_matrix(pair.lidar_t_SE3_lidar_tm1) if pair.ego_known else None
        return AugmentedPair(
            points1=pair.points1,
            points2=pair.points2,
            boxes1=pair.boxes1,
            boxes2=pair.boxes2,
            track_ids1=pair.track_ids1,
            track_ids2=pair.track_ids2,
            classes1=pair.classes1,
            classes2=pair.classes2,
            flow=pair.flow,
            valid=pair.valid,
            lidar_t_SE3_lidar_tm1=ego,
            pasted1=np.zeros(len(pair.boxes1), dtype=bool),
            pasted2=np.zeros(len(pair.boxes2), dtype=bool),
        )

    def with_(self, **changes: Any) -> AugmentedPair:
        """A copy with some fields replaced (the steps never modify a pair in place)."""
        return replace(self, **changes)

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The arrays of an augmented-pair file (the SPEC's keys)."""
        return {
            "points1": self.points1,
            "points2": self.points2,
            "boxes1": self.boxes1,
            "boxes2": self.boxes2,
            "track_ids1": self.track_ids1,
            "track_ids2": self.track_ids2,
            "classes1": self.classes1,
            "classes2": self.classes2,
            "flow": self.flow,
            "valid": self.valid,
        }
