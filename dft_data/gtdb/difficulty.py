"""KITTI difficulty levels by the official rules (the object benchmark's devkit).

A level's three thresholds must all hold; an object takes the easiest level it meets:

| level | code | min 2D height (px) | max occlusion | max truncation |
|---|---|---|---|---|
| easy | 0 | 40 | 0 | 0.15 |
| moderate | 1 | 25 | 1 | 0.30 |
| hard | 2 | 25 | 2 | 0.50 |
| unknown | -1 | otherwise | | |

The 2D height is ``y2 - y1`` of the image box (the devkit's ``gt.box.y2 - gt.box.y1``, no +1).
Tracking labels give truncation as the integer level 0/1/2, so there any truncated object is unknown.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

EASY, MODERATE, HARD, UNKNOWN = 0, 1, 2, -1
DIFFICULTY_NAMES = {EASY: "easy", MODERATE: "moderate", HARD: "hard", UNKNOWN: "unknown"}
# (min height px, max occlusion, max truncation) per level, easiest first.
_RULES = ((EASY, 40.0, 0, 0.15), (MODERATE, 25.0, 1, 0.30), (HARD, 25.0, 2, 0.50))


def kitti_difficulty(
    height_px: NDArray[np.floating], occluded: NDArray[np.integer], truncated: NDArray[np.floating]
) -> NDArray[np.int8]:
    """Difficulty codes (N,) int8 (0 easy, 1 moderate, 2 hard, -1 unknown) of objects with 2D box height
    ``height_px`` (N,), occlusion level (N,) and truncation (N,)."""
    h = np.asarray(height_px, dtype=np.float64).reshape(-1)
    occ = np.asarray(occluded, dtype=np.float64).reshape(-1)
    trunc = np.asarray(truncated, dtype=np.float64).reshape(-1)
    if not (h.shape == occ.shape == trunc.shape):
        raise ValueError(
            f"height, occlusion and truncation differ in length: {h.shape} {occ.shape} {trunc.shape}"
        )
    out = np.full(h.shape, UNKNOWN, dtype=np.int8)
    for level, min_h, max_occ, max_trunc in reversed(_RULES):
        ok = (h >= min_h) & (occ <= max_occ) & (trunc <= max_trunc)
        out[ok] = level
    return out
