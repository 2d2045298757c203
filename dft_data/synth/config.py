"""Typed options of the synthetic KITTI world and the calibration template it writes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from dft_data import synth_defaults as D
from dft_data.kitti.calib import Calib

_DRAWN_COUNTS = ("n_moving_cars", "n_parked_cars", "n_pedestrians", "n_cyclists")


@dataclass(frozen=True)
class SynthConfig:
    """What ``dft synth`` simulates. Counts are per sequence (None: drawn per sequence, KITTI-like, see
    :mod:`dft_data.synth.counts`); sequences are named from ``first_seq``."""

    n_seqs: int = D.N_SEQS
    n_frames: int = D.N_FRAMES
    first_seq: int = 0
    n_moving_cars: int | None = D.N_MOVING_CARS
    n_parked_cars: int | None = D.N_PARKED_CARS
    n_pedestrians: int | None = D.N_PEDESTRIANS
    n_cyclists: int | None = D.N_CYCLISTS
    n_turning_cars: int = D.N_TURNING_CARS
    azimuth_step_deg: float = D.AZIMUTH_STEP_DEG
    max_range_m: float = 120.0
    range_noise_m: float = D.RANGE_NOISE_M
    dropout: float = D.DROPOUT
    mount_height_m: float = 1.73
    frame_rate_hz: float = 10.0
    ego_max_speed_mps: float = 12.0
    block_m: float = 70.0
    min_box_height_px: float = 12.0
    dontcare_range_m: float = 75.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in _DRAWN_COUNTS:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or v < 0:
                raise ValueError(f"SynthConfig.{f.name} must be a non-negative number, got {v!r}")
        if self.n_frames < 1 or self.n_seqs < 1:
            raise ValueError("SynthConfig needs n_seqs >= 1 and n_frames >= 1")
        if not 0.01 <= self.azimuth_step_deg <= 10.0:
            raise ValueError(f"azimuth_step_deg must lie in [0.01, 10], got {self.azimuth_step_deg}")
        if self.range_noise_m > 0.05:
            raise ValueError(
                f"range_noise_m must be at most 0.05 (meshes are inset by 3 sigma), got {self.range_noise_m}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.frame_rate_hz <= 0 or self.max_range_m <= 0 or self.block_m < 40:
            raise ValueError("frame_rate_hz and max_range_m must be positive and block_m >= 40")

    @property
    def dt(self) -> float:
        """Seconds between frames."""
        return 1.0 / self.frame_rate_hz

    @property
    def noise_clip_m(self) -> float:
        """Range noise is a normal truncated at 3 sigma; object meshes are inset by this much in their box."""
        return 3.0 * self.range_noise_m

    def sequence_names(self) -> list[str]:
        return [f"{self.first_seq + i:04d}" for i in range(self.n_seqs)]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# The KITTI tracking calibration of sequence 0000 (the template every synthetic sequence uses).
_P_ROWS = {
    "P0": [721.5377, 0.0, 609.5593, 0.0, 0.0, 721.5377, 172.854, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P1": [721.5377, 0.0, 609.5593, -387.5744, 0.0, 721.5377, 172.854, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P2": [721.5377, 0.0, 609.5593, 44.85728, 0.0, 721.5377, 172.854, 0.2163791, 0.0, 0.0, 1.0, 0.002745884],
    "P3": [721.5377, 0.0, 609.5593, -339.5242, 0.0, 721.5377, 172.854, 2.199936, 0.0, 0.0, 1.0, 0.002729905],
}
_R_RECT = [
    0.9999239,
    0.00983776,
    -0.007445048,
    -0.009869795,
    0.9999421,
    -0.004278459,
    0.007402527,
    0.004351614,
    0.9999631,
]
_TR_VELO_TO_CAM = [
    0.007533745,
    -0.9999714,
    -0.000616602,
    -0.004069766,
    0.01480249,
    0.0007280733,
    -0.9998902,
    -0.07631618,
    0.9998621,
    0.00752379,
    0.01480755,
    -0.2717806,
]
_TR_IMU_TO_VELO = [
    0.9999976,
    0.0007553071,
    -0.002035826,
    -0.8086759,
    -0.0007854027,
    0.9998898,
    -0.01482298,
    0.3195559,
    0.002024406,
    0.01482454,
    0.9998881,
    -0.7997231,
]

# Where the synthetic drives are (KITTI's Karlsruhe), for the oxts Mercator projection.
ORIGIN_LAT_LON_ALT = (49.011212804408, 8.4228850417969, 112.83)


def template_calib() -> Calib:
    """The calibration of KITTI tracking sequence 0000."""
    return Calib(
        **{k: np.array(v).reshape(3, 4) for k, v in _P_ROWS.items()},
        R_rect=np.array(_R_RECT).reshape(3, 3),
        Tr_velo_to_cam=np.array(_TR_VELO_TO_CAM).reshape(3, 4),
        Tr_imu_to_velo=np.array(_TR_IMU_TO_VELO).reshape(3, 4),
    )
