"""The sparse Identity metric (IDF1 in linear memory) against TrackEval's dense Identity: random sequences
(ids, overlaps with ties, thresholds), sequence combination, a hand-computed case, a brute-force matching,
a real KITTI sequence with many false-positive ids, and ~30,000 tracker ids in bounded memory."""

from __future__ import annotations

import itertools
import tracemalloc
from pathlib import Path

import numpy as np
import trackeval
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix

from dft_bench.eval.config import CLASS_RULES, EvalConfig
from dft_bench.eval.data import read_tracking_file, sequence_lengths
from dft_bench.eval.identity import SparseIdentity, max_matching_weight
from dft_bench.eval.kitti3d import scored_sequence
from dft_bench.eval.preprocess import preprocess_sequence
from dft_data.kitti.root import TrackingRoot

FIELDS = ("IDTP", "IDFN", "IDFP", "IDR", "IDP", "IDF1")


def _reference(threshold: float):
    return trackeval.metrics.Identity({"THRESHOLD": threshold, "PRINT_CONFIG": False})


def _random_sequence(rng: np.random.Generator) -> dict:
    """TrackEval's data dict of a random sequence: ids drawn per frame, similarities on a coarse grid so
    that scores tie with each other and with the thresholds; empty frames, all-empty sides sometimes."""
    n_gt, n_trk, frames = int(rng.integers(0, 7)), int(rng.integers(0, 9)), int(rng.integers(1, 10))
    gt_ids, trk_ids, sims = [], [], []
    for _ in range(frames):
        g = rng.permutation(n_gt)[: rng.integers(0, n_gt + 1)]
        t = rng.permutation(n_trk)[: rng.integers(0, n_trk + 1)]
        gt_ids.append(g)
        trk_ids.append(t)
        sims.append(rng.choice([0.0, 0.2, 0.4, 0.5, 0.5, 0.6, 0.8, 1.0], size=(len(g), len(t))))
    return {"gt_ids": gt_ids, "tracker_ids": trk_ids, "similarity_scores": sims, "num_gt_ids": n_gt,
            "num_tracker_ids": n_trk, "num_gt_dets": sum(map(len, gt_ids)),
            "num_tracker_dets": sum(map(len, trk_ids)), "num_timesteps": frames}


def _assert_equal(ours: dict, ref: dict) -> None:
    for f in FIELDS:
        assert ours[f] == ref[f], (f, ours, ref)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.2, 0.4, 0.5, 0.6, 1.0]))
def test_equals_trackeval_identity_on_random_sequences(seed: int, threshold: float) -> None:
    rng = np.random.default_rng(seed)
    seqs = {f"{i:04d}": _random_sequence(rng) for i in range(3)}
    ours, ref = SparseIdentity(threshold), _reference(threshold)
    ours_res = {s: ours.eval_sequence(d) for s, d in seqs.items()}
    ref_res = {s: ref.eval_sequence(d) for s, d in seqs.items()}
    for s in seqs:
        _assert_equal(ours_res[s], ref_res[s])
    _assert_equal(ours.combine_sequences(ours_res), ref.combine_sequences(ref_res))


def test_hand_computed_id_switch() -> None:
    """One object over 4 frames, tracked by id 0 in frames 0-1 and id 1 in frames 2-3: IDTP 2 (either
    half), IDFN 2, IDFP 2, IDF1 = 2 / (2 + 1 + 1) = 0.5; a stray id overlapping nothing is an IDFP."""
    one = np.ones((1, 1))
    data = {"gt_ids": [np.array([0])] * 4, "tracker_ids": [np.array([0]), np.array([0]), np.array([1]),
                                                           np.array([1, 2])],
            "similarity_scores": [one, one, one, np.array([[1.0, 0.0]])], "num_gt_ids": 1,
            "num_tracker_ids": 3, "num_gt_dets": 4, "num_tracker_dets": 5}
    res = SparseIdentity(0.5).eval_sequence(data)
    assert (res["IDTP"], res["IDFN"], res["IDFP"]) == (2, 2, 3)
    assert res["IDF1"] == 2 / (2 + 1 + 1.5)
    assert res["IDR"] == 0.5 and res["IDP"] == 2 / 5


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_matching_weight_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows, cols = int(rng.integers(1, 5)), int(rng.integers(1, 6))
    counts = rng.integers(0, 4, size=(rows, cols)) * (rng.random((rows, cols)) < 0.5)
    small, large = sorted((rows, cols))
    mat = counts if rows <= cols else counts.T
    best = max(sum(int(mat[i, j]) for i, j in enumerate(perm))
               for perm in itertools.permutations(range(large), small))
    assert max_matching_weight(csr_matrix(counts)) == best


def _with_false_positive_ids(text: str, per_row: int, rng: np.random.Generator) -> str:
    """A result file: the label rows (with scores) and ``per_row`` shifted copies of each Car / Pedestrian
    row, each copy under an id of its own."""
    lines, next_id = [], 100_000
    for line in text.splitlines():
        parts = line.split()
        if parts[2] == "DontCare":
            continue
        lines.append(" ".join(parts) + " 1")
        if parts[2] not in ("Car", "Pedestrian"):
            continue
        box = np.array([float(v) for v in parts[6:10]])
        for _ in range(per_row):
            shifted = box + rng.normal(0.0, 0.15, 4) * np.tile(box[2:] - box[:2], 2)
            lines.append(" ".join([parts[0], str(next_id), *parts[2:6], *(f"{v:.2f}" for v in shifted),
                                   *parts[10:], "0.5"]))
            next_id += 1
    return "\n".join(lines) + "\n"


def test_equals_trackeval_on_a_real_sequence_with_many_ids(kitti_tracking: Path, tmp_path: Path) -> None:
    root = TrackingRoot(kitti_tracking)
    seq = "0014"
    n = sequence_lengths(root, [seq])[seq]
    gt = read_tracking_file(root.label_path(seq), n)
    path = tmp_path / f"{seq}.txt"
    path.write_text(_with_false_positive_ids(root.label_path(seq).read_text(), 2, np.random.default_rng(3)))
    trk = read_tracking_file(path, n)
    scored = scored_sequence(seq, n, "2d", gt, trk, None)
    datas = preprocess_sequence(scored, [CLASS_RULES["car"], CLASS_RULES["pedestrian"]], EvalConfig())
    for data in datas:
        assert data["num_tracker_ids"] > 2 * data["num_gt_ids"]
        ours = SparseIdentity(0.5).eval_sequence(data)
        _assert_equal(ours, _reference(0.5).eval_sequence(data))
        assert ours["IDTP"] > 0 and ours["IDFP"] > data["num_gt_dets"]  # most copies are kept, unmatched


def test_thirty_thousand_tracker_ids_in_bounded_memory() -> None:
    """~30,000 tracker ids (TrackEval's dense matrices: 2 x 30,150^2 x 8 bytes, 14.5 GB): each ground-truth
    box has its own track's box (similarity 1) and five false positives of fresh ids, overlapping it at
    random. The true tracks give every ground-truth id all its frames, the most possible, so IDTP is the
    number of ground-truth boxes."""
    rng = np.random.default_rng(0)
    frames, n_gt, per_frame = 750, 150, 8
    gt_ids, trk_ids, sims, next_id = [], [], [], n_gt
    for _ in range(frames):
        g = rng.choice(n_gt, per_frame, replace=False)
        fresh = np.arange(next_id, next_id + 5 * per_frame)
        next_id += fresh.size
        sim = np.hstack([np.eye(per_frame), rng.uniform(0.0, 1.0, (per_frame, fresh.size))])
        gt_ids.append(g)
        trk_ids.append(np.concatenate([g, fresh]))
        sims.append(sim)
    data = {"gt_ids": gt_ids, "tracker_ids": trk_ids, "similarity_scores": sims, "num_gt_ids": n_gt,
            "num_tracker_ids": next_id, "num_gt_dets": frames * per_frame,
            "num_tracker_dets": frames * per_frame * 6}
    assert next_id > 30_000
    tracemalloc.start()
    try:
        res = SparseIdentity(0.5).eval_sequence(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 500e6
    assert res["IDTP"] == frames * per_frame and res["IDFN"] == 0
    assert res["IDFP"] == frames * per_frame * 5
