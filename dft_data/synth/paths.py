"""Planar paths (lines and circular arcs) along the street grid, and motion along them.

A street grid has roads on the lines ``x = i * block`` and ``y = j * block`` (world frame, metres). A
route is a walk over grid nodes; its path is the route offset sideways by ``offset`` (left positive)
with every 90-degree corner rounded by a circular arc. Motion along a path is a speed profile that
accelerates to a cruise speed, brakes for the curves (lateral acceleration limit) and for stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

_DIRS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)  # headings 0, 90, 180, 270 deg


@dataclass(frozen=True)
class Path:
    """Primitives (K,): start xy (K, 2), start heading (K,), curvature (K,) (1/m, left positive),
    length (K,); ``stops`` are arc lengths (S,) where the mover halts, with dwell times (S,) in seconds."""

    start: NDArray[np.float64]
    heading: NDArray[np.float64]
    curvature: NDArray[np.float64]
    length: NDArray[np.float64]
    stops: NDArray[np.float64]
    dwell: NDArray[np.float64]

    @property
    def total_length(self) -> float:
        return float(self.length.sum())

    def pose_at(self, s: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions (N, 2) and headings (N,) at arc lengths s (N,) (clamped to the path)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.total_length)
        ends = np.cumsum(self.length)
        k = np.minimum(np.searchsorted(ends, s, side="right"), len(ends) - 1)
        u = s - (ends[k] - self.length[k])
        h0, c, p0 = self.heading[k], self.curvature[k], self.start[k]
        h = h0 + c * u
        straight = np.abs(c) < 1e-12
        safe = np.where(straight, 1.0, c)
        dx = np.where(straight, u * np.cos(h0), (np.sin(h) - np.sin(h0)) / safe)
        dy = np.where(straight, u * np.sin(h0), -(np.cos(h) - np.cos(h0)) / safe)
        return p0 + np.column_stack([dx, dy]), h


def grid_route(
    rng: np.random.Generator,
    start_node: tuple[int, int],
    direction: int,
    n_segments: int,
    p_straight: float = 0.5,
) -> list[tuple[int, int]]:
    """A walk of ``n_segments`` grid edges from ``start_node`` heading ``direction`` (0..3 = E N W S),
    going straight with probability ``p_straight`` at each node, else turning left or right."""
    nodes = [start_node]
    d = direction
    for i in range(n_segments):
        if i > 0:
            u = rng.random()
            if u >= p_straight:
                d = (d + (1 if u < p_straight + (1 - p_straight) / 2 else 3)) % 4
        x, y = nodes[-1]
        nodes.append((x + int(_DIRS[d, 0]), y + int(_DIRS[d, 1])))
    return nodes


def route_path(
    nodes: list[tuple[int, int]],
    block: float,
    offset: float,
    radius_left: float,
    radius_right: float,
    start_fraction: float = 0.0,
) -> tuple[Path, NDArray[np.float64]]:
    """The path of a grid route offset sideways (left positive) with rounded corners, starting
    ``start_fraction`` along the first edge. Returns the path and the arc lengths (J,) of its corners
    (the middle of each turn; where straight-through nodes are crossed too)."""
    pts = np.asarray(nodes, dtype=np.float64) * block
    d = np.diff(pts, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.column_stack([-d[:, 1], d[:, 0]])
    heads = np.arctan2(d[:, 1], d[:, 0])
    starts, headings, curvs, lengths, nodes_s = [], [], [], [], []
    pos = pts[0] + offset * n[0] + start_fraction * (pts[1] - pts[0])
    s = 0.0
    for j in range(1, len(pts) - 1):
        turn = float(np.arctan2(np.sin(heads[j] - heads[j - 1]), np.cos(heads[j] - heads[j - 1])))
        if abs(turn) < 1e-9:
            corner = pts[j] + offset * n[j]
            seg = float(np.dot(corner - pos, d[j - 1]))
            if seg > 0:
                starts.append(pos), headings.append(heads[j - 1]), curvs.append(0.0), lengths.append(seg)
                s += seg
                pos = corner
            nodes_s.append(s)
            continue
        corner = pts[j] + offset * n[j - 1] + offset * n[j]
        r = radius_left if turn > 0 else radius_right
        tangent = r * np.tan(abs(turn) / 2)
        entry = corner - tangent * d[j - 1]
        seg = float(np.dot(entry - pos, d[j - 1]))
        if seg > 0:
            starts.append(pos), headings.append(heads[j - 1]), curvs.append(0.0), lengths.append(seg)
            s += seg
        arc = r * abs(turn)
        (
            starts.append(entry),
            headings.append(heads[j - 1]),
            curvs.append(np.sign(turn) / r),
            lengths.append(arc),
        )
        nodes_s.append(s + arc / 2)
        s += arc
        pos = corner + tangent * d[j]
    end = pts[-1] + offset * n[-1]
    seg = float(np.dot(end - pos, d[-1]))
    starts.append(pos), headings.append(heads[-1]), curvs.append(0.0), lengths.append(max(seg, 0.0))
    empty = np.zeros(0)
    path = Path(
        np.asarray(starts), np.asarray(headings), np.asarray(curvs), np.asarray(lengths), empty, empty
    )
    return path, np.asarray(nodes_s)


def with_stops(path: Path, stops: NDArray[np.floating], dwell: NDArray[np.floating]) -> Path:
    """The path with halts at arc lengths ``stops`` (S,) for ``dwell`` (S,) seconds."""
    order = np.argsort(stops)
    return Path(
        path.start,
        path.heading,
        path.curvature,
        path.length,
        np.asarray(stops, dtype=np.float64)[order],
        np.asarray(dwell, dtype=np.float64)[order],
    )


@dataclass(frozen=True)
class Driving:
    """How a mover drives: cruise speeds (m/s) it switches between, their change interval (s),
    acceleration and braking (m/s^2) and the lateral acceleration it accepts in curves."""

    cruise: NDArray[np.float64]
    change_every_s: float
    accel: float
    brake: float
    lateral: float


@numba.njit(cache=True)
def _simulate(
    ends: NDArray[np.float64],
    curv: NDArray[np.float64],
    stops: NDArray[np.float64],
    dwell: NDArray[np.float64],
    cruise: NDArray[np.float64],
    change_every: float,
    accel: float,
    brake: float,
    lateral: float,
    v0: float,
    n_out: int,
    dt_out: float,
    substeps: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    total = ends[-1]
    k_count = ends.shape[0]
    vmax_prim = np.empty(k_count)
    for k in range(k_count):
        vmax_prim[k] = np.sqrt(lateral / abs(curv[k])) if abs(curv[k]) > 1e-12 else 1e9
    s_out = np.empty(n_out)
    v_out = np.empty(n_out)
    dt = dt_out / substeps
    s, v, t = 0.0, v0, 0.0
    next_stop = 0
    waited = 0.0
    for i in range(n_out):
        s_out[i] = s
        v_out[i] = v
        for _ in range(substeps):
            idx = int(t // change_every) if change_every > 0 else 0
            target = cruise[min(idx, cruise.shape[0] - 1)]
            limit = target
            k = 0
            while k < k_count - 1 and ends[k] <= s:
                k += 1
            limit = min(limit, vmax_prim[k])
            # braking for the curves ahead
            start_k = ends[k]
            for j in range(k + 1, k_count):
                dist = start_k - s
                if dist > 60.0:
                    break
                limit = min(limit, np.sqrt(vmax_prim[j] ** 2 + 2.0 * brake * max(dist, 0.0)))
                start_k = ends[j]
            if next_stop < stops.shape[0]:
                dist = stops[next_stop] - s
                if dist <= 0.05:
                    v = 0.0
                    limit = 0.0
                    waited += dt
                    if waited >= dwell[next_stop]:
                        next_stop += 1
                        waited = 0.0
                else:
                    limit = min(limit, np.sqrt(2.0 * brake * max(dist - 0.05, 0.0)))
            if total - s < 1.0:
                limit = 0.0
            if v < limit:
                v = min(v + accel * dt, limit)
            else:
                v = max(v - 2.0 * brake * dt, limit)
            s = min(s + v * dt, total)
            t += dt
    return s_out, v_out


def drive(path: Path, driving: Driving, n_frames: int, dt: float, v0: float) -> tuple[NDArray, NDArray]:
    """Arc lengths (F,) and speeds (F,) at the frame times of a mover on ``path`` (100 Hz integration)."""
    ends = np.cumsum(path.length)
    return _simulate(
        ends,
        path.curvature,
        path.stops,
        path.dwell,
        driving.cruise,
        driving.change_every_s,
        driving.accel,
        driving.brake,
        driving.lateral,
        float(v0),
        int(n_frames),
        float(dt),
        10,
    )
