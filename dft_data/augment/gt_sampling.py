"""The GT-sampling step: paste database objects into both frames of a pair, each with its own motion.

For each sampled object: a box at t-1 (its original box, or that box rotated about the sensor's z axis,
which keeps range and viewing angle), its bottom on the scene's ground, a rigid motion to t (random
ranges per class, or a real consecutive-frame motion of a tracking database), and the box at t through
the pair's ego motion, so "the same place" means the same place in the world. Collisions follow
OpenPCDet's gt_sampling (:func:`accept_sampled`): class group by class group, a candidate whose box
overlaps (rotated BEV intersection > 0) a box of the same frame, one kept from an earlier group or
another candidate of its own group is dropped, never moved. Scene
points inside pasted boxes are removed; pasted points of t-1 get the exact box-transformation flow
``lidar_t_SE3_box_t @ inv(lidar_tm1_SE3_box_tm1) @ p``; pasted objects get fresh track ids, the same in
both frames (and their points that id in ``point_track_id`` when the pair has one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.augment.config import GTSampling
from dft_data.augment.occlusion import near_cells, occlusion_masks, range_cells
from dft_data.flow.pairs import FramePair
from dft_data.geometry import (
    SE3,
    bev_intersection,
    box_poses,
    rot_z,
    transform_boxes,
    wrap_angle,
)
from dft_data.geometry.rect_bins import points_in_boxes_binned, rect_bins
from dft_data.gtdb.database import BOX_COLUMNS, GTDatabase


@numba.njit(cache=True)
def _ground_z_kernel(
    pts: NDArray[np.floating],
    centres: NDArray[np.float64],
    radii: NDArray[np.float64],
    starts: NDArray[np.int64],
    members: NDArray[np.int64],
    q: float,
    min_points: int,
) -> NDArray[np.float64]:
    k = centres.shape[0]
    out = np.full(k, np.nan)
    buf = np.empty(int(np.max(starts[1:] - starts[:-1])) if k else 0)
    for j in range(k):
        cx, cy, r2 = centres[j, 0], centres[j, 1], radii[j] * radii[j]
        c = 0
        for m in range(starts[j], starts[j + 1]):
            i = members[m]
            dx = float(pts[i, 0]) - cx
            dy = float(pts[i, 1]) - cy
            if dx * dx + dy * dy <= r2:
                buf[c] = pts[i, 2]
                c += 1
        if c >= min_points and c > 0:
            s = np.sort(buf[:c])
            out[j] = s[int(q * (c - 1))]
    return out


Bins = tuple[NDArray[np.int64], NDArray[np.int64]]
"""Per object, a superset of the points near it: ``members[starts[j]:starts[j + 1]]`` (``starts``,
``members``), as :func:`dft_data.geometry.rect_bins.rect_bins` gives."""


def disk_bins(
    points: NDArray[np.floating],
    centres: NDArray[np.floating],
    radii: NDArray[np.floating],
    cell: float = 1.0,
) -> Bins:
    """For K disks (``centres`` (K, 2), ``radii`` (K,)), the points (N, >=2) of the BEV grid cells
    (``cell`` m) their bounding squares touch: a superset of the points within each disk."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1, 1)
    return rect_bins(points, c - r, c + r, cell)


def take_bins(bins: Bins, rows: NDArray[np.int64]) -> Bins:
    """The bins of the objects ``rows`` (A,), in that order."""
    starts, members = bins
    counts = starts[rows + 1] - starts[rows]
    new_starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    offset = np.repeat(starts[rows] - new_starts[:-1], counts)
    return new_starts, members[offset + np.arange(int(new_starts[-1]))]


def box_index(
    points: NDArray[np.floating], boxes: NDArray[np.float64], bins: Bins | None = None
) -> NDArray[np.int32]:
    """:func:`dft_data.geometry.points_in_boxes` of points (N, >=3) in boxes (A, 7), each box tested on
    its ``bins`` alone (a superset of the points within its bounding circle; by default the
    :func:`disk_bins` of those circles)."""
    if bins is None:
        bins = disk_bins(points, boxes[:, :2], 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]) + 1e-6)
    return points_in_boxes_binned(points, boxes, *bins)


def ground_heights(
    points: NDArray[np.floating],
    centres: NDArray[np.floating],
    radii: NDArray[np.floating],
    percentile: float = 10.0,
    min_points: int = 20,
    bins: Bins | None = None,
) -> NDArray[np.float64]:
    """Ground height (K,) under K places: the ``percentile`` (lower rank) of z of the points (N, >=3)
    within ``radii`` (K,) of ``centres`` (K, 2) in BEV; NaN where fewer than ``min_points`` points.
    ``bins``: per disk a superset of the points within it (by default its :func:`disk_bins`)."""
    pts = np.asarray(points)
    c = np.ascontiguousarray(np.asarray(centres, dtype=np.float64).reshape(-1, 2))
    r = np.ascontiguousarray(np.asarray(radii, dtype=np.float64).reshape(-1))
    if len(c) == 0:
        return np.zeros(0)
    if bins is None:
        bins = disk_bins(pts, c, r)
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    return _ground_z_kernel(pts, c, r, *bins, float(percentile) / 100.0, int(min_points))


def accept_sampled(
    boxes1: NDArray[np.float64],
    boxes2: NDArray[np.float64],
    scene1: NDArray[np.float64],
    scene2: NDArray[np.float64],
    groups: NDArray[np.integer],
) -> NDArray[np.int64]:
    """Indices of the candidates kept (ascending), by OpenPCDet's gt_sampling collision rule.

    Candidates (K,) have boxes (K, 7) at t-1 and t and a sample group ``groups`` (K,) (non-decreasing:
    one group per class, in the order the groups are sampled). Group by group, a candidate is kept when
    its boxes overlap (BEV intersection > 0, the same test as BEV IoU > 0) no existing box of the same
    frame (the scene's (M1, 7) / (M2, 7) and the candidates kept from earlier groups) and no other
    candidate of its own group; colliding candidates are dropped, all of them, never moved.
    """
    k = len(boxes1)
    g = np.asarray(groups).reshape(-1)
    if len(g) != k or len(boxes2) != k:
        raise ValueError("boxes1, boxes2 and groups must have one row per candidate")
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    if (np.diff(g) < 0).any():
        raise ValueError("candidates must be ordered by sample group")
    ok = np.ones(k, dtype=bool)
    if len(scene1):
        ok &= ~(bev_intersection(boxes1, scene1) > 0).any(axis=1)
    if len(scene2):
        ok &= ~(bev_intersection(boxes2, scene2) > 0).any(axis=1)
    clash = (bev_intersection(boxes1, boxes1) > 0) | (bev_intersection(boxes2, boxes2) > 0)
    np.fill_diagonal(clash, False)
    kept = np.zeros(k, dtype=bool)
    for grp in np.unique(g):
        mine = g == grp
        kept |= mine & ok & ~(clash[:, mine].any(axis=1)) & ~(clash[:, kept].any(axis=1))
    return np.flatnonzero(kept).astype(np.int64)


@numba.njit(cache=True)
def _transform_local(
    local: NDArray[np.float32], owner: NDArray[np.int64], poses: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Box-local points (P, >=3) of boxes ``owner`` (P,) into the lidar frame with ``poses`` (A, 4, 4)."""
    out = np.empty((local.shape[0], 3))
    for i in range(local.shape[0]):
        m = poses[owner[i]]
        x, y, z = float(local[i, 0]), float(local[i, 1]), float(local[i, 2])
        for r in range(3):
            out[i, r] = m[r, 0] * x + m[r, 1] * y + m[r, 2] * z + m[r, 3]
    return out


@numba.njit(cache=True)
def _compact_rows(base: NDArray[Any], keep: NDArray[np.bool_], out: NDArray[Any]) -> None:
    """``out[:count(keep)] = base[keep]`` for rows (N, C); one, three and four columns (flags and ids,
    flow, scans) are copied without an inner loop."""
    c = base.shape[1]
    k = 0
    for i in range(base.shape[0]):
        if keep[i]:
            if c == 4:
                out[k, 0], out[k, 1], out[k, 2], out[k, 3] = base[i, 0], base[i, 1], base[i, 2], base[i, 3]
            elif c == 3:
                out[k, 0], out[k, 1], out[k, 2] = base[i, 0], base[i, 1], base[i, 2]
            elif c == 1:
                out[k, 0] = base[i, 0]
            else:
                for j in range(c):
                    out[k, j] = base[i, j]
            k += 1


def _keep_append(base: NDArray[Any], keep: NDArray[np.bool_], new: NDArray[Any]) -> NDArray[Any]:
    """``concatenate([base[keep], new])`` (base (N, ...), keep (N,)) in one allocation."""
    n = int(np.count_nonzero(keep))
    out = np.empty((n + len(new), *base.shape[1:]), dtype=base.dtype)
    width = int(np.prod(base.shape[1:], dtype=np.int64))
    _compact_rows(base.reshape(len(base), width), keep, out.reshape(len(out), width))
    out[n:] = new
    return out


def _alive(sel: NDArray[np.int64], n: int) -> NDArray[np.bool_]:
    """(n + 1,) True at ``sel``; the last entry (False) answers an index of -1."""
    alive = np.zeros(n + 1, dtype=bool)
    alive[sel] = True
    return alive


@numba.njit(cache=True)
def _outside_kernel(idx: NDArray[np.int32], alive: NDArray[np.bool_]) -> NDArray[np.bool_]:
    out = np.empty(idx.shape[0], dtype=np.bool_)
    for i in range(idx.shape[0]):
        out[i] = not alive[idx[i]]
    return out


def _outside(idx: NDArray[np.int32], sel: NDArray[np.int64], n: int) -> NDArray[np.bool_]:
    """Points whose box index ``idx`` (N,) (into n boxes, -1 none) is not one of the boxes ``sel``."""
    return _outside_kernel(idx, _alive(sel, n))


def _boxes_at_t(b1: NDArray[np.float64], motion: NDArray[np.float64], ego: SE3) -> NDArray[np.float64]:
    """Boxes (K, 7) at t of boxes ``b1`` (K, 7) at t-1 moved by ``motion`` (K, 4) ``dx dy dz dyaw`` in
    their own box frame, then through the ego motion ``lidar_t_SE3_lidar_tm1``."""
    k = len(b1)
    moved = b1.copy()
    moved[:, :3] += np.einsum("kij,kj->ki", rot_z(b1[:, 6]).reshape(k, 3, 3), motion[:, :3])
    moved[:, 6] = wrap_angle(b1[:, 6] + motion[:, 3])
    return transform_boxes(ego, moved) if k else moved


@dataclass(frozen=True)
class _Candidates:
    """K sampled objects: database rows whose points go into frame t-1 / t, classes, sample groups
    (index into the config's groups), source boxes (K, 7) and motion (K, 4) ``dx dy dz dyaw`` in the
    t-1 box frame."""

    entry1: NDArray[np.int64]
    entry2: NDArray[np.int64]
    classes: NDArray[np.str_]
    groups: NDArray[np.int64]
    boxes: NDArray[np.float64]
    motion: NDArray[np.float64]


@dataclass(frozen=True)
class _Placed:
    """Points of A placed candidates: box-local points of t-1 (P1, 4) and their owner (P1,) (0..A-1), those
    points in the lidar frame at t-1 and carried to t (P1, 3), and the frame-t points (P2, 4), (P2,),
    (P2, 3) likewise."""

    local1: NDArray[np.float32]
    own1: NDArray[np.int64]
    p1: NDArray[np.float64]
    p1_at_t: NDArray[np.float64]
    local2: NDArray[np.float32]
    own2: NDArray[np.int64]
    p2: NDArray[np.float64]


@dataclass(frozen=True)
class _Occlusion:
    """Occlusion of the final selection: frame t-1's visibility masks (scene (N1,), placed points (P1,)),
    and frame t's :func:`near_cells` of the scan near the placed points and :func:`range_cells` of the
    placed points."""

    masks1: tuple[NDArray[np.bool_], NDArray[np.bool_]]
    scene2: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]
    pasted2: tuple[NDArray[np.int64], NDArray[np.float64]]


class GTSampler:
    """The GT-sampling step bound to its database: ``sampler(pair, rng) -> pair`` (the input pair is
    never modified). Per-class pools of eligible objects are built once."""

    def __init__(self, config: GTSampling, db: GTDatabase) -> None:
        if config.motion == "database" and db.pairs is None:
            raise ValueError("motion='database' needs a GT database built with --source tracking")
        self.config = config
        self.db = db
        self._offset = db.objects["offset"].to_numpy(dtype=np.int64)
        self._count = db.objects["num_points"].to_numpy(dtype=np.int64)
        self._boxes = db.objects[list(BOX_COLUMNS)].to_numpy(dtype=np.float64)
        self._pools: dict[str, NDArray[np.int64]] = {}
        for cls, _ in config.groups:
            rows = db.select(cls, config.min_points, config.difficulties)
            if config.motion == "database":
                assert db.pairs is not None
                pairs = db.pairs
                ok = np.isin(pairs["entry_tm1"].to_numpy(), rows) & (
                    self._count[pairs["entry_t"].to_numpy()] >= config.min_points
                )
                rows = np.flatnonzero(ok).astype(np.int64)
            self._pools[cls] = rows

    def pool_size(self, cls: str) -> int:
        """Eligible database objects (or pairs, for database motion) of class ``cls``."""
        return len(self._pools.get(cls, ()))

    def wanted(self, pair: FramePair) -> list[int]:
        """Objects drawn per sample group for ``pair``: the group's target minus the objects of its class
        in frame t-1, at most the pool's size and what is left of ``max_objects``, at least 0."""
        out: list[int] = []
        budget = self.config.max_objects
        for cls, target in self.config.groups:
            present = int(np.count_nonzero(pair.classes1 == cls))
            want = max(min(int(target) - present, len(self._pools[cls]), budget), 0)
            out.append(want)
            budget -= want
        return out

    def _draw(self, pair: FramePair, rng: np.random.Generator) -> _Candidates:
        cfg = self.config
        picks: list[NDArray[np.int64]] = []
        classes: list[str] = []
        groups: list[int] = []
        for g, ((cls, _), want) in enumerate(zip(cfg.groups, self.wanted(pair), strict=True)):
            if want == 0:
                continue
            pool = self._pools[cls]
            picks.append(pool[rng.choice(len(pool), size=want, replace=False)])
            classes += [cls] * want
            groups += [g] * want
        rows = np.concatenate(picks) if picks else np.zeros(0, dtype=np.int64)
        k = len(rows)
        if cfg.motion == "database":
            assert self.db.pairs is not None
            p = self.db.pairs
            e1 = p["entry_tm1"].to_numpy(dtype=np.int64)[rows]
            e2 = p["entry_t"].to_numpy(dtype=np.int64)[rows]
            motion = p[["dx", "dy", "dz", "dyaw"]].to_numpy(dtype=np.float64)[rows]
        else:
            e1 = e2 = rows
            ranges = np.array(
                [
                    [cfg.motion_for(c).forward_m, cfg.motion_for(c).lateral_m, cfg.motion_for(c).yaw_deg]
                    for c in classes
                ],
                dtype=np.float64,
            ).reshape(k, 3, 2)
            lo, hi = ranges[..., 0], ranges[..., 1]
            u = lo + rng.random((k, 3)) * (hi - lo)
            motion = np.column_stack([u[:, 0], u[:, 1], np.zeros(k), np.deg2rad(u[:, 2])])
        return _Candidates(
            e1,
            e2,
            np.asarray(classes, dtype=np.str_),
            np.asarray(groups, dtype=np.int64),
            self._boxes[e1].copy(),
            motion,
        )

    def __call__(self, pair: FramePair, rng: np.random.Generator) -> FramePair:
        cfg = self.config
        cand = self._draw(pair, rng)
        k = len(cand.entry1)
        b1 = cand.boxes
        if cfg.placement == "azimuth":
            lo, hi = np.deg2rad(cfg.azimuth_range_deg)
            theta = rng.uniform(lo, hi, size=k)
            b1[:, :3] = np.einsum("kij,kj->ki", rot_z(theta).reshape(k, 3, 3), b1[:, :3])
            b1[:, 6] = wrap_angle(b1[:, 6] + theta)
        ego = pair.lidar_t_SE3_lidar_tm1 or SE3.identity()
        b2 = _boxes_at_t(b1, cand.motion, ego)
        kept = accept_sampled(b1, b2, pair.boxes1, pair.boxes2, cand.groups)
        bins1 = None
        if cfg.ground and len(kept):
            # Ground only changes heights (BEV footprints at t-1 stay); the check runs again on the kept
            # boxes because the ego motion's pitch and roll carry height into frame t's BEV.
            bk = b1[kept]
            half = 0.5 * np.hypot(bk[:, 3], bk[:, 4])
            radii = half + cfg.ground_margin_m
            # One broad phase for the ground disks and the boxes finally kept at t-1 (a subset of these).
            bins1 = disk_bins(pair.points1, bk[:, :2], np.maximum(radii, half + 1e-6))
            g = ground_heights(
                pair.points1, bk[:, :2], radii, cfg.ground_percentile, cfg.ground_min_points, bins1
            )
            found = np.isfinite(g)
            bk[found, 2] = g[found] + 0.5 * bk[found, 5]
            b1[kept] = bk
            b2[kept] = _boxes_at_t(bk, cand.motion[kept], ego)
            again = accept_sampled(b1[kept], b2[kept], pair.boxes1, pair.boxes2, cand.groups[kept])
            kept, bins1 = kept[again], take_bins(bins1, again)
        if len(kept) == 0:
            return pair
        # Pasted boxes do not overlap, so a point lies in at most one: the box index of every scene point
        # once, and the points outside any subset of the boxes from it.
        idx1 = box_index(pair.points1, b1[kept], bins1)
        idx2 = box_index(pair.points2, b2[kept])
        placed = self._place(cand, b1[kept], b2[kept], kept)
        sel = np.arange(len(kept))
        occl = None
        if cfg.occlusion:
            az, el, tol = cfg.range_az_deg, cfg.range_el_deg, cfg.occlusion_tolerance_m
            # Only the scene points near the pasted ones in the range image take part.
            pasted1 = range_cells(placed.p1, az, el)
            near, keys, ranges = near_cells(pair.points1, az, el, placed.p1, pasted1[0])
            box_near = idx1[near]
            # Objects left with fewer than min_points visible points at t-1 are not pasted. Dropping one
            # gives back the scene points its box removed, which may hide another: repeat until stable.
            while len(sel):
                alive = _alive(sel, len(kept))
                masks = occlusion_masks(
                    (keys, ranges), ~alive[box_near], pasted1, placed.own1, alive[placed.own1], az, el, tol
                )
                visible = np.bincount(placed.own1[masks[1]], minlength=len(kept))[sel]
                enough = visible >= max(cfg.min_points, 1)
                if enough.all():
                    break
                sel = sel[enough]
            if len(sel) == 0:
                return pair
            keep1 = _outside(idx1, sel, len(kept))
            keep1[near] = masks[0]
            pasted2 = range_cells(placed.p2, az, el)
            scene2 = near_cells(pair.points2, az, el, placed.p2, pasted2[0])
            occl = _Occlusion((keep1, masks[1]), scene2, pasted2)
        else:
            keep1 = _outside(idx1, sel, len(kept))
        keep2 = _outside(idx2, sel, len(kept))
        return self._paste(pair, cand, b1, b2, kept, sel, placed, keep1, keep2, occl)

    def _place(
        self, cand: _Candidates, b1: NDArray[np.float64], b2: NDArray[np.float64], kept: NDArray[np.int64]
    ) -> _Placed:
        """The points of candidates ``kept`` at their boxes ``b1`` / ``b2`` (A, 7)."""
        local1, own1 = self._gather(cand.entry1[kept])
        local2, own2 = self._gather(cand.entry2[kept])
        pose1, pose2 = box_poses(b1), box_poses(b2)
        return _Placed(
            local1,
            own1,
            _transform_local(local1, own1, pose1),
            _transform_local(local1, own1, pose2),
            local2,
            own2,
            _transform_local(local2, own2, pose2),
        )

    def _gather(self, entries: NDArray[np.int64]) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Concatenated box-local points (P, 4) of database rows ``entries`` and their owner (P,)."""
        counts = self._count[entries]
        if counts.sum() == 0:
            return np.zeros((0, 4), dtype=np.float32), np.zeros(0, dtype=np.int64)
        owner = np.repeat(np.arange(len(entries)), counts)
        starts = np.repeat(self._offset[entries] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
        idx = starts + np.arange(int(counts.sum()))
        return np.asarray(self.db.all_points[idx], dtype=np.float32), owner

    def _paste(
        self,
        pair: FramePair,
        cand: _Candidates,
        b1: NDArray[np.float64],
        b2: NDArray[np.float64],
        kept: NDArray[np.int64],
        sel: NDArray[np.int64],
        placed: _Placed,
        keep1: NDArray[np.bool_],
        keep2: NDArray[np.bool_],
        occl: _Occlusion | None,
    ) -> FramePair:
        """Paste candidates ``kept[sel]`` with boxes ``b1`` / ``b2`` (K, 7) (all candidates) and the points
        ``placed`` of ``kept``; ``keep1`` / ``keep2`` flag the scene points outside the pasted boxes,
        ``occl`` is the occlusion state (or None)."""
        cfg = self.config
        alive = _alive(sel, len(kept))
        vis1, vis2 = alive[placed.own1], alive[placed.own2]
        if occl is not None:
            args = (cfg.range_az_deg, cfg.range_el_deg, cfg.occlusion_tolerance_m)
            keep1, vis1 = occl.masks1
            near, keys, ranges = occl.scene2
            keep_near, vis2 = occlusion_masks(
                (keys, ranges), keep2[near], occl.pasted2, placed.own2, vis2, *args
            )
            keep2[near] = keep_near
        p1, p2 = placed.p1, placed.p2
        kept = kept[sel]
        b1, b2 = b1[kept], b2[kept]
        a = len(kept)
        new1 = np.column_stack([p1[vis1], placed.local1[vis1, 3]]).astype(np.float32)
        new2 = np.column_stack([p2[vis2], placed.local2[vis2, 3]]).astype(np.float32)
        flow_new = (placed.p1_at_t[vis1] - p1[vis1]).astype(np.float32)
        ids = np.concatenate([pair.track_ids1, pair.track_ids2, [-1]])
        fresh = int(ids.max()) + 1 + np.arange(a, dtype=np.int64)
        classes = cand.classes[kept]
        pasted1 = pair.pasted1 if pair.pasted1 is not None else np.zeros(len(pair.boxes1), dtype=bool)
        pasted2 = pair.pasted2 if pair.pasted2 is not None else np.zeros(len(pair.boxes2), dtype=bool)
        point_ids = pair.point_track_id
        if point_ids is not None:
            rank = np.cumsum(alive) - 1  # placed candidate -> its row among the pasted ones
            point_ids = _keep_append(point_ids, keep1, fresh[rank[placed.own1[vis1]]].astype(np.int32))
        return pair.with_(
            points1=_keep_append(pair.points1, keep1, new1),
            point_track_id=point_ids,
            points2=_keep_append(pair.points2, keep2, new2),
            flow=_keep_append(pair.flow, keep1, flow_new),
            valid=_keep_append(pair.valid, keep1, np.ones(len(new1), dtype=bool)),
            boxes1=np.concatenate([pair.boxes1, b1]),
            boxes2=np.concatenate([pair.boxes2, b2]),
            track_ids1=np.concatenate([pair.track_ids1, fresh]),
            track_ids2=np.concatenate([pair.track_ids2, fresh]),
            classes1=np.concatenate([pair.classes1, classes]),
            classes2=np.concatenate([pair.classes2, classes]),
            pasted1=np.concatenate([pasted1, np.ones(a, dtype=bool)]),
            pasted2=np.concatenate([pasted2, np.ones(a, dtype=bool)]),
        )
