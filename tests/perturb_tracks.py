"""A perturbed copy of ground truth, written as a tracker result: the evaluation harness's test and benchmark
input (test code, not part of the package: ``benchmarks/bench_eval.py`` imports it from here too).

From label_02 rows: DontCare rows are left out, a share of the rows is dropped, image and 3D boxes are
jittered, some tracks switch to a fresh id from a random frame on, some pairs of tracks swap ids from a
random frame on, and false positives (shifted copies of real boxes under new ids) are added. Scores are
high for kept rows and low for false positives, so score thresholds (sAMOTA) have something to find.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dft_bench.eval.data import TrackRows

_IMAGE_W, _IMAGE_H = 1242.0, 375.0


@dataclass(frozen=True)
class Perturbation:
    """Shares and magnitudes of the changes (pixels, metres, radians)."""

    drop: float = 0.1
    jitter_px: float = 3.0
    jitter_m: float = 0.15
    jitter_dim: float = 0.05
    jitter_yaw: float = 0.05
    new_id: float = 0.05
    swap_pairs: int = 2
    false_positives: float = 0.05


def perturbed_result(rows: TrackRows, rng: np.random.Generator, p: Perturbation = Perturbation()) -> str:
    """KITTI tracking result text (18 columns) of a perturbed copy of the ground-truth ``rows``."""
    keep = (rows.type != "dontcare") & (rows.track_id >= 0) & (rng.random(len(rows)) >= p.drop)
    r = rows.take(keep)
    n = len(r)
    ids = r.track_id.copy()
    tracks = np.unique(ids)
    next_id = int(ids.max(initial=0)) + 1
    for t in tracks[rng.random(tracks.size) < p.new_id]:
        frames = r.frame[ids == t]
        start = rng.integers(frames.min(), frames.max() + 1)
        ids[(r.track_id == t) & (r.frame >= start)] = next_id
        next_id += 1
    for _ in range(p.swap_pairs if tracks.size >= 2 else 0):
        a, b = rng.choice(tracks, size=2, replace=False)
        start = rng.integers(0, int(r.frame.max(initial=0)) + 1)
        in_a = (ids == a) & (r.frame >= start)
        in_b = (ids == b) & (r.frame >= start)
        ids[in_a], ids[in_b] = b, a
    box2d = np.clip(r.box2d + rng.normal(0.0, p.jitter_px, (n, 4)), 0.0, [_IMAGE_W, _IMAGE_H] * 2)
    loc = r.location + rng.normal(0.0, p.jitter_m, (n, 3))
    hwl = r.hwl * (1.0 + rng.normal(0.0, p.jitter_dim, (n, 3)))
    ry = r.ry + rng.normal(0.0, p.jitter_yaw, n)
    score = rng.uniform(0.5, 1.0, n)

    n_fp = int(round(p.false_positives * n))
    src = rng.integers(0, n, n_fp) if n else np.zeros(0, dtype=np.int64)
    shift_px = rng.choice([-1.0, 1.0], n_fp) * rng.uniform(150.0, 300.0, n_fp)
    fp_box = box2d[src].copy()
    fp_box[:, [0, 2]] = np.clip(fp_box[:, [0, 2]] + shift_px[:, None], 0.0, _IMAGE_W)
    fp_loc = loc[src] + np.column_stack([rng.choice([-1.0, 1.0], n_fp) * rng.uniform(4.0, 8.0, n_fp),
                                         np.zeros(n_fp), np.zeros(n_fp)])
    fp_ids = np.arange(next_id, next_id + n_fp)
    out = {
        "frame": np.concatenate([r.frame, r.frame[src]]),
        "id": np.concatenate([ids, fp_ids]),
        "type": np.concatenate([r.type, r.type[src]]),
        "trunc": np.concatenate([r.truncation, r.truncation[src]]),
        "occ": np.concatenate([r.occlusion, r.occlusion[src]]),
        "box2d": np.concatenate([box2d, fp_box]),
        "hwl": np.concatenate([hwl, hwl[src]]),
        "loc": np.concatenate([loc, fp_loc]),
        "ry": np.concatenate([ry, ry[src]]),
        "score": np.concatenate([score, rng.uniform(0.0, 0.6, n_fp)]),
    }
    order = np.argsort(out["frame"], kind="stable")
    lines = []
    for i in order:
        b, d, c = out["box2d"][i], out["hwl"][i], out["loc"][i]
        alpha = out["ry"][i] - np.arctan2(c[0], c[2])
        lines.append(
            f"{out['frame'][i]} {out['id'][i]} {out['type'][i].capitalize()} "
            f"{out['trunc'][i]} {out['occ'][i]} "
            f"{alpha:.6f} {b[0]:.6f} {b[1]:.6f} {b[2]:.6f} {b[3]:.6f} {d[0]:.6f} {d[1]:.6f} {d[2]:.6f} "
            f"{c[0]:.6f} {c[1]:.6f} {c[2]:.6f} {out['ry'][i]:.6f} {out['score'][i]:.6f}"
        )
    return "".join(line + "\n" for line in lines)
