"""Typed evaluation settings: similarity mode, classes, metric families and the KITTI preprocessing rules."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from dft_bench.constants import DEFAULT_METRICS, SIMS

METRIC_FAMILIES = ("hota", "clear", "identity", "samota")
SAMOTA_PROTOCOLS = ("ab3dmot", "dft")
SAMOTA_SIMS = ("2d", "3d")


@dataclass(frozen=True)
class ClassRule:
    """One evaluated class: the KITTI ``type`` strings (lower case) that are it, and its distractors.

    Ground truth of a distractor type (or too occluded / truncated) never counts as a miss, and a tracker
    box matched to it is removed before scoring (KITTI's "neighbouring classes")."""

    name: str
    types: tuple[str, ...]
    distractors: tuple[str, ...]


# Car: Van is the distractor; pedestrian: Person (KITTI tracking's name for a person sitting; the object
# dataset spells it Person_sitting). Cyclist has none, as in the KITTI object devkit and AB3DMOT: no other
# KITTI type is a near duplicate of a person riding a bike, and a cyclist box on a pedestrian is a class
# error.
CLASS_RULES = MappingProxyType({
    "car": ClassRule("car", ("car",), ("van",)),
    "pedestrian": ClassRule("pedestrian", ("pedestrian",), ("person", "person_sitting")),
    "cyclist": ClassRule("cyclist", ("cyclist",), ()),
})


@dataclass(frozen=True)
class EvalConfig:
    """Settings of one evaluation.

    ``sim``: "2d" (image-box IoU, the official KITTI HOTA), "bev" (rotated bird's-eye-view IoU) or "3d"
    (3D IoU) of the boxes. ``distractor_iou``: the similarity at which a tracker box counts as matched to
    a distractor or ignored ground truth and is removed; KITTI uses 0.5 in 2D, and we use 0.25 in BEV / 3D
    (None picks these), the 3D IoU that AB3DMOT counts as a detection of the object. ``clear_iou``: the
    CLEAR / Identity match threshold. ``samota_protocol``: "ab3dmot" (AB3DMOT's evaluation script, exactly) or
    "dft" (KITTI preprocessing + TrackEval's CLEAR, 3D only); ``samota_sim``: its "3d" or "2d" overlap;
    ``samota_iou``: its match threshold (None: the script's defaults, 0.25 in 3d, 0.5 in 2d);
    ``samota_points``: its number of recall points. ``max_occlusion``, ``max_truncation``, ``min_height``
    (px), ``dontcare_ioa``: KITTI's ignore rules (ground truth beyond the limits is ignored; an unmatched
    tracker box at most ``min_height`` tall, or with more than ``dontcare_ioa`` of its area in a DontCare
    region, is removed).
    """

    sim: str = "2d"
    classes: tuple[str, ...] = ("car", "pedestrian")
    metrics: tuple[str, ...] = DEFAULT_METRICS
    distractor_iou: float | None = None
    clear_iou: float = 0.5
    samota_protocol: str = "ab3dmot"
    samota_sim: str = "3d"
    samota_iou: float | None = None
    samota_points: int = 40
    max_occlusion: int = 2
    max_truncation: int = 0
    min_height: float = 25.0
    dontcare_ioa: float = 0.5

    def __post_init__(self) -> None:
        if self.sim not in SIMS:
            raise ValueError(f"sim must be one of {', '.join(SIMS)}, got {self.sim!r}")
        unknown = [c for c in self.classes if c not in CLASS_RULES]
        if unknown or not self.classes:
            raise ValueError(f"classes must be among {', '.join(CLASS_RULES)}, got {', '.join(self.classes)}")
        bad = [m for m in self.metrics if m not in METRIC_FAMILIES]
        if bad or not self.metrics:
            known = ", ".join(METRIC_FAMILIES)
            raise ValueError(f"metrics must be among {known}, got {', '.join(self.metrics)}")
        if not 0.0 < self.clear_iou <= 1.0:
            raise ValueError("clear_iou must be in (0, 1]")
        if self.samota_iou is not None and not 0.0 < self.samota_iou <= 1.0:
            raise ValueError("samota_iou must be in (0, 1]")
        if self.samota_protocol not in SAMOTA_PROTOCOLS:
            raise ValueError(f"samota_protocol must be one of {', '.join(SAMOTA_PROTOCOLS)}")
        if self.samota_sim not in SAMOTA_SIMS or (self.samota_protocol == "dft" and self.samota_sim != "3d"):
            raise ValueError("samota_sim must be 3d or 2d (2d with the ab3dmot protocol only)")
        if self.distractor_iou is not None and not 0.0 < self.distractor_iou <= 1.0:
            raise ValueError("distractor_iou must be in (0, 1]")
        if self.samota_points < 1:
            raise ValueError("samota_points must be positive")

    @property
    def samota_threshold(self) -> float:
        """The sAMOTA match threshold actually used."""
        if self.samota_iou is not None:
            return self.samota_iou
        return 0.5 if self.samota_sim == "2d" else 0.25

    @property
    def distractor_threshold(self) -> float:
        """The distractor-matching similarity actually used."""
        if self.distractor_iou is not None:
            return self.distractor_iou
        return 0.5 if self.sim == "2d" else 0.25
