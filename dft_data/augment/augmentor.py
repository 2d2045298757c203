"""The paired augmentor: the configured steps run in order on one frame pair, one Generator passed down."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from dft_data.augment.config import (
    AugmentConfig,
    GTSampling,
    RandomFlip,
    RandomRotation,
    RandomScaling,
    StepConfig,
)
from dft_data.augment.global_steps import random_flip, random_rotation, random_scaling
from dft_data.augment.gt_sampling import GTSampler
from dft_data.augment.sample import AugmentedPair
from dft_data.flow.pairs import FramePair
from dft_data.gtdb.database import GTDatabase

Step = Callable[[AugmentedPair, np.random.Generator], AugmentedPair]


def _bind(fn: Callable[[AugmentedPair, Any, np.random.Generator], AugmentedPair], config: StepConfig) -> Step:
    def step(pair: AugmentedPair, rng: np.random.Generator) -> AugmentedPair:
        return fn(pair, config, rng)

    return step


def build_step(config: StepConfig, gtdb: GTDatabase | None) -> Step:
    """The pure function ``(pair, rng) -> pair`` of one step config."""
    if isinstance(config, GTSampling):
        if gtdb is None:
            raise ValueError("the gt_sampling step needs a GT database")
        return GTSampler(config, gtdb)
    if isinstance(config, RandomFlip):
        return _bind(random_flip, config)
    if isinstance(config, RandomRotation):
        return _bind(random_rotation, config)
    if isinstance(config, RandomScaling):
        return _bind(random_scaling, config)
    raise TypeError(f"not an augmentation step config: {config!r}")


class PairAugmentor:
    """``PairAugmentor(config, gtdb).augment(pair, rng)``: run the steps of ``config`` in order.

    ``pair`` is a :class:`dft_data.flow.pairs.FramePair` or an :class:`AugmentedPair`; it is never
    modified. ``gtdb`` may be None when the config has no ``gt_sampling`` step.
    """

    def __init__(self, config: AugmentConfig, gtdb: GTDatabase | None = None) -> None:
        self.config = config
        self.steps: list[tuple[str, Step]] = [(s.name, build_step(s, gtdb)) for s in config.steps]

    def augment(self, pair: FramePair | AugmentedPair, rng: np.random.Generator) -> AugmentedPair:
        """The augmented pair; all randomness is drawn from ``rng`` in step order."""
        sample = pair if isinstance(pair, AugmentedPair) else AugmentedPair.from_frame_pair(pair)
        for _, step in self.steps:
            sample = step(sample, rng)
        return sample
