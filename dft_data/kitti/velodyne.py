"""Velodyne scans: ``FFFFFF.bin`` files of float32 ``x y z reflectance`` records, 16 bytes a point."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_data.atomic import write_bytes
from dft_data.errors import DftInputError

POINT_BYTES = 16


def read_velodyne(path: str | Path) -> NDArray[np.float32]:
    """Memory-map a scan as a read-only (N, 4) float32 array (lidar frame: x y z reflectance).

    A file whose size is not a multiple of 16 bytes, or holding a NaN or infinite value, raises
    :class:`DftInputError` naming it (the check reads the file once; its pages are then cached for the
    caller).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise DftInputError(path, f"cannot read velodyne scan: {e.strerror}") from e
    if size % POINT_BYTES:
        raise DftInputError(path, f"size {size} bytes is not a multiple of {POINT_BYTES} (float32 x y z r)")
    if size == 0:
        return np.zeros((0, 4), dtype=np.float32)
    points = np.memmap(path, dtype=np.float32, mode="r", shape=(size // POINT_BYTES, 4))
    if not np.isfinite(points).all():
        i = int(np.argmax(~np.isfinite(points).all(axis=1)))
        xyzr = " ".join(f"{v:g}" for v in points[i].tolist())
        raise DftInputError(path, f"point {i} of {len(points)} is not finite (x y z r = {xyzr})")
    return points


def write_velodyne(path: str | Path, points: NDArray[np.floating]) -> None:
    """Write points (N, 4) (x y z reflectance, lidar frame) as little-endian float32, atomically."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"velodyne points must be (N, 4), got {p.shape}")
    write_bytes(path, np.ascontiguousarray(p, dtype="<f4").tobytes())
