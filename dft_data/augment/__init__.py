"""Paired-frame augmentation: GT-database objects pasted into two adjacent frames with exact flow, then
global flip / rotation / scaling applied to both frames alike."""

from dft_data.augment.augmentor import PairAugmentor, build_step
from dft_data.augment.config import (
    AugmentConfig,
    ClassMotion,
    GTSampling,
    RandomFlip,
    RandomRotation,
    RandomScaling,
    StepConfig,
)
from dft_data.augment.global_steps import (
    LinearMap,
    apply_map,
    flip_x,
    random_flip,
    random_rotation,
    random_scaling,
    rotate_z,
    scale,
)
from dft_data.augment.gt_sampling import GTSampler, accept_sampled, ground_heights
from dft_data.augment.io import AugmentedDataset, load_augmented, sample_path, write_augmented
from dft_data.augment.occlusion import occlusion_keep, occlusion_masks, range_cells

__all__ = [
    "AugmentConfig",
    "AugmentedDataset",
    "ClassMotion",
    "GTSampler",
    "GTSampling",
    "LinearMap",
    "PairAugmentor",
    "RandomFlip",
    "RandomRotation",
    "RandomScaling",
    "StepConfig",
    "accept_sampled",
    "apply_map",
    "build_step",
    "flip_x",
    "ground_heights",
    "load_augmented",
    "occlusion_keep",
    "occlusion_masks",
    "random_flip",
    "random_rotation",
    "random_scaling",
    "range_cells",
    "rotate_z",
    "sample_path",
    "scale",
    "write_augmented",
]
