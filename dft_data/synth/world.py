"""One synthetic sequence's world: static meshes, actors, ego poses and calibration, from a seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.kitti.calib import Calib
from dft_data.synth.agents import Agent, ego_drive, sample_agents
from dft_data.synth.config import SynthConfig, template_calib
from dft_data.synth.counts import sequence_counts
from dft_data.synth.scene import ground_mesh, random_ground, static_meshes, street_props
from dft_data.synth.shapes import Mesh

REGION_MARGIN_M = 130.0  # the static world extends this far around the ego's drive (beyond lidar range)


@dataclass(frozen=True)
class SequenceWorld:
    """Everything the scanner and the labeller need for one sequence.

    ``static``: material -> mesh in the world frame (``"ground"`` among them); ``world_from_lidar``
    (F, 4, 4); ``agents`` with their poses over the same F frames; ``block_m`` the street grid pitch for
    the ground's road markings (None: plain asphalt ground); ``fixed_labels`` the label rows to write
    as they are (a replay) instead of labelling the simulation.
    """

    name: str
    calib: Calib
    world_from_lidar: NDArray[np.float64]
    static: dict[str, Mesh]
    agents: list[Agent]
    block_m: float | None
    ego_known: bool = True
    fixed_labels: pd.DataFrame | None = None

    @property
    def n_frames(self) -> int:
        return len(self.world_from_lidar)


def build_world(config: SynthConfig, seed: int, seq: int) -> SequenceWorld:
    """The world of sequence number ``seq`` (e.g. 16 for "0016"); its random stream is
    ``default_rng([seed, seq])`` (its actor counts, where drawn, ``default_rng([seed, seq, 1])``: a world
    with given counts is the world with those counts drawn), so a sequence is the same whichever others
    are made with it."""
    rng = np.random.default_rng([seed, seq])
    ego = ego_drive(rng, config)
    lo = ego.xy.min(axis=0) - REGION_MARGIN_M
    hi = ego.xy.max(axis=0) + REGION_MARGIN_M
    ground = random_ground(rng, lo - 20.0, hi + 20.0)
    props = street_props(rng, ground, lo, hi, config.block_m)
    footprints = np.array([p.footprint for p in props]) if props else np.zeros((0, 7))
    counts = sequence_counts(np.random.default_rng([seed, seq, 1]), config, seq)
    agents = sample_agents(rng, config, ground, ego, footprints, counts)
    static = static_meshes(props)
    static["ground"] = ground_mesh(ground, lo, hi)
    poses = ego.lidar_poses(ground, config.mount_height_m)
    return SequenceWorld(f"{seq:04d}", template_calib(), poses, static, agents, config.block_m)
