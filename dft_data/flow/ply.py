"""A frame pair as a binary PLY point cloud coloured by flow magnitude (open3d, MeshLab, CloudCompare).

Vertices: the points of t-1 placed in frame t's lidar coordinates (the ego motion applied when known),
coloured by |flow| through viridis (invalid labels grey), then the points of t in light blue. Extra
vertex properties: ``flow_x flow_y flow_z`` (m), ``valid`` and ``frame`` (0 = t-1, 1 = t).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from numpy.typing import NDArray

from dft_data.atomic import write_bytes
from dft_data.errors import DftInputError
from dft_data.flow.pairs import FramePair

PLY_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
    ("flow_x", "<f4"), ("flow_y", "<f4"), ("flow_z", "<f4"), ("valid", "u1"), ("frame", "u1"),
])
_PLY_TYPES = {"<f4": "float", "|u1": "uchar"}


def flow_colours(flow: NDArray[np.floating], valid: NDArray[np.bool_], vmax: float | None = None) -> NDArray:
    """RGB (N, 3) uint8: viridis of |flow| / vmax (default the largest valid magnitude), grey if invalid."""
    mag = np.linalg.norm(np.asarray(flow, np.float64), axis=1)
    top = vmax if vmax is not None else (float(mag[valid].max()) if valid.any() else 1.0)
    rgb = colormaps["viridis"](np.clip(mag / max(top, 1e-9), 0.0, 1.0))[:, :3]
    rgb[~valid] = 0.5
    return np.round(rgb * 255).astype(np.uint8)


def write_ply(path: str | Path, vertices: NDArray) -> None:
    """Write a structured array with :data:`PLY_DTYPE` as binary little-endian PLY, atomically."""
    v = np.ascontiguousarray(vertices, dtype=PLY_DTYPE)
    props = "".join(f"property {_PLY_TYPES[PLY_DTYPE[n].str]} {n}\n" for n in PLY_DTYPE.names or ())
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n{props}end_header\n"
    write_bytes(path, header.encode("ascii") + v.tobytes())


def read_ply(path: str | Path) -> NDArray:
    """Read back a PLY written by :func:`write_ply` (structured array with :data:`PLY_DTYPE`)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise DftInputError(path, "not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise DftInputError(path, "only binary little-endian PLY is read")
    names = [h.split()[2] for h in header if h.startswith("property")]
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    if names != list(PLY_DTYPE.names or ()):
        raise DftInputError(path, f"unexpected vertex properties {names}")
    body = data[end + len(b"end_header\n"):]
    if len(body) != count * PLY_DTYPE.itemsize:
        raise DftInputError(path, f"{len(body)} bytes of vertex data for {count} vertices")
    return np.frombuffer(body, dtype=PLY_DTYPE)


def pair_vertices(pair: FramePair, vmax: float | None = None) -> NDArray:
    """The PLY vertices of a pair (see the module docstring)."""
    ego = pair.lidar_t_SE3_lidar_tm1
    p1 = pair.points1[:, :3].astype(np.float64)
    n1, n2 = len(p1), len(pair.points2)
    v = np.zeros(n1 + n2, dtype=PLY_DTYPE)
    xyz1 = ego.transform_from(p1) if ego is not None else p1
    for i, axis in enumerate("xyz"):
        v[axis][:n1] = xyz1[:, i]
        v[axis][n1:] = pair.points2[:, i]
        v[f"flow_{axis}"][:n1] = pair.flow[:, i]
    rgb = flow_colours(pair.flow, pair.valid, vmax)
    for i, c in enumerate(("red", "green", "blue")):
        v[c][:n1] = rgb[:, i]
        v[c][n1:] = (150, 190, 255)[i]
    v["valid"][:n1] = pair.valid
    v["frame"][n1:] = 1
    return v


def write_pair_ply(path: str | Path, pair: FramePair, vmax: float | None = None) -> None:
    """Export a pair as a PLY coloured by flow magnitude."""
    write_ply(path, pair_vertices(pair, vmax))
