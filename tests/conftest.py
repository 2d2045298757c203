"""Shared fixtures: paths to the real KITTI data in ../shared/data (beside the repository)."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import KITTI_OBJECT, KITTI_TRACKING, SHARED_DATA


@pytest.fixture(scope="session")
def kitti_tracking() -> Path:
    if not KITTI_TRACKING.exists():
        pytest.fail(f"real KITTI labels expected at {KITTI_TRACKING}")
    return KITTI_TRACKING


@pytest.fixture(scope="session")
def kitti_object() -> Path:
    if not KITTI_OBJECT.exists():
        pytest.fail(f"real KITTI object frames expected at {KITTI_OBJECT}")
    return KITTI_OBJECT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data: real labels, PointRCNN detections and AB3DMOT's own outputs (see its README)."""
    if not (SHARED_DATA / "detections").exists():
        pytest.fail(f"the shared real data expected at {SHARED_DATA}")
    return SHARED_DATA
