"""Actors of a synthetic sequence: the ego vehicle, moving cars, parked cars, pedestrians and cyclists.

Every actor is rigid and rotates about z only: its pose is ``world_from_box`` (F, 4, 4) with the box's
gravity centre on the ground height plus half its height, so the box-transformation label between two
frames is exact. Actors never overlap each other, the ego or the static props (checked in BEV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import bev_iou, rot_z
from dft_data.synth.config import SynthConfig
from dft_data.synth.counts import Counts
from dft_data.synth.paths import Driving, drive, grid_route, route_path, with_stops
from dft_data.synth.scene import (
    BUILDING_SETBACK,
    CYCLE_OFFSET,
    JUNCTION_CLEAR,
    LANE_OFFSET,
    PARKING_OFFSET,
    Ground,
)
from dft_data.synth.shapes import Mesh, object_mesh

EGO_DIMS = (4.5, 1.8, 1.6)
_MARGIN = 0.25  # clearance (m) kept between actors' boxes


@dataclass(frozen=True)
class Agent:
    """One labelled actor. ``world_from_box`` (F, 4, 4); ``present`` (F,) bool (False: not in the world);
    ``mesh`` in the box frame; ``reflectance`` its surface's base reflectance."""

    track_id: int
    kind: str
    dims: tuple[float, float, float]  # l, w, h
    world_from_box: NDArray[np.float64]
    present: NDArray[np.bool_]
    mesh: Mesh
    reflectance: float

    def world_boxes(self) -> NDArray[np.float64]:
        """Boxes (F, 7) in the world frame (yaw from the rotation)."""
        p = self.world_from_box
        yaw = np.arctan2(p[:, 1, 0], p[:, 0, 0])
        f = len(p)
        return np.column_stack([p[:, :3, 3], np.tile(self.dims, (f, 1)), yaw])


def poses_from_path(
    xy: NDArray[np.float64], heading: NDArray[np.float64], z: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``world_from_box`` (F, 4, 4) of positions (F, 2), headings (F,) and heights (F,)."""
    m = np.tile(np.eye(4), (len(xy), 1, 1))
    m[:, :3, :3] = rot_z(heading)
    m[:, :2, 3] = xy
    m[:, 2, 3] = z
    return m


def _boxes(
    xy: NDArray, heading: NDArray, z: NDArray, dims: tuple[float, float, float]
) -> NDArray[np.float64]:
    f = len(xy)
    return np.column_stack([xy, z, np.tile(dims, (f, 1)), heading])


class Occupancy:
    """BEV boxes already taken: per-frame actor boxes and static footprints."""

    def __init__(self, static: NDArray[np.float64]) -> None:
        self.dynamic: list[NDArray[np.float64]] = []  # each (F, 7)
        self.static = static[static[:, 3] > 0] if len(static) else np.zeros((0, 7))

    def conflicts(self, boxes: NDArray[np.float64], skip: int | None = None) -> bool:
        """Whether boxes (F, 7) of a candidate come within the margin of anything taken (but the actor
        added as number ``skip``)."""
        grown = boxes.copy()
        grown[:, 3:5] += 2 * _MARGIN
        r = 0.5 * np.hypot(grown[:, 3], grown[:, 4])
        if len(self.static):
            sr = 0.5 * np.hypot(self.static[:, 3], self.static[:, 4])
            d = np.linalg.norm(grown[:, None, :2] - self.static[None, :, :2], axis=-1)
            near = np.nonzero((d < r[:, None] + sr[None]).any(axis=0))[0]
            if len(near) and (bev_iou(grown, self.static[near]) > 0).any():
                return True
        dynamic = [b for k, b in enumerate(self.dynamic) if k != skip]
        if dynamic:
            a = np.stack(dynamic)  # (K, F, 7)
            ar = 0.5 * np.hypot(a[..., 3], a[..., 4])
            d = np.linalg.norm(a[..., :2] - grown[None, :, :2], axis=-1)
            k_idx, f_idx = np.nonzero(d < ar + r[None])
            for lo in range(0, len(k_idx), 256):
                kk, ff = k_idx[lo : lo + 256], f_idx[lo : lo + 256]
                iou = bev_iou(grown[ff], a[kk, ff])
                if (np.diagonal(iou) > 0).any():
                    return True
        return False

    def add(self, boxes: NDArray[np.float64]) -> int:
        """Take boxes (F, 7); returns their number."""
        self.dynamic.append(boxes)
        return len(self.dynamic) - 1


@dataclass(frozen=True)
class EgoDrive:
    """The ego's planar drive: lidar positions (F, 2) and headings (F,) in the world, its route nodes."""

    xy: NDArray[np.float64]
    heading: NDArray[np.float64]
    nodes: list[tuple[int, int]]

    def lidar_poses(self, ground: Ground, mount_height: float) -> NDArray[np.float64]:
        """``world_from_lidar`` (F, 4, 4): the lidar ``mount_height`` above the ground, rotating about z."""
        return poses_from_path(self.xy, self.heading, ground.height(self.xy) + mount_height)

    def vehicle_boxes(self, ground: Ground) -> NDArray[np.float64]:
        """The ego vehicle's boxes (F, 7) on the ground (for keeping actors off it)."""
        return _boxes(self.xy, self.heading, ground.height(self.xy) + EGO_DIMS[2] / 2, EGO_DIMS)


def _segments_needed(max_speed: float, config: SynthConfig) -> int:
    return int(np.ceil((max_speed * config.n_frames * config.dt + 40.0) / config.block_m)) + 2


def _stops_at_corners(
    rng: np.random.Generator, corners: NDArray[np.float64], p: float, before: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Halts ``before`` metres ahead of a share ``p`` of the corners, and their dwell times (1-5 s)."""
    keep = rng.random(len(corners)) < p
    stops = np.maximum(corners[keep] - before, 0.5)
    return stops, rng.uniform(1.0, 5.0, len(stops))


def heading_wobble(rng: np.random.Generator, n_frames: int, dt: float, amplitude_deg: float) -> NDArray:
    """Small heading oscillation (F,) in radians about the path's heading (lane keeping, a walker's sway):
    two sinusoids with periods of 1.5-6 s and random phases."""
    t = np.arange(n_frames) * dt
    periods = rng.uniform(1.5, 6.0, 2)
    phases = rng.uniform(0.0, 2 * np.pi, 2)
    weights = rng.uniform(0.3, 1.0, 2)
    w = (weights[:, None] * np.sin(2 * np.pi * t[None] / periods[:, None] + phases[:, None])).sum(0)
    return np.deg2rad(amplitude_deg) * w / weights.sum()


# Share of junctions a mover goes straight through (cars mostly keep their road: KITTI's cars turn in few
# frames, car yaw change p90 0.72 deg a frame on AB3DMOT's val split).
_P_STRAIGHT = {"Car": 0.85}
_WOBBLE_DEG = {"Car": 0.4, "Van": 0.4, "Cyclist": 2.0, "Pedestrian": 4.0}


def ego_drive(rng: np.random.Generator, config: SynthConfig) -> EgoDrive:
    """The ego drives the street grid from near the origin on the right lane, stopping at some junctions;
    one drive in four the ego stands still (as in some KITTI sequences). Planar: see
    :meth:`EgoDrive.lidar_poses`."""
    standing = rng.random() < 0.25
    top = config.ego_max_speed_mps
    cruise = np.zeros(8) if standing else rng.uniform(0.25, 0.8, 8) * top
    driving = Driving(cruise, rng.uniform(4.0, 8.0), rng.uniform(1.5, 2.5), rng.uniform(2.5, 3.5), 2.5)
    nodes = grid_route(rng, (0, 0), int(rng.integers(4)), _segments_needed(top, config))
    path, corners = route_path(nodes, config.block_m, -LANE_OFFSET, 11.0, 7.0, start_fraction=0.3)
    path = with_stops(path, *_stops_at_corners(rng, corners, 0.3, 14.0))
    s, _ = drive(path, driving, config.n_frames, config.dt, float(cruise[0]) * rng.uniform(0.3, 1.0))
    xy, heading = path.pose_at(s)
    return EgoDrive(xy, heading + heading_wobble(rng, config.n_frames, config.dt, 0.2), nodes)


_KIND_DIMS = {
    "Car": ((3.6, 4.8), (1.55, 1.85), (1.40, 1.65)),
    "Van": ((4.6, 5.4), (1.85, 2.05), (1.90, 2.30)),
    "Pedestrian": ((0.50, 0.95), (0.50, 0.75), (1.55, 1.90)),
    "Cyclist": ((1.60, 1.85), (0.50, 0.75), (1.60, 1.85)),
}
_KIND_REFLECTANCE = {
    "Car": (0.08, 0.55),
    "Van": (0.15, 0.6),
    "Pedestrian": (0.2, 0.45),
    "Cyclist": (0.2, 0.45),
}


def _dims(rng: np.random.Generator, kind: str) -> tuple[float, float, float]:
    (l0, l1), (w0, w1), (h0, h1) = _KIND_DIMS[kind]
    return (
        round(float(rng.uniform(l0, l1)), 2),
        round(float(rng.uniform(w0, w1)), 2),
        round(float(rng.uniform(h0, h1)), 2),
    )


def _near_node(rng: np.random.Generator, ego: EgoDrive, config: SynthConfig) -> tuple[tuple[int, int], int]:
    """A grid node and a direction (0..3 = E N W S) where the ego is at a random frame: mostly the node
    nearest the ego and the ego's heading (so the actor is on the ego's road, in view), else a
    neighbouring node and any direction."""
    f = int(rng.integers(config.n_frames))
    p = np.round(ego.xy[f] / config.block_m).astype(np.int64)
    ego_dir = int(np.round(ego.heading[f] / (np.pi / 2))) % 4
    if rng.random() < 0.7:
        return (int(p[0]), int(p[1])), (ego_dir + 2 * int(rng.integers(2))) % 4
    return (int(p[0] + rng.integers(-1, 2)), int(p[1] + rng.integers(-1, 2))), int(rng.integers(4))


def _ego_road_spot(
    rng: np.random.Generator, ego: EgoDrive, config: SynthConfig
) -> tuple[tuple[int, int], int, float]:
    """A grid node, a direction (0..3 = E N W S) and a fraction along the first edge that put an actor on
    the ego's road 10 m behind to 60 m ahead of where the ego is at a random frame, going the ego's way or
    the other."""
    f = int(rng.integers(config.n_frames))
    ego_dir = int(np.round(ego.heading[f] / (np.pi / 2))) % 4
    d = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])[ego_dir]
    along = float(np.dot(ego.xy[f], d)) / config.block_m + float(rng.uniform(-10.0, 60.0)) / config.block_m
    side = np.round(ego.xy[f] / config.block_m).astype(np.int64) * (1 - np.abs(d))  # the road's grid line
    if rng.random() < 0.5:
        k = int(np.floor(along))
        node = side + k * d
        return (int(node[0]), int(node[1])), ego_dir, along - k
    k = int(np.ceil(along))
    node = side + k * d
    return (int(node[0]), int(node[1])), (ego_dir + 2) % 4, k - along


@dataclass(frozen=True)
class _Candidate:
    """A planar actor: positions (F, 2) and headings (F,); its heights follow the ground once chosen."""

    kind: str
    dims: tuple[float, float, float]
    xy: NDArray[np.float64]
    heading: NDArray[np.float64]

    @property
    def boxes(self) -> NDArray[np.float64]:
        """Boxes (F, 7) for the BEV overlap tests (z is not used there)."""
        return _boxes(self.xy, self.heading, np.zeros(len(self.xy)), self.dims)

    def poses(self, ground: Ground) -> NDArray[np.float64]:
        """``world_from_box`` (F, 4, 4), the box's gravity centre half its height above the ground."""
        return poses_from_path(self.xy, self.heading, ground.height(self.xy) + self.dims[2] / 2)


def _moving(
    rng: np.random.Generator, config: SynthConfig, ego: EgoDrive, kind: str, forced_turn: bool
) -> _Candidate:
    dims = _dims(rng, kind)
    if kind == "Pedestrian":
        offset = float(rng.choice([-1.0, 1.0]) * rng.uniform(6.2, 7.8))
        radii = (1.0, 1.0)
        cruise = np.zeros(4) if rng.random() < 0.15 else rng.uniform(0.7, 1.7, 4)
        driving = Driving(cruise, rng.uniform(3.0, 8.0), rng.uniform(0.5, 1.0), 1.0, 1.2)
        p_stop = 0.2
    elif kind == "Cyclist":
        offset, radii = -CYCLE_OFFSET, (9.0, 5.0)
        driving = Driving(rng.uniform(2.5, 6.5, 4), rng.uniform(4.0, 8.0), rng.uniform(0.8, 1.5), 2.0, 2.0)
        p_stop = 0.2
    else:
        offset, radii = -LANE_OFFSET, (float(rng.uniform(10.0, 12.0)), float(rng.uniform(6.0, 8.0)))
        driving = Driving(
            rng.uniform(5.0, 14.0, 6),
            rng.uniform(3.0, 7.0),
            rng.uniform(1.5, 3.0),
            rng.uniform(2.5, 4.0),
            rng.uniform(2.5, 3.5),
        )
        p_stop = 0.25
    top = float(driving.cruise.max())
    if forced_turn:
        # approach the ego's next junction from a cross street and turn there
        junction = ego.nodes[1]
        ego_dir = np.subtract(ego.nodes[1], ego.nodes[0])
        cross = np.array([-ego_dir[1], ego_dir[0]]) * rng.choice([-1, 1])
        start = (junction[0] - int(cross[0]), junction[1] - int(cross[1]))
        direction = int(np.argmax([np.dot(cross, d) for d in ([1, 0], [0, 1], [-1, 0], [0, -1])]))
        nodes = [start, junction]
        nodes += grid_route(
            rng, junction, (direction + int(rng.choice([1, 3]))) % 4, _segments_needed(top, config)
        )[1:]
        start_fraction = 1.0 - rng.uniform(8.0, 22.0) / config.block_m
        v0 = float(driving.cruise[0]) * rng.uniform(0.4, 0.8)
        p_stop = 0.0
    else:
        if rng.random() < 0.5:
            node, direction, start_fraction = _ego_road_spot(rng, ego, config)
        else:
            node, direction = _near_node(rng, ego, config)
            start_fraction = float(rng.uniform(0.0, 0.6))
        nodes = grid_route(rng, node, direction, _segments_needed(top, config), _P_STRAIGHT.get(kind, 0.5))
        v0 = float(driving.cruise[0]) * rng.uniform(0.0, 1.0)
    path, corners = route_path(nodes, config.block_m, offset, radii[0], radii[1], start_fraction)
    path = with_stops(path, *_stops_at_corners(rng, corners, p_stop, 3.0 if kind == "Pedestrian" else 12.0))
    s, _ = drive(path, driving, config.n_frames, config.dt, v0)
    xy, heading = path.pose_at(s)
    heading = heading + heading_wobble(rng, config.n_frames, config.dt, _WOBBLE_DEG[kind])
    return _Candidate(kind, dims, xy, heading)


def _parked(rng: np.random.Generator, config: SynthConfig, ego: EgoDrive) -> _Candidate:
    kind = "Van" if rng.random() < 0.2 else "Car"
    dims = _dims(rng, kind)
    if rng.random() < 0.5:
        node_ij, direction, fraction = _ego_road_spot(rng, ego, config)
        u = float(np.clip(fraction * config.block_m, JUNCTION_CLEAR, config.block_m - JUNCTION_CLEAR))
    else:
        node_ij, direction = _near_node(rng, ego, config)
        u = rng.uniform(JUNCTION_CLEAR, config.block_m - JUNCTION_CLEAR)
    node = np.array(node_ij, dtype=np.float64) * config.block_m
    d = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])[direction]
    side = float(rng.choice([-1.0, 1.0]))
    n = np.array([-d[1], d[0]]) * side
    xy = node + d * u + n * (PARKING_OFFSET + rng.uniform(-0.15, 0.15))
    heading = float(np.arctan2(d[1], d[0])) + (np.pi if (side > 0) == (rng.random() < 0.85) else 0.0)
    heading += rng.normal(0.0, 0.03)
    f = config.n_frames
    xy_f = np.tile(xy, (f, 1))
    h_f = np.full(f, heading)
    return _Candidate(kind, dims, xy_f, h_f)


# Labelled BEV ranges (m) of KITTI's val labels (AB3DMOT's split) per class: the quantiles at 0, 5, ...,
# 100 % of a piecewise-linear CDF that the placement of a sequence's actors aims at
# (:func:`_placement_score`).
# fmt: off
_RANGE_QUANTILES = {
    "Car": (2.3, 5.0, 8.9, 12.5, 15.3, 18.0, 20.8, 22.7, 24.5, 26.5, 28.1,
            29.2, 31.4, 33.4, 36.2, 38.0, 41.7, 45.2, 49.3, 59.8, 81.9),
    "Pedestrian": (2.5, 6.6, 7.6, 8.3, 9.0, 9.7, 10.3, 11.0, 11.8, 12.7, 13.6,
                   14.7, 15.9, 17.1, 18.3, 19.8, 21.3, 23.2, 25.4, 30.2, 72.4),
    "Cyclist": (2.4, 6.8, 9.4, 10.5, 12.0, 13.1, 14.3, 15.6, 17.1, 18.8, 20.5,
                21.4, 21.5, 21.5, 21.6, 22.4, 24.3, 27.4, 31.1, 36.2, 61.7),
}
# fmt: on
# Candidates per actor: at least the first number, and a class's few actors share the second (a sequence
# with one cyclist tries 192 for it: its one track must carry the class's range distribution).
_TRIES = {"Car": (30, 180), "Parked": (30, 60), "Pedestrian": (64, 384), "Cyclist": (64, 192)}
_RETRIES = {"Pedestrian": (32, 192), "Cyclist": (32, 96)}  # the same for the second pass
_HALF_FOV = np.deg2rad(40.0)  # the camera's horizontal half field of view
_BLOCK_INSIDE = BUILDING_SETBACK + 1.5  # a sight line this far (m) from every road meets a building
_SIGHT_STEPS = np.linspace(0.05, 0.95, 12)


def seen_ranges(boxes: NDArray[np.float64], ego: EgoDrive, config: SynthConfig) -> NDArray[np.float64]:
    """BEV ranges (m) from the ego of boxes (F, 7) at the frames where the centre is in the camera's view,
    within the labelled range and not behind a block's buildings (no point of the sight line deeper than
    :data:`_BLOCK_INSIDE` inside a block): roughly what the labeller labels (occlusion by actors aside)."""
    d = boxes[:, :2] - ego.xy
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    x, y = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    r = np.hypot(x, y)
    seen = (x > 1.0) & (np.abs(np.arctan2(y, x)) < _HALF_FOV) & (r < config.dontcare_range_m)
    sight = ego.xy[:, None] + _SIGHT_STEPS[None, :, None] * d[:, None]  # (F, S, 2)
    off = np.abs(sight - np.round(sight / config.block_m) * config.block_m).min(axis=-1)
    return r[seen & ~(off > _BLOCK_INSIDE).any(axis=1)]


def cdf_misfit(sample: NDArray[np.float64], quantiles: tuple[float, ...]) -> float:
    """How far the empirical CDF of a sample (N,) is from the CDF through ``quantiles`` (values at equally
    spaced probabilities from 0 to 1), compared at the inner quantiles: the largest plus the mean absolute
    difference (the mean rewards improvements away from the worst point; 2.0 for an empty sample)."""
    if len(sample) == 0:
        return 2.0
    q = np.asarray(quantiles[1:-1])
    p = np.linspace(0.0, 1.0, len(quantiles))[1:-1]
    diff = np.abs(np.searchsorted(np.sort(sample), q, side="right") / len(sample) - p)
    return float(diff.max() + diff.mean())


def _placement_score(
    taken: list[NDArray[np.float64]], ranges: NDArray[np.float64], kind: str, n_frames: int
) -> float:
    """Lower is better: the :func:`cdf_misfit` of the class's in-view ranges with a candidate's ``ranges``
    added, plus 0.5 for a candidate in view in under 20 % of the frames."""
    misfit = cdf_misfit(np.concatenate([*taken, ranges]), _RANGE_QUANTILES[kind])
    return misfit + (0.5 if len(ranges) < 0.2 * n_frames else 0.0)


@dataclass
class _Slot:
    """An actor being placed: what is wanted, the candidate chosen, its in-view ranges and score, and its
    number in the occupancy."""

    kind: str
    forced: bool
    candidate: _Candidate
    ranges: NDArray[np.float64]
    score: float
    occupancy_index: int


def _choose(
    rng: np.random.Generator,
    config: SynthConfig,
    ego: EgoDrive,
    occupancy: Occupancy,
    kind: str,
    forced: bool,
    taken: dict[str, list[NDArray[np.float64]]],
    tries: int,
    incumbent: _Slot | None = None,
) -> tuple[float, _Candidate, NDArray[np.float64]] | None:
    """The best non-overlapping of ``tries`` candidates (score, candidate, in-view ranges), or the
    incumbent's when none beats it. Unscored actors (turners, vans) take the first that fits."""
    best = (incumbent.score, incumbent.candidate, incumbent.ranges) if incumbent is not None else None
    skip = incumbent.occupancy_index if incumbent is not None else None
    for _ in range(tries):
        c = _parked(rng, config, ego) if kind == "Parked" else _moving(rng, config, ego, kind, forced)
        scored = not forced and c.kind in taken
        r = seen_ranges(c.boxes, ego, config)
        score = _placement_score(taken[c.kind], r, c.kind, config.n_frames) if scored else 0.0
        if (best is not None and score >= best[0]) or occupancy.conflicts(c.boxes, skip):
            continue
        best = (score, c, r)
        if not scored:
            break
    return best


def _tries(rule: tuple[int, int], n: int) -> int:
    """Candidates per actor of a class with ``n`` actors: ``rule`` = (at least, shared by the class)."""
    return max(rule[0], rule[1] // max(n, 1))


def sample_agents(
    rng: np.random.Generator,
    config: SynthConfig,
    ground: Ground,
    ego: EgoDrive,
    static_footprints: NDArray,
    counts: Counts,
) -> list[Agent]:
    """All ``counts`` actors of a sequence, ids by distance to the ego at frame 0 (nearest first). The first
    ``n_turning_cars`` moving cars turn at the ego's next junction (yaw rates of 30-60 deg/s). Every other
    car, pedestrian and cyclist is, of :data:`_TRIES` non-overlapping candidates, the one that brings its
    class's in-view ranges nearest KITTI's (:data:`_RANGE_QUANTILES`); a second pass offers each
    pedestrian and cyclist :data:`_RETRIES` more candidates with all the others known."""
    occupancy = Occupancy(static_footprints)
    occupancy.add(ego.vehicle_boxes(ground))
    wanted = (
        [("Car", i < config.n_turning_cars) for i in range(counts.moving_cars)]
        + [("Parked", False)] * counts.parked_cars
        + [("Pedestrian", False)] * counts.pedestrians
        + [("Cyclist", False)] * counts.cyclists
    )
    slots: list[_Slot] = []

    def taken(but: _Slot | None = None) -> dict[str, list[NDArray[np.float64]]]:
        out: dict[str, list[NDArray[np.float64]]] = {k: [] for k in _RANGE_QUANTILES}
        for s in slots:
            if s is not but and s.candidate.kind in out:
                out[s.candidate.kind].append(s.ranges)
        return out

    n_kind = {k: sum(w == k for w, _ in wanted) for k in _TRIES}
    for kind, forced in wanted:
        tries = 30 if forced else _tries(_TRIES[kind], n_kind[kind])
        best = _choose(rng, config, ego, occupancy, kind, forced, taken(), tries)
        if best is not None:
            slots.append(_Slot(kind, forced, best[1], best[2], best[0], occupancy.add(best[1].boxes)))
    for slot in slots:
        if slot.kind not in _RETRIES:
            continue
        others = taken(but=slot)
        slot.score = _placement_score(others[slot.candidate.kind], slot.ranges, slot.kind, config.n_frames)
        tries = _tries(_RETRIES[slot.kind], n_kind[slot.kind])
        best = _choose(rng, config, ego, occupancy, slot.kind, False, others, tries, slot)
        if best is not None and best[1] is not slot.candidate:
            slot.score, slot.candidate, slot.ranges = best
            occupancy.dynamic[slot.occupancy_index] = best[1].boxes
    accepted = [s.candidate for s in slots]
    ego_xy = ego.xy[0]
    order = np.argsort([np.linalg.norm(c.xy[0] - ego_xy) for c in accepted], kind="stable")
    agents = []
    for track_id, i in enumerate(order):
        c = accepted[i]
        lo, hi = _KIND_REFLECTANCE[c.kind]
        agents.append(
            Agent(
                track_id,
                c.kind,
                c.dims,
                c.poses(ground),
                np.ones(config.n_frames, dtype=bool),
                object_mesh(c.kind, *c.dims, inset=config.noise_clip_m),
                float(rng.uniform(lo, hi)),
            )
        )
    return agents
