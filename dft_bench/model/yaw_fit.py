"""Refitting a detected car's heading to its points: the yaw, within a window around the network's, at
which a rectangle fits the box's points best.

The criterion is the closeness of search-based L-shape fitting (Zhang et al., "Efficient L-shape fitting
for vehicle detection using laser scanners", IV 2017): for a candidate yaw the box's points are projected
on its two axes; each point's distance to the nearer edge of the points' extent along either axis, clipped
below at ``d0``, adds ``1 / distance``. A lidar sees one or two sides of a car, and their points lie on
the rectangle's edges only at the right heading. The search keeps the network's direction (a window of
+-``window_deg`` about its yaw), its centre and its size; only boxes holding enough points above their
bottom (the ground under the wheels would pull the fit) are refit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import points_in_boxes, wrap_angle

#: Degrees between the candidate yaws of the search.
STEP_DEG = 1.0
#: Closeness floor d0 (m): points nearer an edge than this count as on it (about a lidar's range noise).
CLOSENESS_FLOOR_M = 0.05
#: Metres each side of the box is grown to gather its points (detected boxes are off by a few decimetres).
GATHER_MARGIN_M = 0.2
#: Points lower than this above the box's bottom are left out (the ground under the car).
GROUND_CLEARANCE_M = 0.3


def closeness(xy: NDArray[np.float64], yaws: NDArray[np.float64], d0: float = CLOSENESS_FLOOR_M) -> NDArray:
    """The closeness criterion (K,) of points (P, 2) for each candidate yaw (K,) (higher: a better fit)."""
    c, s = np.cos(yaws), np.sin(yaws)
    a = xy[:, :1] * c + xy[:, 1:] * s  # (P, K) along the candidate's length axis
    b = -xy[:, :1] * s + xy[:, 1:] * c  # (P, K) along its width axis
    da = np.minimum(a.max(axis=0) - a, a - a.min(axis=0))
    db = np.minimum(b.max(axis=0) - b, b - b.min(axis=0))
    return (1.0 / np.maximum(np.minimum(da, db), d0)).sum(axis=0)


def fit_yaws(
    points: NDArray[np.floating],
    boxes: NDArray[np.float64],
    window_deg: float,
    min_points: int,
) -> NDArray[np.float64]:
    """Yaws (M,) of lidar boxes (M, 7) refit to the points (N, >=3) of the same frame: the best candidate
    within +-``window_deg`` of each box's yaw (steps of :data:`STEP_DEG`), or the box's own yaw when it
    holds fewer than ``min_points`` points above :data:`GROUND_CLEARANCE_M`. Ties keep the candidate
    nearest the box's yaw."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    yaws = boxes[:, 6].copy()
    if len(boxes) == 0 or window_deg <= 0:
        return yaws
    pts = np.asarray(points)[:, :3]
    inside = points_in_boxes(pts, boxes, margin=GATHER_MARGIN_M)
    offsets = np.deg2rad(np.arange(-window_deg, window_deg + 0.5 * STEP_DEG, STEP_DEG))
    offsets = offsets[np.argsort(np.abs(offsets), kind="stable")]  # argmax takes the first: the nearest
    for j in range(len(boxes)):
        p = pts[inside == j].astype(np.float64)
        p = p[p[:, 2] >= boxes[j, 2] - boxes[j, 5] / 2 + GROUND_CLEARANCE_M]
        if len(p) < min_points:
            continue
        cand = boxes[j, 6] + offsets
        yaws[j] = wrap_angle(cand[int(np.argmax(closeness(p[:, :2] - boxes[j, :2], cand)))])
    return yaws
