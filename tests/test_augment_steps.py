"""Augmentation steps on hand-made frame pairs and a hand-made GT database: each step on its own, the
invariants of pasted pairs, global transforms, occlusion, config, determinism and file round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import assert_pair_invariants
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.augment import (
    AugmentConfig,
    AugmentedDataset,
    ClassMotion,
    GTSampler,
    GTSampling,
    PairAugmentor,
    RandomFlip,
    RandomRotation,
    RandomScaling,
    accept_sampled,
    flip_x,
    ground_heights,
    load_augmented,
    occlusion_keep,
    rotate_z,
    scale,
    write_augmented,
)
from dft_data.augment.global_steps import flip_map, rotation_map, scaling_map
from dft_data.augment.gt_sampling import box_index, disk_bins
from dft_data.augment.io import KEYS
from dft_data.augment.occlusion import range_cells
from dft_data.errors import DftInputError
from dft_data.flow.labels import compute_flow
from dft_data.flow.pairs import FramePair
from dft_data.geometry import (
    SE3,
    box_poses,
    points_in_boxes,
    rot_z,
    transform_boxes,
)
from dft_data.gtdb import GTDatabase, write_gtdb
from dft_data.gtdb.database import BOX_COLUMNS

EGO = SE3.from_yaw(0.01, [0.8, 0.05, 0.0])
GROUND_Z = -1.73
CLASS_SIZES = {"Car": (4.0, 1.7, 1.5), "Pedestrian": (0.8, 0.6, 1.75), "Cyclist": (1.8, 0.6, 1.7)}


def _in_box(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    local = rng.uniform(-0.48, 0.48, (n, 3)) * box[3:6]
    return np.column_stack([SE3.from_yaw(box[6], box[:3]).transform_from(local), rng.random(n)])


def make_pair(seed: int = 0, ego: SE3 = EGO, ground_z: float = GROUND_Z) -> FramePair:
    """A pair with a flat ground grid, three moving scene objects and exact flow."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(-40, 40, 0.5), np.arange(-40, 40, 0.5)), -1).reshape(-1, 2)
    ground = np.column_stack([g, np.full(len(g), ground_z), rng.random(len(g))])
    boxes1 = np.array(
        [
            [10.0, 4.0, ground_z + 0.77, 4.0, 1.8, 1.5, 0.2],
            [6.0, -3.0, ground_z + 0.92, 0.8, 0.6, 1.8, 1.0],
            [20.0, -8.0, ground_z + 1.02, 5.0, 2.0, 2.0, -0.4],
        ]
    )  # 2 cm above the ground grid, so no ground point lies on a box face
    moved = boxes1.copy()
    moved[:, 0] += [1.2, 0.1, 0.0]
    moved[:, 6] += [0.03, 0.2, 0.0]
    boxes2 = transform_boxes(ego, moved)
    ids = np.array([3, 7, 9])
    classes = np.array(["Car", "Pedestrian", "Van"])
    p1 = np.vstack([ground, *[_in_box(rng, b, 150) for b in boxes1]]).astype(np.float32)
    g2 = ground.copy()
    g2[:, :3] = ego.transform_from(ground[:, :3])
    p2 = np.vstack([g2, *[_in_box(rng, b, 150) for b in boxes2]]).astype(np.float32)
    fl = compute_flow(p1, boxes1, ids, boxes2, ids, ego, box_margin=0.0)
    return FramePair(p1, p2, boxes1, boxes2, ids, ids, classes, classes, fl.flow, fl.valid, ego, fl.track_id)


def make_db(path: Path, seed: int = 0, n: int = 60, with_pairs: bool = False) -> GTDatabase:
    """A GT database of random Car / Pedestrian / Cyclist objects (uniform points in their boxes)."""
    rng = np.random.default_rng(seed)
    cls = rng.choice(list(CLASS_SIZES), n)
    dims = np.array([CLASS_SIZES[c] for c in cls]) * rng.uniform(0.9, 1.1, (n, 3))
    r, az = rng.uniform(5, 35, n), rng.uniform(-0.8, 0.8, n)
    boxes = np.column_stack(
        [r * np.cos(az), r * np.sin(az), GROUND_Z + dims[:, 2] / 2, dims, rng.uniform(-3, 3, n)]
    )
    counts = rng.integers(0, 300, n)
    counts[:3] = [2, 4, 5]
    pts = [
        np.column_stack([rng.uniform(-0.5, 0.5, (k, 3)) * d, rng.random(k)])
        for k, d in zip(counts, dims, strict=True)
    ]
    objects = pd.DataFrame(
        {"class": cls, "difficulty": rng.integers(-1, 3, n).astype(np.int8), "num_points": counts}
    )
    objects["offset"] = np.concatenate([[0], np.cumsum(counts)[:-1]])
    objects["source"], objects["seq"], objects["frame"] = (
        "tracking" if with_pairs else "object",
        "0000",
        np.arange(n),
    )
    objects["track_id"] = np.arange(n) // 2 if with_pairs else -1
    for i, c in enumerate(BOX_COLUMNS):
        objects[c] = boxes[:, i]
    for c in ("truncated", "alpha", "x1", "y1", "x2", "y2"):
        objects[c] = 0.0
    objects["occluded"] = 0
    pairs = None
    if with_pairs:
        e0 = np.arange(0, n, 2)
        pairs = pd.DataFrame(
            {
                "seq": "0000",
                "track_id": e0 // 2,
                "frame_tm1": e0,
                "frame_t": e0 + 1,
                "entry_tm1": e0,
                "entry_t": e0 + 1,
                "dx": rng.uniform(-1, 1, len(e0)),
                "dy": rng.uniform(-0.2, 0.2, len(e0)),
                "dz": 0.0,
                "dyaw": rng.uniform(-0.1, 0.1, len(e0)),
                "ego_known": True,
            }
        )
    write_gtdb(path, objects, np.vstack(pts).astype(np.float32), pairs, "test", path)
    return GTDatabase.open(path)


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> GTDatabase:
    return make_db(tmp_path_factory.mktemp("db") / "db")


@pytest.fixture(scope="module")
def pair_db(tmp_path_factory: pytest.TempPathFactory) -> GTDatabase:
    return make_db(tmp_path_factory.mktemp("pdb") / "db", seed=1, with_pairs=True)


def test_make_pair_is_consistent() -> None:
    assert_pair_invariants(make_pair())


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    placement=st.sampled_from(["original", "azimuth"]),
    occlusion=st.booleans(),
)
def test_gt_sampling_invariants(db: GTDatabase, seed: int, placement: str, occlusion: bool) -> None:
    cfg = GTSampling(placement=placement, occlusion=occlusion)  # type: ignore[arg-type]
    pair = make_pair(seed % 3)
    out = GTSampler(cfg, db)(pair, np.random.default_rng(seed))
    assert out.pasted1 is not None and out.pasted2 is not None
    a = int(out.pasted1.sum())
    assert a > 0 and int(out.pasted2.sum()) == a
    np.testing.assert_array_equal(out.boxes1[: len(pair.boxes1)], pair.boxes1)
    ids = out.track_ids1[out.pasted1]
    np.testing.assert_array_equal(ids, out.track_ids2[out.pasted2])
    assert (
        len(np.unique(ids)) == a
        and not np.isin(ids, pair.track_ids1).any()
        and ids.min() > pair.track_ids1.max()
    )
    for c, target in cfg.groups:
        present = int((pair.classes1 == c).sum())
        assert int((out.classes1[out.pasted1] == c).sum()) <= max(target - present, 0)
    assert_pair_invariants(out)
    # Scene points inside pasted boxes are gone; the rest keep their order and flow; pasted points follow.
    pb1, pb2 = out.boxes1[out.pasted1], out.boxes2[out.pasted2]
    keep1 = points_in_boxes(pair.points1, pb1) < 0
    n_keep = int(keep1.sum())
    n_scene = int((points_in_boxes(out.points1, pb1) < 0).sum())
    assert (points_in_boxes(out.points1[:n_scene], pb1) < 0).all()
    assert (points_in_boxes(out.points1[n_scene:], pb1) >= 0).all()
    assert out.valid[n_scene:].all()
    owner = points_in_boxes(out.points1[n_scene:], pb1)
    counts = np.bincount(owner, minlength=a)
    assert (counts >= cfg.min_points).all()
    # Point track ids follow: a pasted point has its box's fresh id, a scene point keeps its own.
    assert out.point_track_id is not None and pair.point_track_id is not None
    np.testing.assert_array_equal(out.point_track_id[n_scene:], ids[owner])
    if not occlusion:
        np.testing.assert_array_equal(out.point_track_id[:n_scene], pair.point_track_id[keep1])
    if not occlusion:
        assert n_scene == n_keep
        np.testing.assert_array_equal(out.points1[:n_keep], pair.points1[keep1])
        np.testing.assert_array_equal(out.flow[:n_keep], pair.flow[keep1])
        keep2 = points_in_boxes(pair.points2, pb2) < 0
        np.testing.assert_array_equal(out.points2[: int(keep2.sum())], pair.points2[keep2])
    else:
        assert n_scene <= n_keep
        rows = pair.points1[keep1].view(np.dtype((np.void, 16))).ravel()
        assert np.isin(out.points1[:n_scene].view(np.dtype((np.void, 16))).ravel(), rows).all()


def test_original_placement_and_zero_motion(db: GTDatabase) -> None:
    still = tuple(ClassMotion(c, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)) for c in CLASS_SIZES)
    cfg = GTSampling(placement="original", ground=False, motions=still)
    pair = make_pair()
    out = GTSampler(cfg, db)(pair, np.random.default_rng(5))
    b1, b2 = out.boxes1[out.pasted1], out.boxes2[out.pasted2]
    src = db.boxes()
    for b in b1:
        assert np.isclose(src, b, atol=1e-12).all(axis=1).any()
    np.testing.assert_allclose(b2, transform_boxes(EGO, b1), atol=1e-12)


def test_azimuth_keeps_range_and_viewing_angle(db: GTDatabase) -> None:
    cfg = GTSampling(placement="azimuth", ground=False)
    out = GTSampler(cfg, db)(make_pair(), np.random.default_rng(11))
    src = db.boxes()
    for b in out.boxes1[out.pasted1]:
        k = int(np.argmin(np.abs(src[:, 3:6] - b[3:6]).sum(1)))
        np.testing.assert_allclose(src[k, 3:6], b[3:6])
        assert np.hypot(*b[:2]) == pytest.approx(np.hypot(*src[k, :2]), abs=1e-9)
        view = np.angle(np.exp(1j * (b[6] - np.arctan2(b[1], b[0]))))
        view_src = np.angle(np.exp(1j * (src[k, 6] - np.arctan2(src[k, 1], src[k, 0]))))
        assert view == pytest.approx(view_src, abs=1e-9)


def test_ground_height_from_scene(db: GTDatabase) -> None:
    pair = make_pair(ground_z=-1.2)
    out = GTSampler(GTSampling(ground=True, ground_min_points=5), db)(pair, np.random.default_rng(2))
    b = out.boxes1[out.pasted1]
    np.testing.assert_allclose(b[:, 2] - b[:, 5] / 2, -1.2, atol=1e-6)
    pts = np.array([[0.0, 0.0, z] for z in np.linspace(-2.0, -1.0, 11)] + [[9.0, 9.0, 5.0]])
    h = ground_heights(
        pts, np.array([[0.0, 0.0], [9.0, 9.0], [30.0, 30.0]]), np.array([0.5, 0.5, 0.5]), 10.0, 1
    )
    assert h[0] == pytest.approx(-1.9) and h[1] == pytest.approx(5.0) and np.isnan(h[2])


def test_filters_by_points_and_difficulty(db: GTDatabase) -> None:
    cfg = GTSampling(min_points=5, difficulties=(0,))
    s = GTSampler(cfg, db)
    o = db.objects
    for c in CLASS_SIZES:
        want = int(((o["class"] == c) & (o["num_points"] >= 5) & (o["difficulty"] == 0)).sum())
        assert s.pool_size(c) == want
    assert s.pool_size("Tram") == 0


def test_database_motion(pair_db: GTDatabase) -> None:
    cfg = GTSampling(placement="original", ground=False, motion="database")
    pair = make_pair()
    out = GTSampler(cfg, pair_db)(pair, np.random.default_rng(4))
    assert out.pasted1 is not None and out.pasted1.any()
    src = pair_db.boxes()
    p = pair_db.pairs
    assert p is not None
    for b1, b2 in zip(out.boxes1[out.pasted1], out.boxes2[out.pasted2], strict=True):
        e = int(np.flatnonzero(np.isclose(src, b1, atol=1e-12).all(axis=1))[0])
        r = p[p["entry_tm1"] == e].iloc[0]
        moved = SE3.from_yaw(b1[6], b1[:3]).transform_from([r["dx"], r["dy"], r["dz"]])
        expect = transform_boxes(EGO, np.r_[moved, b1[3:6], b1[6] + r["dyaw"]])[0]
        np.testing.assert_allclose(b2[:6], expect[:6], atol=1e-9)
        assert np.cos(b2[6] - expect[6]) == pytest.approx(1.0)
    assert_pair_invariants(out)
    with pytest.raises(ValueError, match="tracking"):
        GTSampler(cfg, make_db(Path(str(pair_db.path) + "_plain")))


def test_occlusion_hand_case() -> None:
    scene = np.array([[10.0, 0.0, 0.0], [5.0, 5.0, 0.0], [20.0, 20.0, 0.0]])
    pasted = np.array([[8.0, 0.0, 0.0], [10.0, 10.0, 0.0], [4.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    owner = np.array([0, 0, 1, 1])
    ks, kp = occlusion_keep(scene, pasted, owner, tolerance=0.1)
    # Scene (10,0,0) is behind pasted (8,0,0); pasted (10,10,0) is behind scene (5,5,0); pasted (8,0,0)
    # of object 0 is behind object 1's (4,0,0); (30,0,0) behind everything on the +x ray.
    assert ks.tolist() == [False, True, True]
    assert kp.tolist() == [False, False, True, False]
    ks, kp = occlusion_keep(scene, pasted[:0], owner[:0])
    assert ks.all() and kp.shape == (0,)


def test_global_steps_hand_cases() -> None:
    p = make_pair()
    f = flip_x(p)
    np.testing.assert_array_equal(f.points1[:, 1], -p.points1[:, 1])
    np.testing.assert_array_equal(f.points1[:, [0, 2, 3]], p.points1[:, [0, 2, 3]])
    np.testing.assert_allclose(f.boxes1[:, 6], -p.boxes1[:, 6])
    np.testing.assert_array_equal(f.flow[:, 1], -p.flow[:, 1])
    r = rotate_z(p, np.pi / 2)
    np.testing.assert_allclose(r.points1[:, 0], -p.points1[:, 1], atol=1e-5)
    np.testing.assert_allclose(r.points1[:, 1], p.points1[:, 0], atol=1e-5)
    np.testing.assert_allclose(r.boxes1[:, 6], np.angle(np.exp(1j * (p.boxes1[:, 6] + np.pi / 2))))
    s = scale(p, 2.0)
    np.testing.assert_allclose(s.boxes2[:, :6], 2.0 * p.boxes2[:, :6])
    np.testing.assert_allclose(s.flow, 2.0 * p.flow, rtol=1e-6)
    assert s.lidar_t_SE3_lidar_tm1 is not None
    np.testing.assert_allclose(s.lidar_t_SE3_lidar_tm1.translation, 2.0 * EGO.translation)
    for q in (f, r, s):
        assert_pair_invariants(q)
        ego = q.lidar_t_SE3_lidar_tm1
        assert ego is not None and np.linalg.det(ego.rotation) == pytest.approx(1.0)


@settings(max_examples=15, deadline=None)
@given(st.booleans(), st.floats(-np.pi, np.pi), st.floats(0.8, 1.25))
def test_global_composition_keeps_flow_exact(flip: bool, angle: float, factor: float) -> None:
    p = make_pair(1)
    q = scale(rotate_z(flip_x(p) if flip else p, angle), factor)
    assert_pair_invariants(q)
    # The flow's ego part maps as the conjugated ego motion.
    bg = points_in_boxes(q.points1, q.boxes1) < 0
    ego = q.lidar_t_SE3_lidar_tm1
    assert ego is not None
    moved = ego.transform_from(q.points1[bg, :3].astype(np.float64))
    np.testing.assert_allclose(q.points1[bg, :3] + q.flow[bg], moved, atol=2e-4)


def test_augmentor_deterministic_and_files(db: GTDatabase, tmp_path: Path) -> None:
    aug = PairAugmentor(AugmentConfig(), db)
    p = make_pair()
    a = aug.augment(p, np.random.default_rng([7, 0]))
    b = aug.augment(p, np.random.default_rng([7, 0]))
    c = aug.augment(p, np.random.default_rng([7, 1]))
    write_augmented(tmp_path / "a" / "000000.npz", a)
    write_augmented(tmp_path / "b" / "000000.npz", b)
    write_augmented(tmp_path / "a" / "000001.npz", c)
    assert (tmp_path / "a" / "000000.npz").read_bytes() == (tmp_path / "b" / "000000.npz").read_bytes()
    assert (tmp_path / "a" / "000000.npz").read_bytes() != (tmp_path / "a" / "000001.npz").read_bytes()
    assert_pair_invariants(a)
    back = load_augmented(tmp_path / "a" / "000000.npz")
    for k in KEYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(a, k))
    assert back.classes1.dtype.kind == "U"
    ds = AugmentedDataset(tmp_path / "a")
    assert len(ds) == 2 and len(ds[1].points1) == len(c.points1)
    assert len(p.points1) == len(make_pair().points1)  # input untouched
    np.testing.assert_array_equal(p.points1, make_pair().points1)


def test_steps_switch_off(db: GTDatabase) -> None:
    p = make_pair()
    none = PairAugmentor(AugmentConfig(steps=()), None).augment(p, np.random.default_rng(0))
    np.testing.assert_array_equal(none.points1, p.points1)
    only_flip = PairAugmentor(AugmentConfig(steps=(RandomFlip(probability=1.0),))).augment(
        p, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(only_flip.points1, flip_x(p).points1)
    with pytest.raises(ValueError, match="GT database"):
        PairAugmentor(AugmentConfig(), None)


def test_config_round_trip_and_validation() -> None:
    cfg = AugmentConfig(
        steps=(
            GTSampling(
                groups=(("Car", 5),),
                placement="original",
                occlusion=True,
                motions=(ClassMotion("Car", (-1, 1), (0, 0), (-2, 2)),),
            ),
            RandomRotation((-10.0, 10.0)),
            RandomScaling((0.9, 1.1)),
            RandomFlip(0.25),
        )
    )
    assert AugmentConfig.from_dict(cfg.to_dict()) == cfg
    assert AugmentConfig.from_dict(AugmentConfig().to_dict()) == AugmentConfig()
    for bad in ({"steps": [{"name": "cutmix"}]}, {"steps": [{"name": "random_flip", "p": 1}]}, {"step": []}):
        with pytest.raises(ValueError):
            AugmentConfig.from_dict(bad)
    with pytest.raises(ValueError):
        RandomFlip(1.5)
    with pytest.raises(ValueError):
        RandomScaling((1.1, 0.9))
    with pytest.raises(ValueError):
        GTSampling(placement="sky")  # type: ignore[arg-type]


def test_load_bad_file(tmp_path: Path) -> None:
    (tmp_path / "000000.npz").write_bytes(b"junk")
    with pytest.raises(DftInputError, match="000000.npz"):
        load_augmented(tmp_path / "000000.npz")
    np.savez(tmp_path / "000001.npz", points1=np.zeros((2, 4), np.float32))
    with pytest.raises(DftInputError, match="missing arrays"):
        load_augmented(tmp_path / "000001.npz")
    np.testing.assert_equal(box_poses(np.zeros((0, 7))).shape, (0, 4, 4))


def test_composed_global_steps_equal_sequential() -> None:
    steps = (RandomFlip(1.0), RandomRotation((-30.0, 30.0)), RandomScaling((0.9, 1.1)))
    p = make_pair()
    fused = PairAugmentor(AugmentConfig(steps=steps)).augment(p, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    q = flip_x(p) if rng.random() < 1.0 else p
    q = rotate_z(q, rng.uniform(*np.deg2rad((-30.0, 30.0))))
    q = scale(q, rng.uniform(0.9, 1.1))
    np.testing.assert_allclose(fused.points1, q.points1, atol=2e-5)
    np.testing.assert_allclose(fused.flow, q.flow, atol=2e-5)
    np.testing.assert_allclose(fused.boxes2, q.boxes2, atol=1e-9)
    m = flip_map().then(rotation_map(0.3)).then(scaling_map(2.0))
    assert m.yaw_sign == -1.0 and m.yaw_add == pytest.approx(0.3) and m.scale == 2.0
    np.testing.assert_allclose(m.a @ [1.0, 1.0, 1.0], 2.0 * rot_z(0.3) @ [1.0, -1.0, 1.0])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 12))
def test_prefilters_match_exact(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-30, 30, (3000, 3)).astype(np.float32)
    centres, radii = rng.uniform(-30, 30, (k, 2)), rng.uniform(0.1, 6, k)
    d = np.hypot(pts[:, None, 0] - centres[None, :, 0], pts[:, None, 1] - centres[None, :, 1])
    starts, members = disk_bins(pts, centres, radii)
    for j in range(k):  # each disk's bin holds every point within the disk
        assert set(np.flatnonzero(d[:, j] <= radii[j])) <= set(members[starts[j] : starts[j + 1]].tolist())
    boxes = np.column_stack(
        [centres, rng.uniform(-1, 1, k), rng.uniform(0.5, 6, (k, 3)), rng.uniform(-3, 3, k)]
    )
    np.testing.assert_array_equal(box_index(pts, boxes), points_in_boxes(pts, boxes))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 100.0), st.integers(1, 30))
def test_ground_heights_match_numpy(seed: int, q: float, min_points: int) -> None:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-10, 10, (800, 2)), rng.normal(-1.7, 0.3, 800)])
    centres, radii = rng.uniform(-10, 10, (6, 2)), rng.uniform(0.2, 3.0, 6)
    got = ground_heights(pts, centres, radii, q, min_points)
    for j in range(6):
        z = pts[np.hypot(*(pts[:, :2] - centres[j]).T) <= radii[j], 2]
        if len(z) < min_points:
            assert np.isnan(got[j])
        else:
            assert got[j] == np.percentile(z, q, method="lower")


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_range_cells_match_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-50, 50, (500, 3))
    keys, r = range_cells(xyz, 0.2, 0.45)
    az = np.floor((np.arctan2(xyz[:, 1], xyz[:, 0]) + np.pi) / np.deg2rad(0.2)).astype(np.int64)
    el = np.floor((np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])) + np.pi / 2) / np.deg2rad(0.45))
    np.testing.assert_array_equal(keys, az * (int(np.ceil(180 / 0.45)) + 1) + el.astype(np.int64))
    np.testing.assert_allclose(r, np.linalg.norm(xyz, axis=1), rtol=1e-12)


def test_nothing_to_paste_and_empty_scene(db: GTDatabase) -> None:
    p = make_pair()
    same = GTSampler(GTSampling(groups=(("Tram", 5),)), db)(p, np.random.default_rng(0))
    assert same is p
    bare = p.with_(
        boxes1=np.zeros((0, 7)),
        boxes2=np.zeros((0, 7)),
        track_ids1=[],
        track_ids2=[],
        classes1=[],
        classes2=[],
        lidar_t_SE3_lidar_tm1=None,
    )
    out = PairAugmentor(AugmentConfig(), db).augment(bare, np.random.default_rng(1))
    assert out.pasted1 is not None and out.pasted1.all() and len(out.boxes1) > 0
    assert out.track_ids1.min() == 0
    np.testing.assert_allclose(out.boxes2[:, 5], out.boxes1[:, 5])
    assert_pair_invariants(out)


def _car(x: float, y: float, yaw: float = 0.0) -> list[float]:
    return [x, y, GROUND_Z + 0.75, 4.0, 1.7, 1.5, yaw]


def test_accept_sampled_openpcdet_rule() -> None:
    scene = np.array([_car(10.0, 0.0)])
    cand = np.array(
        [
            _car(12.0, 1.0),  # overlaps the scene car: dropped
            _car(20.0, 0.0),  # free: kept
            _car(30.0, 0.0),  # overlaps the next one of its own group: both dropped, none moved
            _car(31.0, 0.5, 0.3),
            _car(20.5, 1.0),  # second group, overlaps kept candidate 1: dropped
            _car(30.5, 0.0),  # second group, overlaps only dropped candidates 2 and 3: kept
            _car(14.0, 0.0),  # touches the scene car edge to edge (intersection 0): kept
            _car(40.0, 0.0),  # free at t-1, but its t box hits the scene's t box: dropped
        ]
    )
    groups = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    at_t = cand.copy()
    scene_t = np.vstack([scene, _car(40.0, 3.0)])
    at_t[7, 1] = 2.0
    kept = accept_sampled(cand, at_t, scene, scene_t, groups)
    assert kept.tolist() == [1, 5, 6]
    # The candidates' own overlaps count in either frame: moved together at t, 1 and 6 now collide.
    at_t[6] = _car(21.0, 0.0)
    assert accept_sampled(cand, at_t, scene, scene_t, groups).tolist() == [1, 5]
    assert accept_sampled(cand[:0], at_t[:0], scene, scene_t, groups[:0]).tolist() == []
    assert accept_sampled(cand[:2], cand[:2], np.zeros((0, 7)), np.zeros((0, 7)), [0, 0]).tolist() == [0, 1]
    with pytest.raises(ValueError, match="ordered"):
        accept_sampled(cand, cand, scene, scene, groups[::-1])


def _two_car_db(path: Path) -> GTDatabase:
    """Two Car objects: row 0 at (10.5, 0.5) (over the scene car of :func:`_one_car_pair`), row 1 free."""
    boxes = np.array([_car(10.5, 0.5, 0.1), _car(25.0, -6.0, -0.7)])
    local = np.array([[1.0, 0.2, 0.1, 0.5], [-1.2, -0.3, -0.2, 0.25], [0.3, 0.6, 0.4, 0.75]] * 2)
    objects = pd.DataFrame(
        {"class": ["Car", "Car"], "difficulty": np.array([0, 0], dtype=np.int8), "num_points": [3, 3]}
    )
    objects["offset"] = [0, 3]
    objects["source"], objects["seq"], objects["frame"], objects["track_id"] = "object", "", [0, 1], -1
    for i, c in enumerate(BOX_COLUMNS):
        objects[c] = boxes[:, i]
    for c in ("truncated", "alpha", "x1", "y1", "x2", "y2"):
        objects[c] = 0.0
    objects["occluded"] = 0
    write_gtdb(path, objects, local.astype(np.float32), None, "object", path)
    return GTDatabase.open(path)


def test_original_placement_keeps_database_box_and_drops_collisions(tmp_path: Path) -> None:
    db = _two_car_db(tmp_path / "db")
    scene = np.array([_car(10.0, 0.0)])
    pair = make_pair().with_(
        boxes1=scene,
        boxes2=transform_boxes(EGO, scene),
        track_ids1=[3],
        track_ids2=[3],
        classes1=["Van"],
        classes2=["Van"],
    )
    still = (ClassMotion("Car", (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),)
    cfg = GTSampling(groups=(("Car", 3),), min_points=3, placement="original", ground=False, motions=still)
    out = GTSampler(cfg, db)(pair, np.random.default_rng(0))
    assert out.pasted1 is not None and int(out.pasted1.sum()) == 1
    np.testing.assert_array_equal(out.boxes1[out.pasted1][0], db.boxes([1])[0])
    np.testing.assert_allclose(out.boxes2[out.pasted2], transform_boxes(EGO, db.boxes([1])), atol=1e-12)
    pose = box_poses(db.boxes([1]))[0]
    pasted = out.points1[-3:, :3].astype(np.float64)
    np.testing.assert_allclose(pasted, db.points(1)[:, :3] @ pose[:3, :3].T + pose[:3, 3], atol=1e-5)
    np.testing.assert_array_equal(out.points1[-3:, 3], db.points(1)[:, 3])


def _occlusion_reference(
    scene: np.ndarray, pasted: np.ndarray, owner: np.ndarray, az: float, el: float, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Brute force of the occlusion rule: cells from numpy's arctan2, every pair of points compared."""

    def cell(xyz: np.ndarray) -> np.ndarray:
        a = np.floor((np.arctan2(xyz[:, 1], xyz[:, 0]) + np.pi) / np.deg2rad(az))
        e = np.floor((np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])) + np.pi / 2) / np.deg2rad(el))
        return a.astype(np.int64) * 100_000 + e.astype(np.int64)

    cs, cp = cell(scene), cell(pasted)
    rs, rp = np.linalg.norm(scene, axis=1), np.linalg.norm(pasted, axis=1)
    same_sp = cs[:, None] == cp[None, :]
    same_pp = (cp[:, None] == cp[None, :]) & (owner[:, None] != owner[None, :])
    nearest_scene = np.where(same_sp, rs[:, None], np.inf).min(axis=0, initial=np.inf)
    nearest_other = np.where(same_pp, rp[None, :], np.inf).min(axis=1, initial=np.inf)
    keep_p = rp <= np.minimum(nearest_scene, nearest_other) + tol
    nearest_visible = np.where(same_sp & keep_p[None, :], rp[None, :], np.inf).min(axis=1, initial=np.inf)
    return rs <= nearest_visible + tol, keep_p


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(0.2, 0.45), (1.0, 2.0)]), st.booleans())
def test_occlusion_matches_brute_force(seed: int, cells: tuple[float, float], wrap: bool) -> None:
    """Scene and pasted points crowded into a few degrees (across azimuth +-180 deg when ``wrap``), so
    many share cells; the sector prefilter of the scene must not change a single answer."""
    rng = np.random.default_rng(seed)
    centre = np.pi if wrap else rng.uniform(-3, 3)

    def cloud(n: int, r: tuple[float, float]) -> np.ndarray:
        az = centre + rng.uniform(-0.05, 0.05, n)
        el = rng.uniform(-0.08, 0.02, n)
        d = rng.uniform(*r, n)
        return np.column_stack([d * np.cos(el) * np.cos(az), d * np.cos(el) * np.sin(az), d * np.sin(el)])

    far = rng.uniform(-60, 60, (200, 3))  # elsewhere: in no pasted cell
    scene = np.vstack([cloud(400, (3.0, 60.0)), far, np.zeros((1, 3))])
    pasted = cloud(150, (5.0, 40.0))
    owner = rng.integers(-1, 3, len(pasted)) * 7
    az, el = cells
    ks, kp = occlusion_keep(scene, pasted, owner, az, el, 0.3)
    ref_s, ref_p = _occlusion_reference(scene, pasted, owner, az, el, 0.3)
    np.testing.assert_array_equal(kp, ref_p)
    np.testing.assert_array_equal(ks, ref_s)
    near_keys, near_r = range_cells(scene, az, el, near=pasted)
    all_keys, all_r = range_cells(scene, az, el)
    shared = np.isin(all_keys, range_cells(pasted, az, el)[0])
    np.testing.assert_array_equal(near_keys[shared], all_keys[shared])
    np.testing.assert_array_equal(near_r[shared], all_r[shared])
    assert (near_keys[~shared] == -1).sum() > 0 and ((near_keys == -1) == np.isinf(near_r)).all()
