"""Hard validation sets (`dft hardset`): every target of every frame gets a random translation and yaw,
its points move with it, and the result is written as a complete KITTI tracking root."""

from dft_data.hardset.config import DISTRIBUTIONS, HardsetConfig
from dft_data.hardset.grid import near_boxes, near_boxes_reference
from dft_data.hardset.labels import LEVEL1_CLIPPED_SHARE, rewrite_labels, truncation_after_move
from dft_data.hardset.perturb import (
    FramePerturbation,
    MovedScan,
    draw_perturbations,
    move_points,
    perturb_boxes,
    perturb_frame,
)
from dft_data.hardset.pipeline import CSV_COLUMNS, make_hardset, plan_sequence, read_perturbations

__all__ = [
    "CSV_COLUMNS",
    "DISTRIBUTIONS",
    "LEVEL1_CLIPPED_SHARE",
    "FramePerturbation",
    "HardsetConfig",
    "MovedScan",
    "draw_perturbations",
    "make_hardset",
    "move_points",
    "near_boxes",
    "near_boxes_reference",
    "perturb_boxes",
    "perturb_frame",
    "plan_sequence",
    "read_perturbations",
    "rewrite_labels",
    "truncation_after_move",
]
