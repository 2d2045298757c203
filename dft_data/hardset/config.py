"""Options of a hard validation set, as one frozen dataclass."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from dft_data.flow.constants import DEFAULT_BOX_MARGIN
from dft_data.kitti.labels import TRACKING_TYPES

DISTRIBUTIONS = ("uniform", "gaussian")


@dataclass(frozen=True)
class HardsetConfig:
    """How each target of each frame is perturbed (translation in the lidar x-y plane, yaw about its centre).

    ``dist="uniform"`` (the paper's text): distance ~ U[0, max_trans] m in a direction ~ U[0, 2 pi),
    |yaw| ~ U[0, max_yaw_deg] deg with a random sign.
    ``dist="gaussian"`` (the authors' released code): dx, dy ~ N(0, sigma_trans^2) m and
    yaw ~ N(0, sigma_yaw_deg^2) deg, unclipped unless ``clip_sigmas`` is set: then each of dx, dy and yaw
    is redrawn until it lies within ``clip_sigmas`` standard deviations (a truncated normal).

    ``box_margin`` (m, the project's margin rule: length and width, not height) grows every box for
    deciding which points belong to it (they move with it) and which scene points a moved box must clear;
    the flow labeller's default, so ``dft flow`` with its default margin sees exactly the points that moved.
    ``classes``: label types to perturb (None = every type but DontCare), matched case-insensitively.
    A draw that would make a box overlap another in BEV is redrawn up to ``max_tries`` times in all;
    then the last draw is halved up to ``max_halvings`` times, and if it still overlaps the target
    keeps its original pose.
    """

    max_trans: float = 0.5
    max_yaw_deg: float = 20.0
    dist: str = "uniform"
    sigma_trans: float = 0.5
    sigma_yaw_deg: float = 10.0
    clip_sigmas: float | None = None
    box_margin: float = DEFAULT_BOX_MARGIN
    classes: tuple[str, ...] | None = None
    max_tries: int = 10
    max_halvings: int = 8

    def __post_init__(self) -> None:
        if self.dist not in DISTRIBUTIONS:
            raise ValueError(f"dist must be one of {', '.join(DISTRIBUTIONS)}, got {self.dist!r}")
        for name in ("max_trans", "max_yaw_deg", "sigma_trans", "sigma_yaw_deg", "box_margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if self.clip_sigmas is not None and not (math.isfinite(self.clip_sigmas) and self.clip_sigmas > 0):
            raise ValueError(f"clip_sigmas must be > 0 or None, got {self.clip_sigmas}")
        if self.max_tries < 1 or self.max_halvings < 0:
            raise ValueError("max_tries must be >= 1 and max_halvings >= 0")
        if self.classes is not None:
            classes = tuple(c.strip() for c in self.classes if c.strip())
            if not classes:
                raise ValueError("classes must name at least one type")
            if any(c.lower() == "dontcare" for c in classes):
                raise ValueError("DontCare rows have no box and cannot be perturbed")
            known = {t.lower() for t in TRACKING_TYPES}
            unknown = [c for c in classes if c.lower() not in known]
            if unknown:
                names = ", ".join(t for t in TRACKING_TYPES if t != "DontCare")
                raise ValueError(f"unknown classes {', '.join(unknown)} (known: {names})")
            object.__setattr__(self, "classes", classes)

    @property
    def reach(self) -> float:
        """The farthest (m) a draw can move a box centre (inf for an unclipped gaussian)."""
        if self.dist == "uniform":
            return self.max_trans
        return math.inf if self.clip_sigmas is None else math.sqrt(2.0) * self.clip_sigmas * self.sigma_trans

    def is_target(self, label_type: str) -> bool:
        """Whether rows of this KITTI type are perturbed."""
        if label_type == "DontCare":
            return False
        return self.classes is None or label_type.lower() in {c.lower() for c in self.classes}

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready options for the manifest."""
        d = asdict(self)
        d["classes"] = None if self.classes is None else list(self.classes)
        return d
