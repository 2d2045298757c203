"""KITTI calibration files in both key spellings.

Native tracking: ``P0:``..``P3:``, ``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo`` (no colon on the last
three). Object style: ``R0_rect:``, ``Tr_velo_to_cam:``, ``Tr_imu_to_velo:``. Either parses; the writer
emits the native tracking spelling by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.geometry.se3 import SE3

_ALIASES = {
    "P0": "P0",
    "P1": "P1",
    "P2": "P2",
    "P3": "P3",
    "R_rect": "R_rect",
    "R0_rect": "R_rect",
    "R_rect_00": "R_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_velo_to_cam": "Tr_velo_to_cam",
    "Tr_imu_velo": "Tr_imu_to_velo",
    "Tr_imu_to_velo": "Tr_imu_to_velo",
}
_SIZES = {"P0": 12, "P1": 12, "P2": 12, "P3": 12, "R_rect": 9, "Tr_velo_to_cam": 12, "Tr_imu_to_velo": 12}


@dataclass(frozen=True)
class Calib:
    """One sequence's (or frame's) calibration. P*: (3, 4); R_rect: (3, 3); Tr_*: (3, 4)."""

    P0: NDArray[np.float64]
    P1: NDArray[np.float64]
    P2: NDArray[np.float64]
    P3: NDArray[np.float64]
    R_rect: NDArray[np.float64]
    Tr_velo_to_cam: NDArray[np.float64]
    Tr_imu_to_velo: NDArray[np.float64]

    @property
    def cam_from_lidar(self) -> NDArray[np.float64]:
        """(4, 4) matrix from lidar to the rectified camera frame, ``R_rect @ Tr_velo_to_cam``: a general
        (affine) matrix, not an :class:`SE3` (the file's rotations are orthonormal only to their printed
        digits, and the label conversions must invert exactly what the files say)."""
        r = np.eye(4)
        r[:3, :3] = self.R_rect
        t = np.eye(4)
        t[:3, :] = self.Tr_velo_to_cam
        return r @ t

    @property
    def lidar_from_cam(self) -> NDArray[np.float64]:
        """(4, 4) general inverse of :attr:`cam_from_lidar` (not rigid: R_rect need not be orthonormal)."""
        return np.linalg.inv(self.cam_from_lidar)

    @property
    def lidar_SE3_imu(self) -> SE3:
        return SE3.from_matrix(self.Tr_imu_to_velo)

    def lidar_to_image(self, points: NDArray[np.floating]) -> NDArray[np.float64]:
        """Project lidar points (N, 3) with P2; returns (N, 3): u, v and camera depth."""
        p = np.asarray(points, dtype=np.float64)
        cam = p @ self.cam_from_lidar[:3, :3].T + self.cam_from_lidar[:3, 3]
        uvw = cam @ self.P2[:, :3].T + self.P2[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = uvw[:, :2] / uvw[:, 2:3]
        return np.column_stack([uv, cam[:, 2]])


def read_calib(path: str | Path) -> Calib:
    """Parse a KITTI calibration file of either spelling; a missing or malformed key, or a matrix given twice
    (the same key twice, or both spellings such as ``R_rect`` and ``R0_rect``), names the line."""
    path = Path(path)
    values: dict[str, NDArray[np.float64]] = {}
    first: dict[str, tuple[str, int]] = {}  # matrix -> (key as spelled, line) where it was given
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise DftInputError(path, f"cannot read calibration: {e.strerror}") from e
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        key, _, rest = line.partition(" ")
        key = key.rstrip(":")
        if key not in _ALIASES:
            continue
        name = _ALIASES[key]
        if name in first:
            spelled, line = first[name]
            again = "again" if spelled == key else f"again as {key}"
            raise DftInputError(path, f"{name} given twice: first as {spelled} on line {line}, {again} here",
                                lineno)
        first[name] = (key, lineno)
        try:
            nums = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as e:
            raise DftInputError(path, f"non-numeric value in {key}", lineno) from e
        if nums.size != _SIZES[name] or not np.all(np.isfinite(nums)):
            raise DftInputError(path, f"{key} needs {_SIZES[name]} finite numbers, got {nums.size}", lineno)
        values[name] = nums.reshape(3, -1)
    missing = [k for k in ("P2", "R_rect", "Tr_velo_to_cam") if k not in values]
    if missing:
        raise DftInputError(path, f"missing calibration keys: {', '.join(missing)}")
    eye34 = np.hstack([np.eye(3), np.zeros((3, 1))])
    return Calib(
        P0=values.get("P0", values["P2"]),
        P1=values.get("P1", values["P2"]),
        P2=values["P2"],
        P3=values.get("P3", values["P2"]),
        R_rect=values["R_rect"],
        Tr_velo_to_cam=values["Tr_velo_to_cam"],
        Tr_imu_to_velo=values.get("Tr_imu_to_velo", eye34),
    )


def format_calib(calib: Calib, style: str = "tracking") -> str:
    """Calibration text: ``style="tracking"`` (native keys) or ``"object"`` (object-dataset keys)."""
    if style not in ("tracking", "object"):
        raise ValueError(f"unknown calib style {style!r}")
    names = (
        ["P0:", "P1:", "P2:", "P3:", "R_rect", "Tr_velo_cam", "Tr_imu_velo"]
        if style == "tracking"
        else ["P0:", "P1:", "P2:", "P3:", "R0_rect:", "Tr_velo_to_cam:", "Tr_imu_to_velo:"]
    )
    arrays = [calib.P0, calib.P1, calib.P2, calib.P3, calib.R_rect, calib.Tr_velo_to_cam,
              calib.Tr_imu_to_velo]
    return "".join(
        f"{n} {' '.join(f'{v:.16e}' for v in a.reshape(-1))}\n" for n, a in zip(names, arrays, strict=True)
    )


def write_calib(path: str | Path, calib: Calib, style: str = "tracking") -> None:
    """Write atomically; values round-trip exactly (17 significant digits)."""
    write_text(path, format_calib(calib, style))
