"""Typed configuration of the paired augmentation: a list of named steps, as in OpenPCDet's augmentor.

Each step config is a frozen dataclass with a ``name``; :class:`AugmentConfig` holds them in order.
``AugmentConfig.to_dict`` / ``from_dict`` give the JSON form ``{"steps": [{"name": ..., ...}, ...]}``.
Defaults follow OpenPCDet's KITTI config (sample groups Car 20 / Pedestrian 15 / Cyclist 15, at least
5 points, unknown difficulty dropped, flip along x with p = 0.5, rotation in [-45, 45] deg, scaling in
[0.95, 1.05]).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

Placement = Literal["original", "azimuth"]
MotionSource = Literal["random", "database"]


def _check_range(name: str, r: tuple[float, float]) -> None:
    if len(r) != 2 or not float(r[0]) <= float(r[1]):
        raise ValueError(f"{name} must be (low, high) with low <= high, got {r}")


@dataclass(frozen=True)
class ClassMotion:
    """Ranges of the random rigid motion of a pasted object between the two frames, in its own box
    frame at t-1: ``forward_m`` along the heading, ``lateral_m`` to its left (m), ``yaw_deg`` about z."""

    cls: str
    forward_m: tuple[float, float]
    lateral_m: tuple[float, float]
    yaw_deg: tuple[float, float]

    def __post_init__(self) -> None:
        for n in ("forward_m", "lateral_m", "yaw_deg"):
            _check_range(f"{self.cls} {n}", getattr(self, n))


DEFAULT_MOTIONS: tuple[ClassMotion, ...] = (
    ClassMotion("Car", (-1.5, 1.5), (-0.2, 0.2), (-3.0, 3.0)),
    ClassMotion("Pedestrian", (-0.4, 0.4), (-0.4, 0.4), (-15.0, 15.0)),
    ClassMotion("Cyclist", (-1.0, 1.0), (-0.2, 0.2), (-5.0, 5.0)),
)
FALLBACK_MOTION = ClassMotion("*", (-1.0, 1.0), (-0.2, 0.2), (-3.0, 3.0))


@dataclass(frozen=True)
class GTSampling:
    """Paste GT-database objects into both frames of the pair.

    groups: (class, target) pairs; a class gets ``target`` minus the objects of that class already in
    frame t-1. Database objects need ``min_points`` points and a difficulty in ``difficulties``
    (0 easy, 1 moderate, 2 hard, -1 unknown). ``placement``: ``original`` (default, OpenPCDet's
    gt_sampling) keeps the database box where it was cut, in the database frame's lidar coordinates;
    ``azimuth`` rotates it about the sensor's z axis by a random angle in ``azimuth_range_deg`` (range
    and viewing angle kept). In both, a sampled box that collides with a box of the pair or another
    sample is dropped, not moved (:func:`dft_data.augment.gt_sampling.accept_sampled`). ``motion``:
    ``random`` draws from ``motions`` (per class, ``FALLBACK_MOTION`` for others); ``database`` replays
    a real consecutive-frame motion and the frame-t points of a tracking-source database. ``ground``:
    put the box bottom at the ``ground_percentile`` of z of frame t-1's points within
    ``ground_margin_m`` of the footprint's circumscribed circle (kept when fewer than
    ``ground_min_points``). ``occlusion``: through a range image (``range_az_deg`` x ``range_el_deg``
    cells) drop scene points behind a pasted object and pasted points behind anything nearer by more
    than ``occlusion_tolerance_m``; an object left with fewer than ``min_points`` visible points at t-1
    is not pasted. ``max_objects`` caps the pasted objects per pair.
    """

    name: ClassVar[str] = "gt_sampling"
    groups: tuple[tuple[str, int], ...] = (("Car", 20), ("Pedestrian", 15), ("Cyclist", 15))
    min_points: int = 5
    difficulties: tuple[int, ...] = (0, 1, 2)
    placement: Placement = "original"
    azimuth_range_deg: tuple[float, float] = (-180.0, 180.0)
    motion: MotionSource = "random"
    motions: tuple[ClassMotion, ...] = DEFAULT_MOTIONS
    ground: bool = True
    ground_margin_m: float = 0.5
    ground_percentile: float = 10.0
    ground_min_points: int = 20
    occlusion: bool = False
    range_az_deg: float = 0.2
    range_el_deg: float = 0.45
    occlusion_tolerance_m: float = 0.2
    max_objects: int = 50

    def __post_init__(self) -> None:
        if self.placement not in ("original", "azimuth"):
            raise ValueError(f"placement must be 'original' or 'azimuth', got {self.placement!r}")
        if self.motion not in ("random", "database"):
            raise ValueError(f"motion must be 'random' or 'database', got {self.motion!r}")
        if any(int(t) < 0 for _, t in self.groups) or self.min_points < 0 or self.max_objects < 0:
            raise ValueError("group targets, min_points and max_objects must be >= 0")
        if not 0.0 <= self.ground_percentile <= 100.0:
            raise ValueError(f"ground_percentile must be in [0, 100], got {self.ground_percentile}")
        if self.range_az_deg <= 0 or self.range_el_deg <= 0 or self.occlusion_tolerance_m < 0:
            raise ValueError("range image cells must be > 0 and the occlusion tolerance >= 0")
        _check_range("azimuth_range_deg", self.azimuth_range_deg)

    def motion_for(self, cls: str) -> ClassMotion:
        """The motion ranges of class ``cls``."""
        for m in self.motions:
            if m.cls == cls:
                return m
        return FALLBACK_MOTION


@dataclass(frozen=True)
class RandomFlip:
    """Flip both frames along x (y -> -y, yaw -> -yaw) with probability ``probability``."""

    name: ClassVar[str] = "random_flip"
    probability: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"flip probability must be in [0, 1], got {self.probability}")


@dataclass(frozen=True)
class RandomRotation:
    """Rotate both frames about the sensor's z axis by an angle uniform in ``range_deg``."""

    name: ClassVar[str] = "random_rotation"
    range_deg: tuple[float, float] = (-45.0, 45.0)

    def __post_init__(self) -> None:
        _check_range("range_deg", self.range_deg)


@dataclass(frozen=True)
class RandomScaling:
    """Scale both frames about the sensor by a factor uniform in ``range``."""

    name: ClassVar[str] = "random_scaling"
    range: tuple[float, float] = (0.95, 1.05)

    def __post_init__(self) -> None:
        _check_range("range", self.range)
        if self.range[0] <= 0:
            raise ValueError(f"scaling factors must be > 0, got {self.range}")


StepConfig = GTSampling | RandomFlip | RandomRotation | RandomScaling
STEP_TYPES: dict[str, type[StepConfig]] = {
    t.name: t for t in (GTSampling, RandomFlip, RandomRotation, RandomScaling)
}


def _tuples(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value


def _step_from_dict(d: dict[str, Any]) -> StepConfig:
    d = dict(d)
    name = d.pop("name", None)
    if name not in STEP_TYPES:
        raise ValueError(f"unknown augmentation step {name!r}; expected one of {sorted(STEP_TYPES)}")
    cls = STEP_TYPES[name]
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"step {name!r} has no option(s) {', '.join(unknown)}")
    kwargs = {k: _tuples(v) for k, v in d.items()}
    if "motions" in kwargs:
        kwargs["motions"] = tuple(
            ClassMotion(m["cls"], _tuples(m["forward_m"]), _tuples(m["lateral_m"]), _tuples(m["yaw_deg"]))
            for m in d["motions"]
        )
    return cls(**kwargs)


@dataclass(frozen=True)
class AugmentConfig:
    """The augmentation steps in the order they run."""

    steps: tuple[StepConfig, ...] = field(
        default_factory=lambda: (GTSampling(), RandomFlip(), RandomRotation(), RandomScaling())
    )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"steps": [{"name": ..., <options>}, ...]}``."""
        return {"steps": [{"name": s.name, **dataclasses.asdict(s)} for s in self.steps]}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> AugmentConfig:
        """Inverse of :meth:`to_dict`; unknown steps or options raise ValueError."""
        if not isinstance(d, dict) or not isinstance(d.get("steps"), list):
            raise ValueError('an augmentation config is {"steps": [...]}')
        return AugmentConfig(steps=tuple(_step_from_dict(s) for s in d["steps"]))
