"""Replay of real KITTI label_02 tracklets: scans rendered for the labelled objects, so that the motion
statistics of real KITTI drive the scene.

Each labelled track becomes a rigid actor placed at its labelled box in every frame it is labelled
(camera frame -> lidar via the sequence's calibration), with a mesh that fits the smallest of its boxes.
The ego follows the oxts poses when ``oxts/SSSS.txt`` lies beside the label folder, else it stands still
(the labels' motion then includes the real ego motion). The ground passes through the ego's wheel contact
points and the labelled boxes' bottoms; buildings, poles and trees stand where no track and no ego pose
comes near. The written labels are the input rows (first ``max_frames`` frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from dft_data.errors import DftInputError
from dft_data.geometry import box_poses
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import labels_to_lidar_boxes, read_tracking_labels
from dft_data.kitti.oxts import lidar_poses, read_oxts
from dft_data.synth.agents import Agent
from dft_data.synth.config import SynthConfig
from dft_data.synth.scene import Prop, ground_mesh, static_meshes
from dft_data.synth.shapes import cuboid, icosphere, object_mesh, prism, transform_mesh
from dft_data.synth.world import REGION_MARGIN_M, SequenceWorld

_REFLECTANCE = {
    "Car": 0.3,
    "Van": 0.35,
    "Truck": 0.4,
    "Tram": 0.4,
    "Pedestrian": 0.33,
    "Person": 0.33,
    "Cyclist": 0.33,
    "Misc": 0.35,
}


@dataclass(frozen=True)
class SampledGround:
    """Ground height interpolated (inverse distance, 8 nearest) from samples xy (S, 2) and z (S,)."""

    xy: NDArray[np.float64]
    z: NDArray[np.float64]

    def height(self, xy: NDArray[np.floating]) -> NDArray[np.float64]:
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        k = min(8, len(self.xy))
        d, i = cKDTree(self.xy).query(p, k=k)
        d, i = d.reshape(len(p), k), i.reshape(len(p), k)
        w = 1.0 / np.maximum(d, 0.5) ** 2
        return (w * self.z[i]).sum(axis=1) / w.sum(axis=1)


def _props(
    rng: np.random.Generator, ground: SampledGround, lo: NDArray, hi: NDArray, occupied: NDArray[np.float64]
) -> list[Prop]:
    """Buildings, poles and trees at random places at least 4 m clear of every occupied position (P, 2)."""
    tree = cKDTree(occupied)
    area = float(np.prod(hi - lo))
    props: list[Prop] = []
    for _ in range(int(area / 1500.0)):
        kind = rng.choice(["building", "pole", "tree"], p=[0.4, 0.3, 0.3])
        c = rng.uniform(lo, hi)
        if kind == "building":
            length, depth, h = rng.uniform(8.0, 25.0), rng.uniform(6.0, 14.0), rng.uniform(4.0, 18.0)
            radius = 0.5 * np.hypot(length, depth)
        else:
            length = depth = 0.3
            h, radius = rng.uniform(5.0, 8.0), (0.3 if kind == "pole" else 2.8)
        if tree.query(c)[0] < radius + 4.0:
            continue
        z0 = float(ground.height(c)[0]) - 0.3
        heading = float(rng.uniform(-np.pi, np.pi))
        footprint = np.array([c[0], c[1], z0 + h / 2, length, depth, h, heading])
        if kind == "building":
            m = np.eye(4)
            m[:2, :2] = [[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]]
            m[:2, 3] = c
            mesh = transform_mesh(cuboid((-length / 2, -depth / 2, z0), (length / 2, depth / 2, z0 + h)), m)
            props.append(Prop(mesh, "building", footprint))
        elif kind == "pole":
            props.append(Prop(prism((c[0], c[1]), 0.12, z0, z0 + h, 8), "pole", footprint))
        else:
            trunk_h, crown_r = rng.uniform(2.6, 3.6), rng.uniform(1.2, 2.6)
            props.append(
                Prop(prism((c[0], c[1]), 0.2, z0, z0 + trunk_h + 0.5 * crown_r, 7), "trunk", footprint)
            )
            props.append(Prop(icosphere((c[0], c[1], z0 + trunk_h + crown_r), crown_r), "crown", footprint))
    return props


def build_replay_world(
    config: SynthConfig,
    seed: int,
    seq: int,
    label_path: str,
    calib_path: str,
    oxts_path: str | None,
    max_frames: int | None,
) -> SequenceWorld:
    """The world of one real label file (sequence number ``seq``)."""
    calib = read_calib(calib_path)
    labels = read_tracking_labels(label_path)
    n_frames = int(labels["frame"].max()) + 1 if len(labels) else 1
    if max_frames is not None:
        n_frames = min(n_frames, max_frames)
    labels = labels[labels["frame"] < n_frames].reset_index(drop=True)
    if oxts_path is not None:
        poses = lidar_poses(read_oxts(oxts_path), calib)
        if len(poses) < n_frames:
            raise DftInputError(oxts_path, f"has {len(poses)} frames, the labels need {n_frames}")
        world_from_lidar = poses[:n_frames]
    else:
        world_from_lidar = np.tile(np.eye(4), (n_frames, 1, 1))
    rng = np.random.default_rng([seed, seq])

    objects = labels[labels["track_id"] >= 0]
    boxes = labels_to_lidar_boxes(objects, calib) if len(objects) else np.zeros((0, 7))
    frames = objects["frame"].to_numpy()
    ids = objects["track_id"].to_numpy()
    world_from_box = world_from_lidar[frames] @ box_poses(boxes) if len(boxes) else np.zeros((0, 4, 4))
    agents = []
    for tid in np.unique(ids):
        sel = np.nonzero(ids == tid)[0]
        kind = str(objects["type"].iloc[sel[0]])
        dims = boxes[sel, 3:6].min(axis=0)
        poses = np.tile(world_from_box[sel[0]], (n_frames, 1, 1))
        poses[frames[sel]] = world_from_box[sel]
        present = np.zeros(n_frames, dtype=bool)
        present[frames[sel]] = True
        mesh = object_mesh(kind, *dims, inset=min(config.noise_clip_m, 0.2 * float(dims.min())))
        agents.append(
            Agent(
                int(tid),
                kind,
                tuple(float(v) for v in dims),
                poses,
                present,
                mesh,
                _REFLECTANCE.get(kind, 0.35),
            )
        )

    ego_ground = world_from_lidar[:, :3, 3] - world_from_lidar[:, :3, 2] * config.mount_height_m
    bottoms = (
        world_from_box[:, :3, 3] - world_from_box[:, :3, 2] * (boxes[:, 5:6] / 2)
        if len(boxes)
        else np.zeros((0, 3))
    )
    samples = np.vstack([ego_ground, bottoms])
    ground = SampledGround(samples[:, :2], samples[:, 2])
    lo = world_from_lidar[:, :2, 3].min(axis=0) - REGION_MARGIN_M
    hi = world_from_lidar[:, :2, 3].max(axis=0) + REGION_MARGIN_M
    occupied = np.vstack([world_from_lidar[:, :2, 3], world_from_box[:, :2, 3]])
    static = static_meshes(_props(rng, ground, lo, hi, occupied))
    static["ground"] = ground_mesh(ground, lo, hi)
    return SequenceWorld(f"{seq:04d}", calib, world_from_lidar, static, agents, None, fixed_labels=labels)


def replay_sources(
    label_dir: Path, max_seqs: int | None = None, sequences: Sequence[str] | None = None
) -> list[tuple[str, Path, Path, Path | None]]:
    """(sequence, label file, calib file, oxts file or None) of the label files SSSS.txt in ``label_dir``:
    the given ``sequences`` (4-digit names; each must be there), else the first ``max_seqs`` (all)."""
    label_dir = Path(label_dir)
    if not label_dir.is_dir():
        raise DftInputError(label_dir, "not a label_02 folder")
    files = sorted(p for p in label_dir.glob("*.txt") if p.stem.isdigit())
    if not files:
        raise DftInputError(label_dir, "holds no label files SSSS.txt")
    if sequences is not None:
        by_name = {f"{int(p.stem):04d}": p for p in files}
        missing = [s for s in sequences if s not in by_name]
        if missing:
            raise DftInputError(label_dir, f"no label file for sequences {', '.join(missing)}")
        files = [by_name[s] for s in sequences]
    out = []
    for p in files[:max_seqs]:
        calib = label_dir.parent / "calib" / p.name
        if not calib.exists():
            raise DftInputError(calib, f"missing: the calibration of {p}")
        oxts = label_dir.parent / "oxts" / p.name
        out.append((f"{int(p.stem):04d}", p, calib, oxts if oxts.exists() else None))
    return out

