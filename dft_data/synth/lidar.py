"""An HDL-64E-like scanner ray-cast with open3d's RaycastingScene.

64 beams: the upper block of 32 lasers from +2.0 to -8.33 deg, the lower block of 32 from -8.87 to
-24.9 deg; one ray per beam every ``azimuth_step_deg`` over 360 deg. The scan is a snapshot at the frame
time in the sensor frame (no rolling shutter). Range noise is normal (sigma ``range_noise_m``) truncated at
3 sigma; dropout grows with range and with dark surfaces; reflectance follows the material and the
incidence angle with log-normal speckle (sigma 0.35) and 4 % zero returns, as in KITTI's scans. Points
are ordered beam by beam (top beam first), each beam sweeping clockwise from behind the car, as in
KITTI's files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from dft_data.synth.config import SynthConfig
from dft_data.synth.scene import REFLECTANCE, ground_reflectance
from dft_data.synth.shapes import Mesh, transform_mesh
from dft_data.synth.world import SequenceWorld

HDL64_ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)])
MIN_RANGE_M = 0.9


def beam_directions(azimuth_step_deg: float) -> NDArray[np.float64]:
    """Unit ray directions (64 * A, 3) in the lidar frame, beam-major, A = round(360 / step)."""
    n_az = int(round(360.0 / azimuth_step_deg))
    az = np.deg2rad(180.0 - (np.arange(n_az) + 0.5) * (360.0 / n_az))
    el = np.deg2rad(HDL64_ELEVATIONS_DEG)
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d = np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (64, n_az))], axis=-1)
    return d.reshape(-1, 3)


@dataclass(frozen=True)
class Scan:
    """One rendered frame: points (N, 4) float32 x y z reflectance in the lidar frame, ``track_id`` (N,)
    int32 of the actor hit (-1 static world), and per actor (K, in ``world.agents`` order) the first-hit
    ray count ``hits`` and the count of rays whose line meets the actor at all within range, ``expected``
    (both before dropout)."""

    points: NDArray[np.float32]
    track_id: NDArray[np.int32]
    hits: NDArray[np.int64]
    expected: NDArray[np.int64]


def _scene(meshes: list[Mesh]) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    for v, t in meshes:
        scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(t, dtype=np.uint32)),
        )
    return scene


class Scanner:
    """Renders the frames of one world; the static scene is built once."""

    def __init__(self, world: SequenceWorld, config: SynthConfig) -> None:
        self.world = world
        self.config = config
        self.materials = list(world.static)
        self.static_scene = _scene([world.static[m] for m in self.materials])
        self.directions = beam_directions(config.azimuth_step_deg)

    def render(self, t: int, rng: np.random.Generator) -> Scan:
        """Frame t of the world, with noise and dropout drawn from ``rng``."""
        cfg, world = self.config, self.world
        pose = world.world_from_lidar[t]
        d = self.directions  # rotated without BLAS: a (N, 3) @ (3, 3) product is slower through it
        rot = pose[:3, :3]
        dirs_w = d[:, 0:1] * rot[:, 0] + d[:, 1:2] * rot[:, 1] + d[:, 2:3] * rot[:, 2]
        rays = np.empty((len(d), 6), dtype=np.float32)
        rays[:, :3] = pose[:3, 3]
        rays[:, 3:] = dirs_w
        rays_t = o3d.core.Tensor(rays)
        index = np.array([i for i, a in enumerate(world.agents) if a.present[t]], dtype=np.int64)
        present = [world.agents[i] for i in index]
        agent_scene = _scene([transform_mesh(a.mesh, a.world_from_box[t]) for a in present])
        hit_s = self.static_scene.cast_rays(rays_t)
        hit_a = agent_scene.cast_rays(rays_t)
        t_s, t_a = hit_s["t_hit"].numpy().astype(np.float64), hit_a["t_hit"].numpy().astype(np.float64)
        on_agent = t_a < t_s
        rng_t = np.where(on_agent, t_a, t_s)
        normals = np.where(
            on_agent[:, None], hit_a["primitive_normals"].numpy(), hit_s["primitive_normals"].numpy()
        )
        geom = np.where(on_agent, hit_a["geometry_ids"].numpy(), hit_s["geometry_ids"].numpy()).astype(
            np.int64
        )
        in_range = np.isfinite(rng_t) & (rng_t < cfg.max_range_m) & (rng_t > MIN_RANGE_M)

        # the actor hit by each ray, and the rays meeting each actor regardless of occluders
        k = len(present)
        track_of_geom = np.array([a.track_id for a in present], dtype=np.int64)
        hits = np.zeros(len(world.agents), dtype=np.int64)
        expected = np.zeros(len(world.agents), dtype=np.int64)
        if k:
            first = np.bincount(geom[on_agent & in_range], minlength=k)
            hits[index] = first[:k]
            # only rays whose first actor hit is finite can meet an actor at all
            meets = np.nonzero(np.isfinite(t_a))[0]
            lists = agent_scene.list_intersections(o3d.core.Tensor(rays[meets]))
            ray_ids = meets[lists["ray_ids"].numpy().astype(np.int64)]
            gids = lists["geometry_ids"].numpy().astype(np.int64)
            ok = lists["t_hit"].numpy() < cfg.max_range_m
            pairs = np.unique(ray_ids[ok] * k + gids[ok])
            expected[index] = np.bincount(pairs % k, minlength=k)[:k]

        n = len(rays)
        noise = np.clip(rng.normal(0.0, cfg.range_noise_m, n), -cfg.noise_clip_m, cfg.noise_clip_m)
        u_drop = rng.random(n)
        speckle = rng.normal(0.0, 1.0, n)
        black = rng.random(n) < 0.04

        base = np.zeros(n)
        static_ids = np.where(~on_agent & in_range, geom, -1)
        hit_xyz_w = pose[:3, 3] + dirs_w * np.where(np.isfinite(rng_t), rng_t, 0.0)[:, None]
        for gi, m in enumerate(self.materials):
            sel = static_ids == gi
            if m == "ground":
                base[sel] = (
                    ground_reflectance(hit_xyz_w[sel, :2], world.block_m)
                    if world.block_m
                    else REFLECTANCE["asphalt"]
                )
            else:
                base[sel] = REFLECTANCE[m]
        if k:
            agent_refl = np.array([a.reflectance for a in present])
            sel = on_agent & in_range
            base[sel] = agent_refl[geom[sel]]
        cos_inc = np.abs((normals * dirs_w).sum(axis=1))
        refl = np.where(
            black, 0.0, np.clip(base * (0.55 + 0.45 * cos_inc) * np.exp(0.35 * speckle), 0.0, 0.99)
        )
        p_drop = cfg.dropout + 0.3 * (np.where(in_range, rng_t, 0.0) / cfg.max_range_m) ** 2 * (1.0 - refl)
        keep = in_range & (u_drop >= p_drop)

        r = rng_t[keep] + noise[keep]
        xyz = self.directions[keep] * r[:, None]
        points = np.column_stack([xyz, np.round(refl[keep], 2)]).astype(np.float32)
        track = np.full(len(r), -1, dtype=np.int32)
        kept_agent = on_agent[keep]
        if k:
            track[kept_agent] = track_of_geom[geom[keep][kept_agent]]
        return Scan(points, track, hits, expected)
