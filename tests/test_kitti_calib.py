"""Calibration files: all 21 real ones, both key spellings, round trips, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_data.errors import DftInputError
from dft_data.kitti.calib import format_calib, read_calib, write_calib


def test_all_real_calibs(kitti_tracking: Path) -> None:
    paths = sorted((kitti_tracking / "calib").glob("*.txt"))
    assert [p.stem for p in paths] == [f"{i:04d}" for i in range(21)]
    for p in paths:
        c = read_calib(p)
        assert c.P2.shape == (3, 4) and c.R_rect.shape == (3, 3) and c.Tr_velo_to_cam.shape == (3, 4)
        assert 700 < c.P2[0, 0] < 730  # focal length in pixels
        r = c.cam_from_lidar[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-4)
        # Lidar forward (+x) is camera forward (+z); lidar left (+y) is camera -x.
        assert r[2, 0] > 0.99 and r[0, 1] < -0.99
        np.testing.assert_allclose(c.lidar_from_cam @ c.cam_from_lidar, np.eye(4), atol=1e-12)
        assert not np.allclose(c.Tr_imu_to_velo[:, :3], 0)


def test_first_calib_values(kitti_tracking: Path) -> None:
    c = read_calib(kitti_tracking / "calib" / "0000.txt")
    assert c.P2[0, 0] == 721.5377 and c.P2[0, 2] == 609.5593 and c.P2[0, 3] == 44.85728
    assert c.R_rect[0, 0] == 0.9999239 and c.Tr_imu_to_velo[0, 0] == 0.9999976


@pytest.mark.parametrize("style", ["tracking", "object"])
def test_round_trip_both_styles(kitti_tracking: Path, tmp_path: Path, style: str) -> None:
    c = read_calib(kitti_tracking / "calib" / "0011.txt")
    write_calib(tmp_path / "c.txt", c, style=style)
    text = (tmp_path / "c.txt").read_text()
    assert ("Tr_velo_cam " in text) == (style == "tracking") and ("R0_rect:" in text) == (style == "object")
    back = read_calib(tmp_path / "c.txt")
    for name in ("P0", "P1", "P2", "P3", "R_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"):
        np.testing.assert_array_equal(getattr(back, name), getattr(c, name))


def test_native_spelling(tmp_path: Path) -> None:
    p = tmp_path / "0000.txt"
    p.write_text(
        "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\nP2: 7 0 3 0 0 7 2 0 0 0 1 0\n"
        "P3: 1 0 0 0 0 1 0 0 0 0 1 0\nR_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam 0 -1 0 0 0 0 -1 0 1 0 0 0\n"
        "Tr_imu_velo 1 0 0 1 0 1 0 2 0 0 1 3\n"
    )
    c = read_calib(p)
    assert c.P2[0, 0] == 7 and c.Tr_imu_to_velo[:, 3].tolist() == [1, 2, 3]
    assert c.lidar_to_image(np.array([[10.0, 0.0, 0.0]]))[0].tolist() == [3.0, 2.0, 10.0]
    assert format_calib(c).splitlines()[5].startswith("Tr_velo_cam ")


def test_bad_calibs(tmp_path: Path) -> None:
    p = tmp_path / "0004.txt"
    p.write_text("P2: 1 2 3\n")
    with pytest.raises(DftInputError, match="P2 needs 12") as e:
        read_calib(p)
    assert e.value.line == 1
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR_rect 1 0 0 0 1 0 0 0 x\n")
    with pytest.raises(DftInputError, match="non-numeric") as e:
        read_calib(p)
    assert e.value.line == 2
    p.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DftInputError, match="missing calibration keys: R_rect, Tr_velo_to_cam"):
        read_calib(p)
