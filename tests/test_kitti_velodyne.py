"""Velodyne .bin scans: memory-mapped reads, atomic writes, size checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dft_data.errors import DftInputError
from dft_data.kitti.velodyne import read_velodyne, write_velodyne


def test_round_trip(tmp_path: Path) -> None:
    pts = np.random.default_rng([3, 1]).normal(size=(1000, 4)).astype(np.float32)
    write_velodyne(tmp_path / "000000.bin", pts)
    assert (tmp_path / "000000.bin").stat().st_size == 16_000
    back = read_velodyne(tmp_path / "000000.bin")
    assert isinstance(back, np.memmap) and not back.flags.writeable
    assert back.shape == (1000, 4) and back.dtype == np.float32
    np.testing.assert_array_equal(back, pts)
    assert list(tmp_path.iterdir()) == [tmp_path / "000000.bin"]  # no temporary left behind


def test_layout_is_float32_records(tmp_path: Path) -> None:
    """Bytes are little-endian float32 x y z r, point after point (the KITTI layout)."""
    write_velodyne(tmp_path / "a.bin", np.array([[1.0, 2.0, 3.0, 0.5], [4, 5, 6, 0.25]]))  # float64 input
    raw = np.frombuffer((tmp_path / "a.bin").read_bytes(), dtype="<f4")
    assert raw.tolist() == [1.0, 2.0, 3.0, 0.5, 4.0, 5.0, 6.0, 0.25]


def test_real_object_scan(kitti_object: Path) -> None:
    pts = read_velodyne(kitti_object / "training" / "velodyne" / "000000.bin")
    assert pts.shape == (115384, 4)
    assert np.isfinite(pts).all()
    r = np.linalg.norm(pts[:, :2], axis=1)
    assert r.max() < 130 and 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0


def test_empty_scan(tmp_path: Path) -> None:
    write_velodyne(tmp_path / "e.bin", np.zeros((0, 4)))
    assert read_velodyne(tmp_path / "e.bin").shape == (0, 4)


def test_bad_size_names_file(tmp_path: Path) -> None:
    p = tmp_path / "000007.bin"
    p.write_bytes(b"\0" * 36)
    with pytest.raises(DftInputError, match="36 bytes is not a multiple of 16") as e:
        read_velodyne(p)
    assert e.value.path == p and str(e.value).startswith(str(p))


def test_missing_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="cannot read") as e:
        read_velodyne(tmp_path / "none.bin")
    assert e.value.path == tmp_path / "none.bin"


def test_write_rejects_wrong_shape(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        write_velodyne(tmp_path / "x.bin", np.zeros((5, 3)))
    assert not (tmp_path / "x.bin").exists()
