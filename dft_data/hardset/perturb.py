"""Pure functions of a hard set: draw per-object perturbations, keep boxes apart in BEV, move the points.

A perturbation is ``(dx, dy, dyaw)``: a translation of the box centre in the lidar x-y plane (m) and a yaw
about the box's own centre (rad). Boxes are (M, 7) lidar boxes, points (N, 4) float32 velodyne records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.geometry import bev_intersection, box_motions, grow_boxes, points_in_boxes, wrap_angle
from dft_data.hardset.config import HardsetConfig
from dft_data.hardset.grid import near_indices


def _truncated_normal(rng: np.random.Generator, n: int, clip: float | None) -> NDArray[np.float64]:
    """(n, 3) standard normals; with ``clip``, every value beyond ``clip`` is redrawn until it is within."""
    z = rng.standard_normal((n, 3))
    if clip is None:
        return z
    bad = np.abs(z) > clip
    while bad.any():
        z[bad] = rng.standard_normal(int(bad.sum()))
        bad = np.abs(z) > clip
    return z


def draw_perturbations(rng: np.random.Generator, n: int, config: HardsetConfig) -> NDArray[np.float64]:
    """Draw n perturbations (n, 3) ``dx, dy`` (m, lidar frame) and ``dyaw`` (rad) from ``config.dist``."""
    if config.dist == "uniform":
        u = rng.random((n, 4))
        dist = u[:, 0] * config.max_trans
        theta = u[:, 1] * (2.0 * np.pi)
        sign = np.where(u[:, 3] < 0.5, -1.0, 1.0)
        dyaw = sign * u[:, 2] * np.radians(config.max_yaw_deg)
        return np.column_stack([dist * np.cos(theta), dist * np.sin(theta), dyaw])
    z = _truncated_normal(rng, n, config.clip_sigmas)
    return z * np.array([config.sigma_trans, config.sigma_trans, np.radians(config.sigma_yaw_deg)])


def perturb_boxes(boxes: NDArray[np.floating], perturbations: NDArray[np.floating]) -> NDArray[np.float64]:
    """Boxes (M, 7) moved by perturbations (M, 3): centre + (dx, dy, 0), yaw + dyaw (wrapped)."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    p = np.asarray(perturbations, dtype=np.float64).reshape(-1, 3)
    b[:, 0] += p[:, 0]
    b[:, 1] += p[:, 1]
    b[:, 6] = wrap_angle(b[:, 6] + p[:, 2])
    return b


@dataclass(frozen=True)
class FramePerturbation:
    """The outcome for one frame's boxes (M, 7).

    perturbations: (M, 3) ``dx, dy, dyaw`` applied (zeros for non-targets); boxes: (M, 7) the moved boxes;
    redraws: draws beyond each target's first; halvings: times a draw was halved;
    reduced: (M,) targets whose applied perturbation is a halved draw; unmoved: (M,) targets that
    found no free pose and kept their original one.
    """

    perturbations: NDArray[np.float64]
    boxes: NDArray[np.float64]
    redraws: int
    halvings: int
    reduced: NDArray[np.bool_]
    unmoved: NDArray[np.bool_]


def perturb_frame(
    boxes: NDArray[np.floating], targets: NDArray[np.bool_], rng: np.random.Generator, config: HardsetConfig
) -> FramePerturbation:
    """Perturb the targets among one frame's boxes (M, 7) so that no pair overlaps in BEV that did not before.

    Targets are placed one after another in row order. A candidate pose is checked against every other
    box as it stands (moved targets at their new pose, the rest at their original one), so each pair is
    checked once with both final poses and the original pose of an unplaced target is always free.
    Pairs that already overlapped in the input are exempt.
    """
    b = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    targets = np.asarray(targets, dtype=bool)
    m = len(b)
    pert = np.zeros((m, 3))
    reduced = np.zeros(m, dtype=bool)
    unmoved = np.zeros(m, dtype=bool)
    idx = np.flatnonzero(targets)
    if len(idx) == 0:
        return FramePerturbation(pert, b.copy(), 0, 0, reduced, unmoved)
    radius = 0.5 * np.hypot(b[:, 3], b[:, 4])  # BEV bounding circles: disjoint circles, disjoint boxes
    reach = radius[:, None] + radius[None, :]
    dist = np.hypot(b[:, None, 0] - b[None, :, 0], b[:, None, 1] - b[None, :, 1])
    touching = dist <= reach
    np.fill_diagonal(touching, False)
    overlapping = touching & (bev_intersection(b, b) > 0.0) if touching.any() else touching
    current = b.copy()
    first = draw_perturbations(rng, len(idx), config)
    # A target whose circle stays clear of every checked box's, however far both move, fits at once.
    checked_pairs = ~overlapping
    np.fill_diagonal(checked_pairs, False)
    isolated = ~np.any(checked_pairs & (dist <= reach + 2 * config.reach), axis=1)
    alone = isolated[idx]
    pert[idx[alone]] = first[alone]
    current[idx[alone]] = perturb_boxes(b[idx[alone]], first[alone])
    redraws = 0
    halvings = 0
    for k in np.flatnonzero(~alone):
        i = int(idx[k])
        checked = checked_pairs[i]

        def fits(p: NDArray[np.float64], i: int = i, checked: NDArray[np.bool_] = checked) -> bool:
            cand = perturb_boxes(b[i], p)
            near = checked & (
                np.hypot(current[:, 0] - cand[0, 0], current[:, 1] - cand[0, 1]) <= radius + radius[i]
            )
            return not near.any() or not bool(np.any(bev_intersection(cand, current[near])[0] > 0.0))

        p = first[k]
        ok = fits(p)
        tries = 1
        while not ok and tries < config.max_tries:
            p = draw_perturbations(rng, 1, config)[0]
            redraws += 1
            tries += 1
            ok = fits(p)
        halved = 0
        while not ok and halved < config.max_halvings:
            p = p * 0.5
            halved += 1
            ok = fits(p)
        halvings += halved
        if not ok:
            p = np.zeros(3)
            unmoved[i] = True
        reduced[i] = halved > 0 and ok
        pert[i] = p
        current[i] = perturb_boxes(b[i], p)[0]
    return FramePerturbation(pert, current, redraws, halvings, reduced, unmoved)


@dataclass(frozen=True)
class MovedScan:
    """A scan after its objects moved: points (K, 4) float32 in the original order, less the removed ones.

    kept: (N,) bool over the input points (False: dropped because it ended up inside a box that is not its
    own); moved: how many points were carried rigidly with a moved box.
    """

    points: NDArray[np.float32]
    kept: NDArray[np.bool_]
    moved: int

    @property
    def removed(self) -> int:
        return int((~self.kept).sum())


def move_points(
    points: NDArray[np.floating],
    boxes_old: NDArray[np.floating],
    boxes_new: NDArray[np.floating],
    margin: float = 0.0,
) -> MovedScan:
    """Carry each box's points (N, 4) rigidly from boxes_old (M, 7) to boxes_new (M, 7) and drop the points
    that end up inside a box other than their own, so every box holds only its object.

    Ownership follows :func:`dft_data.geometry.points_in_boxes` with ``margin`` (m; the project's margin
    rule, the flow labeller's, so ``dft flow`` sees exactly the points that moved), before and after the
    move (faces inside, deepest box wins); a point of box j moves by
    ``box_motion(old_j, new_j)``, i.e. ``Rz(dyaw) (p - c_old) + c_new``. Only the points that
    :func:`dft_data.hardset.grid.near_indices` finds near a box are examined; the others are in no box
    before or after and are copied as they are (one pass assembles the output).
    """
    src = np.asarray(points)
    if src.ndim != 2 or src.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x y z reflectance, got {src.shape}")
    src = np.ascontiguousarray(src, dtype=np.float32)
    old = np.asarray(boxes_old, dtype=np.float64).reshape(-1, 7)
    new = np.asarray(boxes_new, dtype=np.float64).reshape(-1, 7)
    keep = np.ones(len(src), dtype=bool)
    if len(old) == 0 or len(src) == 0:
        return MovedScan(src.copy(), keep, 0)
    cand = near_indices(src, grow_boxes(np.concatenate([old, new]), margin))
    pts = src[cand]
    owner = points_in_boxes(pts, old, margin)
    changed = np.any(old != new, axis=1)
    rot, trans = box_motions(old, new)  # yaw-only boxes: rot = Rz(dyaw)
    replace = _move_kernel(pts, owner, changed, rot[:, 0, 0].copy(), rot[:, 1, 0].copy(), trans)
    grown = grow_boxes(new, margin)
    new_owner = points_in_boxes(pts, grown)
    intruder = (new_owner >= 0) & (new_owner != owner)
    # A point deepest in its own box may still lie in a neighbour that overlaps that box (pairs that
    # overlapped in the input may still do): test those pairs explicitly (bounding circles first).
    r = 0.5 * np.hypot(grown[:, 3], grown[:, 4])
    gap = np.hypot(grown[:, None, 0] - grown[None, :, 0], grown[:, None, 1] - grown[None, :, 1])
    close = gap <= r[:, None] + r
    np.fill_diagonal(close, False)
    if close.any():
        both = close & (bev_intersection(grown, grown) > 0.0)
        for j, k in zip(*np.nonzero(both), strict=True):
            own = np.flatnonzero((owner == j) & ~intruder)
            if len(own):
                intruder[own[points_in_boxes(pts[own], grown[k : k + 1]) >= 0]] = True
    keep[cand[intruder]] = False
    out = _assemble(src, cand, pts, replace, intruder, len(src) - int(intruder.sum()))
    return MovedScan(out, keep, int(replace.sum()))


@numba.njit(cache=True)
def _move_kernel(
    pts: NDArray[np.float32],
    owner: NDArray[np.int32],
    changed: NDArray[np.bool_],
    cos: NDArray[np.float64],
    sin: NDArray[np.float64],
    trans: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Move in place the points (P, 4) whose ``owner`` box (-1 none) ``changed``, by that box's motion
    ``Rz`` (``cos``, ``sin`` (M,)) and ``trans`` (M, 3) (float64 arithmetic); returns which moved."""
    moved = np.zeros(pts.shape[0], dtype=np.bool_)
    for i in range(pts.shape[0]):
        o = owner[i]
        if o >= 0 and changed[o]:
            x, y = np.float64(pts[i, 0]), np.float64(pts[i, 1])
            pts[i, 0] = cos[o] * x - sin[o] * y + trans[o, 0]
            pts[i, 1] = sin[o] * x + cos[o] * y + trans[o, 1]
            pts[i, 2] = np.float64(pts[i, 2]) + trans[o, 2]
            moved[i] = True
    return moved


@numba.njit(cache=True)
def _assemble(
    src: NDArray[np.float32],
    cand: NDArray[np.int64],
    pts: NDArray[np.float32],
    replace: NDArray[np.bool_],
    drop: NDArray[np.bool_],
    n_out: int,
) -> NDArray[np.float32]:
    """The rows (n_out, 4) of ``src`` (N, 4) in order, less the candidates ``cand`` (ascending) flagged
    ``drop``, with the rows ``pts`` in place of the candidates flagged ``replace``."""
    m = cand.shape[0]
    if n_out == src.shape[0]:  # nothing dropped: a block copy, then the moved rows
        out = src.copy()
        for c in range(m):
            if replace[c]:
                for q in range(4):
                    out[cand[c], q] = pts[c, q]
        return out
    out = np.empty((n_out, 4), dtype=np.float32)
    j = 0
    c = 0
    for i in range(src.shape[0]):
        if c < m and cand[c] == i:
            if not drop[c]:
                row = pts[c] if replace[c] else src[i]
                for q in range(4):
                    out[j, q] = row[q]
                j += 1
            c += 1
        else:
            for q in range(4):
                out[j, q] = src[i, q]
            j += 1
    return out
