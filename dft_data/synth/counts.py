"""How many actors of each class a synthetic sequence holds: given counts as they are, else drawn per
sequence so that objects per frame vary between sequences as KITTI's do.

KITTI's sequences differ a lot: 6 of 21 hold no pedestrian, some a crowd (0016: 9.7 a frame), 10 no
cyclist. A sequence's rate ``lam`` of labelled objects per frame of a class is drawn from a gamma with the
frame-weighted mean and variance of the per-sequence rates of the 21 real label files, and its actors from
``Poisson(lam / in_view)`` (a gamma-Poisson, i.e. negative binomial), ``in_view`` being the share of its
frames an actor of the class (vans among the cars) is labelled in a synthetic sequence.

Like KITTI's, a sequence may lack pedestrians or cyclists; every sequence has at least
``n_turning_cars`` moving cars (the junction turners the flow tests rely on), and every sequence with
an even number at least one pedestrian and one cyclist, so that every world of two or more consecutive
sequences shows all three classes while a sequence stays the same whichever others are made with it.
(A floor in every sequence would put about two labelled objects into every frame, where 15 % of
KITTI's val frames hold one or none, and lift the cyclists from KITTI's 0.24 a frame to about 0.9.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dft_data.synth.config import SynthConfig

# Per class: KITTI's frame-weighted mean and variance of a sequence's labelled objects per frame (21 label
# files of the tracking training set), the share of frames a synthetic actor of the class is labelled in
# (measured: cars 0.59, pedestrians 0.72-0.85, cyclists 0.82-1.0 in sequences of 30 and 16 frames), and
# the most actors a sequence draws: the densest real sequence's rate (cars 9.13 in 0011, pedestrians 9.70
# in 0016, cyclists 1.43 in 0015) over the share, rounded up.
KITTI_RATE_MEAN = {"Car": 3.409, "Pedestrian": 1.432, "Cyclist": 0.242}
KITTI_RATE_VAR = {"Car": 4.911, "Pedestrian": 5.867, "Cyclist": 0.157}
IN_VIEW_SHARE = {"Car": 0.6, "Pedestrian": 0.8, "Cyclist": 0.85}
MAX_ACTORS = {"Car": 16, "Pedestrian": 13, "Cyclist": 2}
PARKED_SHARE = 1.0 / 3.0  # of the cars beyond the junction turners


@dataclass(frozen=True)
class Counts:
    """Actors of one sequence."""

    moving_cars: int
    parked_cars: int
    pedestrians: int
    cyclists: int


def _drawn(rng: np.random.Generator, cls: str, least: int) -> int:
    mean, var = KITTI_RATE_MEAN[cls], KITTI_RATE_VAR[cls]
    lam = rng.gamma(mean * mean / var, var / mean)
    return int(np.clip(rng.poisson(lam / IN_VIEW_SHARE[cls]), least, MAX_ACTORS[cls]))


def sequence_counts(rng: np.random.Generator, config: SynthConfig, seq: int) -> Counts:
    """The counts of sequence number ``seq``: the config's where given, the others drawn from ``rng``
    (always the same draws, so a given count leaves the others as they are)."""
    least = 1 if seq % 2 == 0 else 0
    cars = _drawn(rng, "Car", config.n_turning_cars)
    pedestrians, cyclists = _drawn(rng, "Pedestrian", least), _drawn(rng, "Cyclist", least)
    parked = int(rng.binomial(max(cars - config.n_turning_cars, 0), PARKED_SHARE))
    return Counts(
        cars - parked if config.n_moving_cars is None else config.n_moving_cars,
        parked if config.n_parked_cars is None else config.n_parked_cars,
        pedestrians if config.n_pedestrians is None else config.n_pedestrians,
        cyclists if config.n_cyclists is None else config.n_cyclists,
    )
