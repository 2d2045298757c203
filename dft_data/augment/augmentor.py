"""The paired augmentor: the configured steps run in order on one frame pair, one Generator passed down.

A run of consecutive global steps (flip, rotation, scaling) is composed into one linear map and applied
once; each step still makes its own draws from the Generator, in order.
"""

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
from dft_data.augment.global_steps import LinearMap, apply_map, draw_flip, draw_rotation, draw_scaling
from dft_data.augment.gt_sampling import GTSampler
from dft_data.flow.pairs import FramePair
from dft_data.gtdb.database import GTDatabase

Step = Callable[[FramePair, np.random.Generator], FramePair]
Draw = Callable[[np.random.Generator], LinearMap]


def _drawer(config: StepConfig) -> Draw | None:
    """The map-drawing function of a global step config, None for other steps."""
    draws: dict[type, Callable[[Any, np.random.Generator], LinearMap]] = {
        RandomFlip: draw_flip,
        RandomRotation: draw_rotation,
        RandomScaling: draw_scaling,
    }
    fn = draws.get(type(config))
    if fn is None:
        return None

    def draw(rng: np.random.Generator) -> LinearMap:
        return fn(config, rng)

    return draw


def build_step(config: StepConfig, gtdb: GTDatabase | None) -> Step:
    """The pure function ``(pair, rng) -> pair`` of one step config."""
    if isinstance(config, GTSampling):
        if gtdb is None:
            raise ValueError("the gt_sampling step needs a GT database")
        return GTSampler(config, gtdb)
    draw = _drawer(config)
    if draw is None:
        raise TypeError(f"not an augmentation step config: {config!r}")

    def step(pair: FramePair, rng: np.random.Generator) -> FramePair:
        return apply_map(pair, draw(rng))

    return step


class PairAugmentor:
    """``PairAugmentor(config, gtdb).augment(pair, rng)``: run the steps of ``config`` in order.

    ``pair`` (a :class:`dft_data.flow.pairs.FramePair`) is never modified. ``gtdb`` may be None when the
    config has no ``gt_sampling`` step.
    """

    def __init__(self, config: AugmentConfig, gtdb: GTDatabase | None = None) -> None:
        self.config = config
        self._plan: list[Step | Draw] = []
        self._linear: list[bool] = []
        for s in config.steps:
            draw = _drawer(s)
            self._plan.append(draw if draw is not None else build_step(s, gtdb))
            self._linear.append(draw is not None)

    def augment(self, pair: FramePair, rng: np.random.Generator) -> FramePair:
        """The augmented pair, its ``pasted1`` / ``pasted2`` set; all randomness is drawn from ``rng`` in
        step order."""
        sample = pair
        if pair.pasted1 is None or pair.pasted2 is None:
            sample = pair.with_(pasted1=np.zeros(len(pair.boxes1), dtype=bool),
                                pasted2=np.zeros(len(pair.boxes2), dtype=bool))
        pending: LinearMap | None = None
        for item, linear in zip(self._plan, self._linear, strict=True):
            if linear:
                m = item(rng)  # type: ignore[call-arg]
                pending = m if pending is None else pending.then(m)
                continue
            if pending is not None:
                sample, pending = apply_map(sample, pending), None
            sample = item(sample, rng)  # type: ignore[call-arg]
        return apply_map(sample, pending) if pending is not None else sample
