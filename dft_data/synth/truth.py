"""The simulator's true scene flow of a frame pair, from the exact actor and ego poses."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dft_data.synth.world import SequenceWorld


def lidar_t_from_lidar_tm1(world: SequenceWorld, tm1: int, t: int) -> NDArray[np.float64]:
    """Ego motion (4, 4) mapping frame tm1's lidar coordinates into frame t's."""
    return np.linalg.inv(world.world_from_lidar[t]) @ world.world_from_lidar[tm1]


def true_flow(
    world: SequenceWorld, t: int, points: NDArray[np.floating], track_id: NDArray[np.integer]
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Flow (N, 3) float32 of the points (N, >=3) of frame t into frame t+1's lidar coordinates, and
    ``valid`` (N,): a point of actor k moves with k's body (``world_from_box``) from t to t+1, a static
    point only with the ego. Points of actors absent at t+1 are invalid (flow 0)."""
    p = np.asarray(points, dtype=np.float64)[:, :3]
    ids = np.asarray(track_id, dtype=np.int64)
    lidar1_from_world = np.linalg.inv(world.world_from_lidar[t + 1])
    world_from_lidar0 = world.world_from_lidar[t]
    # one transform per actor (index = track id + 1; index 0 is the static world)
    ego = lidar1_from_world @ world_from_lidar0
    n_slots = max((a.track_id for a in world.agents), default=-1) + 2
    transforms = np.tile(ego, (n_slots, 1, 1))
    absent = np.zeros(n_slots, dtype=bool)
    for agent in world.agents:
        if agent.present[t + 1]:
            transforms[agent.track_id + 1] = (
                lidar1_from_world
                @ agent.world_from_box[t + 1]
                @ np.linalg.inv(agent.world_from_box[t])
                @ world_from_lidar0
            )
        else:
            transforms[agent.track_id + 1] = np.eye(4)
            absent[agent.track_id + 1] = True
    slot = np.where(ids < 0, 0, ids + 1)
    m = transforms[slot]
    moved = np.einsum("nij,nj->ni", m[:, :3, :3], p) + m[:, :3, 3]
    return (moved - p).astype(np.float32), ~absent[slot]
