"""The static world of a synthetic sequence: sloped, bumpy ground and the street grid's props.

World frame: x east, y north, z up (metres). Roads run along ``x = i * block`` and ``y = j * block``;
:data:`ROAD_HALF_WIDTH` of carriageway each side of the centre line, then the sidewalk, then buildings.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dft_data.synth.shapes import Mesh, cuboid, icosphere, merge, prism

ROAD_HALF_WIDTH = 6.0
SIDEWALK_OUTER = 9.0
LANE_OFFSET = 1.8
PARKING_OFFSET = 5.0
CYCLE_OFFSET = 3.5
POLE_OFFSET = 6.4
TREE_OFFSET = 8.3
BUILDING_SETBACK = 9.5
JUNCTION_CLEAR = 10.0  # no poles, trees or parked cars this close (along the road) to a junction

# Base reflectance of the materials (KITTI-like, 0..1).
REFLECTANCE = {
    "asphalt": 0.26,
    "marking": 0.65,
    "sidewalk": 0.32,
    "terrain": 0.40,
    "building": 0.34,
    "wall": 0.30,
    "pole": 0.45,
    "trunk": 0.32,
    "crown": 0.50,
}


class HeightField(Protocol):
    def height(self, xy: NDArray[np.floating]) -> NDArray[np.float64]:
        """Ground heights (N,) at world positions (N, 2)."""
        ...


@dataclass(frozen=True)
class Ground:
    """Height field ``z = slope . (x, y) + sum_i amp_i exp(-|p - c_i|^2 / (2 sigma_i^2))``."""

    slope: NDArray[np.float64]  # (2,)
    centres: NDArray[np.float64]  # (B, 2)
    amps: NDArray[np.float64]  # (B,)
    sigmas: NDArray[np.float64]  # (B,)

    def height(self, xy: NDArray[np.floating]) -> NDArray[np.float64]:
        """Ground heights (N,) at world positions (N, 2)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        z = p @ self.slope
        for lo in range(0, len(p), 16384):
            d2 = ((p[lo : lo + 16384, None, :] - self.centres[None]) ** 2).sum(-1)
            z[lo : lo + 16384] += (self.amps * np.exp(-d2 / (2 * self.sigmas**2))).sum(-1)
        return z


def random_ground(rng: np.random.Generator, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> Ground:
    """Gentle slope (up to 1.5 %) and bumps of up to 0.3 m over 6-20 m in the box ``lo``..``hi`` (2,)."""
    area = float(np.prod(hi - lo))
    n = max(1, int(area / 1600.0))
    return Ground(
        slope=rng.uniform(-0.015, 0.015, 2),
        centres=rng.uniform(lo, hi, (n, 2)),
        amps=rng.uniform(-0.3, 0.3, n),
        sigmas=rng.uniform(6.0, 20.0, n),
    )


def ground_mesh(
    ground: HeightField, lo: NDArray[np.float64], hi: NDArray[np.float64], cell: float = 2.0
) -> Mesh:
    """A triangulated grid of the ground over ``lo``..``hi`` (2,) with ``cell`` metre spacing."""
    xs = np.arange(lo[0], hi[0] + cell, cell)
    ys = np.arange(lo[1], hi[1] + cell, cell)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    v = np.column_stack([xy, ground.height(xy)])
    nx, ny = len(xs), len(ys)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + ny, a + ny + 1, a + 1
    tris = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return v, tris.astype(np.int64)


def ground_reflectance(xy: NDArray[np.floating], block: float) -> NDArray[np.float64]:
    """Base reflectance (N,) of the ground at world positions (N, 2): asphalt, dashed centre-line
    markings, sidewalk, terrain."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    off = np.abs(p - np.round(p / block) * block)  # distance to the nearest road line along x and y
    lateral = off.min(axis=1)
    along_x_road = off[:, 1] <= off[:, 0]  # nearer to a road running along x (y = const)
    along = np.where(along_x_road, p[:, 0], p[:, 1])
    outside_junction = off.max(axis=1) > ROAD_HALF_WIDTH
    marking = (lateral < 0.08) & outside_junction & (np.mod(along, 6.0) < 3.0)
    r = np.where(
        lateral < ROAD_HALF_WIDTH,
        REFLECTANCE["asphalt"],
        np.where(lateral < SIDEWALK_OUTER, REFLECTANCE["sidewalk"], REFLECTANCE["terrain"]),
    )
    return np.where(marking, REFLECTANCE["marking"], r)


@dataclass(frozen=True)
class Prop:
    """A static prop: its mesh (world frame), material, and BEV footprint as a box (7,) for overlap tests."""

    mesh: Mesh
    material: str
    footprint: NDArray[np.float64]


def _road_sides(
    lo: NDArray[np.float64], hi: NDArray[np.float64], block: float
) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """Every block edge inside the region: (node_a (2,), direction (2,), left normal (2,)) for both sides."""
    i0, i1 = int(np.floor(lo[0] / block)), int(np.ceil(hi[0] / block))
    j0, j1 = int(np.floor(lo[1] / block)), int(np.ceil(hi[1] / block))
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            a = np.array([i, j], dtype=np.float64) * block
            for d in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
                for side in (1.0, -1.0):
                    yield a, d, side * np.array([-d[1], d[0]])


def _box_footprint(
    centre: NDArray[np.float64],
    heading: float,
    length: float,
    width: float,
    h: float,
    z0: float,
) -> NDArray[np.float64]:
    return np.array([centre[0], centre[1], z0 + h / 2, length, width, h, heading])


def _oriented_cuboid(
    centre: NDArray[np.float64],
    d: NDArray[np.float64],
    length: float,
    width: float,
    z0: float,
    h: float,
) -> Mesh:
    v, t = cuboid((-length / 2, -width / 2, z0), (length / 2, width / 2, z0 + h))
    rot = np.array([[d[0], -d[1]], [d[1], d[0]]])
    v = v.copy()
    v[:, :2] = v[:, :2] @ rot.T + centre
    return v, t


def street_props(
    rng: np.random.Generator, ground: Ground, lo: NDArray[np.float64], hi: NDArray[np.float64], block: float
) -> list[Prop]:
    """Buildings, walls, poles and trees along both sides of every block edge in the region."""
    props: list[Prop] = []
    usable = block - 2 * BUILDING_SETBACK
    for a, d, n in _road_sides(lo, hi, block):
        mid = a + d * block / 2
        if np.any(mid + n * 20 < lo - 20) or np.any(mid + n * 20 > hi + 20):
            continue
        heading = float(np.arctan2(d[1], d[0]))
        # buildings or a wall along the block face
        u = BUILDING_SETBACK
        if rng.random() < 0.2:
            length = usable
            c = a + d * (u + length / 2) + n * (BUILDING_SETBACK + rng.uniform(0.0, 1.5))
            h = rng.uniform(1.2, 2.5)
            z0 = float(ground.height(c)[0]) - 0.3
            props.append(
                Prop(
                    _oriented_cuboid(c, d, length, 0.3, z0, h + 0.3),
                    "wall",
                    _box_footprint(c, heading, length, 0.3, h, z0),
                )
            )
        else:
            while u < block - BUILDING_SETBACK - 6.0:
                length = min(rng.uniform(8.0, 25.0), block - BUILDING_SETBACK - u)
                depth = rng.uniform(6.0, 14.0)
                set_back = BUILDING_SETBACK + rng.uniform(0.0, 3.0)
                c = a + d * (u + length / 2) + n * (set_back + depth / 2)
                h = rng.uniform(4.0, 18.0)
                z0 = float(ground.height(c)[0]) - 0.5
                props.append(
                    Prop(
                        _oriented_cuboid(c, d, length, depth, z0, h),
                        "building",
                        _box_footprint(c, heading, length, depth, h, z0),
                    )
                )
                u += length + rng.uniform(0.0, 6.0)
        # poles
        u = JUNCTION_CLEAR + rng.uniform(0.0, 10.0)
        while u < block - JUNCTION_CLEAR:
            c = a + d * u + n * POLE_OFFSET
            z0 = float(ground.height(c)[0]) - 0.2
            h = rng.uniform(5.0, 8.0)
            props.append(
                Prop(
                    prism((c[0], c[1]), 0.12, z0, z0 + h, 8),
                    "pole",
                    _box_footprint(c, heading, 0.24, 0.24, h, z0),
                )
            )
            u += rng.uniform(20.0, 35.0)
        # trees
        u = JUNCTION_CLEAR + rng.uniform(0.0, 6.0)
        while u < block - JUNCTION_CLEAR:
            if rng.random() < 0.6:
                c = a + d * u + n * (TREE_OFFSET + rng.uniform(-0.2, 0.2))
                z0 = float(ground.height(c)[0]) - 0.2
                trunk_r, trunk_h, crown_r = (
                    rng.uniform(0.12, 0.28),
                    rng.uniform(2.6, 3.6),
                    rng.uniform(1.2, 2.6),
                )
                trunk = prism((c[0], c[1]), trunk_r, z0, z0 + trunk_h + 0.5 * crown_r, 7)
                crown = icosphere((c[0], c[1], z0 + trunk_h + crown_r), crown_r)
                props.append(
                    Prop(trunk, "trunk", _box_footprint(c, heading, 2 * trunk_r, 2 * trunk_r, trunk_h, z0))
                )
                props.append(Prop(crown, "crown", np.zeros(7)))
            u += rng.uniform(8.0, 18.0)
    return props


def static_meshes(props: list[Prop]) -> dict[str, Mesh]:
    """Props merged per material."""
    by: dict[str, list[Mesh]] = {}
    for p in props:
        by.setdefault(p.material, []).append(p.mesh)
    return {k: merge(v) for k, v in sorted(by.items())}
