"""Triangle meshes of the simulated objects and props, built from a few convex primitives.

A mesh is ``(vertices (V, 3) float64, triangles (T, 3) int64)``. Object meshes are in the box frame of
their label (origin at the box's gravity centre, x along the length, z up) and stay inside the box shrunk
by ``inset`` on every face, so that a hit point displaced by at most ``inset`` (range noise) is still
inside the labelled box.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Mesh = tuple[NDArray[np.float64], NDArray[np.int64]]

# The 12 triangles of a hexahedron whose 8 corners are ordered: bottom face (z low) counter-clockwise
# seen from above, then the top face in the same order. Outward normals.
_HEX_TRIANGLES = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],  # bottom
        [4, 5, 6],
        [4, 6, 7],  # top
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ],
    dtype=np.int64,
)


def merge(meshes: list[Mesh]) -> Mesh:
    """One mesh of several."""
    verts, tris, offset = [], [], 0
    for v, t in meshes:
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(tris)


def hexahedron(corners: NDArray[np.floating]) -> Mesh:
    """A convex hexahedron from its 8 corners (8, 3) in the order of ``_HEX_TRIANGLES``."""
    return np.asarray(corners, dtype=np.float64).reshape(8, 3), _HEX_TRIANGLES.copy()


def cuboid(lo: NDArray[np.floating], hi: NDArray[np.floating]) -> Mesh:
    """Axis-aligned box between corners ``lo`` (3,) and ``hi`` (3,)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return hexahedron(
        [
            [x1, y1, z0],
            [x0, y1, z0],
            [x0, y0, z0],
            [x1, y0, z0],
            [x1, y1, z1],
            [x0, y1, z1],
            [x0, y0, z1],
            [x1, y0, z1],
        ]
    )


def prism(centre_xy: tuple[float, float], radius: float, z0: float, z1: float, sides: int = 8) -> Mesh:
    """Vertical regular prism (a cylinder approximation) with its axis at ``centre_xy`` from z0 to z1."""
    a = np.arange(sides) * (2 * np.pi / sides)
    ring = np.column_stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.full(sides, z0)]),
            np.column_stack([ring, np.full(sides, z1)]),
            [[centre_xy[0], centre_xy[1], z0], [centre_xy[0], centre_xy[1], z1]],
        ]
    )
    i = np.arange(sides)
    j = (i + 1) % sides
    bottom_c, top_c = 2 * sides, 2 * sides + 1
    tris = np.concatenate(
        [
            np.column_stack([i, j, j + sides]),
            np.column_stack([i, j + sides, i + sides]),
            np.column_stack([np.full(sides, bottom_c), j, i]),
            np.column_stack([np.full(sides, top_c), i + sides, j + sides]),
        ]
    )
    return v, tris.astype(np.int64)


def wheel(centre: tuple[float, float, float], radius: float, width: float, sides: int = 10) -> Mesh:
    """Prism with its axis along y (a wheel) centred at ``centre``."""
    v, t = prism((0.0, 0.0), radius, -width / 2, width / 2, sides)
    # rotate z -> y: (x, y, z) -> (x, z, -y) keeps orientation
    v = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]) + np.asarray(centre)
    return v, t


def icosphere(centre: tuple[float, float, float], radius: float) -> Mesh:
    """Icosahedron (20 faces) scaled to ``radius``: a tree crown."""
    p = (1 + 5**0.5) / 2
    v = np.array(
        [
            [-1, p, 0],
            [1, p, 0],
            [-1, -p, 0],
            [1, -p, 0],
            [0, -1, p],
            [0, 1, p],
            [0, -1, -p],
            [0, 1, -p],
            [p, 0, -1],
            [p, 0, 1],
            [-p, 0, -1],
            [-p, 0, 1],
        ],
        dtype=np.float64,
    )
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * radius + np.asarray(centre)
    t = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ],
        dtype=np.int64,
    )
    return v, t


def car_mesh(l: float, w: float, h: float, inset: float, van: bool = False) -> Mesh:  # noqa: E741
    """A car-like shape in its box (l, w, h): body, sloped cabin (glass), four wheels."""
    hl, hw, hh = l / 2 - inset, w / 2 - inset, h / 2 - inset
    zb = -h / 2 + inset
    wheel_r = min(0.34, 0.2 * h, 0.25 * hl)
    wheel_w = min(0.22, hw)
    body_lo = zb + 0.55 * wheel_r
    body_hi = -h / 2 + (0.75 if van else 0.52) * h
    body = cuboid((-hl, -hw, body_lo), (hl, hw, body_hi))
    top = hh
    if van:
        rear, front, roof_rear, roof_front = -hl, 0.55 * hl, -hl, 0.4 * hl
    else:
        rear, front, roof_rear, roof_front = -0.7 * hl, 0.45 * hl, -0.45 * hl, 0.15 * hl
    cw, rw = hw * 0.97, hw * 0.82
    cabin = hexahedron(
        [
            [front, cw, body_hi],
            [rear, cw, body_hi],
            [rear, -cw, body_hi],
            [front, -cw, body_hi],
            [roof_front, rw, top],
            [roof_rear, rw, top],
            [roof_rear, -rw, top],
            [roof_front, -rw, top],
        ]
    )
    wheels = [
        wheel((sx * min(0.68 * hl, hl - wheel_r), sy * (hw - wheel_w / 2), zb + wheel_r), wheel_r, wheel_w)
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return merge([body, cabin, *wheels])


def pedestrian_mesh(l: float, w: float, h: float, inset: float) -> Mesh:  # noqa: E741
    """A standing person in its box: two legs, torso, arms, head (rigid)."""
    hl, hw = l / 2 - inset, w / 2 - inset
    zb, zt = -h / 2 + inset, h / 2 - inset
    height = zt - zb
    hip, shoulder, neck = zb + 0.48 * height, zb + 0.80 * height, zb + 0.86 * height
    leg_w = min(0.09, hw * 0.4)
    legs = [prism((0.25 * hl * s, 0.45 * hw * s), leg_w, zb, hip, 6) for s in (-1, 1)]
    torso = cuboid((-0.45 * hl, -0.75 * hw, hip), (0.45 * hl, 0.75 * hw, shoulder))
    arms = [
        cuboid((-0.3 * hl, 0.75 * hw, hip + 0.05 * height), (0.3 * hl, hw, shoulder)),
        cuboid((-0.3 * hl, -hw, hip + 0.05 * height), (0.3 * hl, -0.75 * hw, shoulder)),
    ]
    head = prism((0.0, 0.0), min(0.1, 0.5 * hw), neck, zt, 8)
    return merge([*legs, torso, *arms, head])


def cyclist_mesh(l: float, w: float, h: float, inset: float) -> Mesh:  # noqa: E741
    """A bicycle (two wheels, frame) with its rider in the box."""
    hl, hw = l / 2 - inset, w / 2 - inset
    zb, zt = -h / 2 + inset, h / 2 - inset
    height = zt - zb
    r = min(0.34, 0.23 * height, hl * 0.45)
    wheels = [wheel((s * (hl - r), 0.0, zb + r), r, min(0.06, 2 * hw)) for s in (-1, 1)]
    frame = cuboid((-(hl - r), -0.03, zb + r), (hl - r, 0.03, zb + 2.0 * r))
    seat = zb + 0.5 * height
    torso = hexahedron(
        [
            [-0.05 * hl, 0.6 * hw, seat],
            [-0.45 * hl, 0.6 * hw, seat],
            [-0.45 * hl, -0.6 * hw, seat],
            [-0.05 * hl, -0.6 * hw, seat],
            [0.25 * hl, 0.6 * hw, zb + 0.85 * height],
            [-0.15 * hl, 0.6 * hw, zb + 0.85 * height],
            [-0.15 * hl, -0.6 * hw, zb + 0.85 * height],
            [0.25 * hl, -0.6 * hw, zb + 0.85 * height],
        ]
    )
    legs = cuboid((-0.25 * hl, -0.5 * hw, zb + r), (0.1 * hl, 0.5 * hw, seat))
    head = prism((0.1 * hl, 0.0), min(0.1, 0.5 * hw), zb + 0.88 * height, zt, 8)
    return merge([*wheels, frame, torso, legs, head])


def object_mesh(kind: str, l: float, w: float, h: float, inset: float) -> Mesh:  # noqa: E741
    """The mesh of a labelled object of KITTI type ``kind`` in its box frame."""
    if kind == "Car":
        return car_mesh(l, w, h, inset)
    if kind in ("Van", "Truck", "Tram"):
        return car_mesh(l, w, h, inset, van=True)
    if kind in ("Pedestrian", "Person"):
        return pedestrian_mesh(l, w, h, inset)
    if kind == "Cyclist":
        return cyclist_mesh(l, w, h, inset)
    return cuboid(
        (-l / 2 + inset, -w / 2 + inset, -h / 2 + inset), (l / 2 - inset, w / 2 - inset, h / 2 - inset)
    )


def transform_mesh(mesh: Mesh, world_from_local: NDArray[np.floating]) -> Mesh:
    """The mesh with its vertices mapped by a (4, 4) transform."""
    v, t = mesh
    m = np.asarray(world_from_local, dtype=np.float64)
    return v @ m[:3, :3].T + m[:3, 3], t
