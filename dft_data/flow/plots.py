"""Pictures of flow labels: a pair seen from above, and error against yaw change.

Figures are plain ``matplotlib.figure.Figure`` objects rendered by the Agg canvas (no pyplot state, no
display needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dft_data.atomic import atomic_path
from dft_data.flow.check import CheckConfig, CheckResult, summarise_objects
from dft_data.flow.pairs import FramePair
from dft_data.geometry import SE3, bev_corners, transform_boxes


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def track_colour(track_id: int) -> tuple[float, float, float, float]:
    """A stable colour per track id (tab20)."""
    return colormaps["tab20"](int(track_id) % 20)


def plot_pair_bev(pair: FramePair, path: str | Path, extent_m: float | None = None,
                  arrows_per_object: int = 40, title: str = "") -> None:
    """BEV PNG of a pair in frame t's lidar coordinates.

    Grey: the points of t. Arrows, coloured by object: from where each labelled point of t-1 would be if
    it were static (the ego motion applied; itself when unknown) to ``p + flow``, i.e. the object's own
    motion, at most ``arrows_per_object`` per object. Boxes: t-1 dashed (moved by the ego motion), t solid.
    ``extent_m``: half width of the view (default: the boxes plus 5 m, at most 40 m).
    """
    if extent_m is None:
        reach = np.abs(pair.boxes2[:, :2]).max() + 5.0 if len(pair.boxes2) else 40.0
        extent_m = float(min(reach, 40.0))
    ego = SE3.from_matrix(pair.lidar_t_SE3_lidar_tm1)
    p1 = pair.points1[:, :3].astype(np.float64)
    start = ego.transform_from(p1) if pair.ego_known else p1
    end = p1 + pair.flow
    fig = _figure(8, 8)
    ax = fig.subplots()
    near2 = np.abs(pair.points2[:, :2]).max(axis=1) <= extent_m
    ax.scatter(pair.points2[near2, 0], pair.points2[near2, 1], s=0.2, c="0.6", linewidths=0)
    rng = np.random.default_rng(0)
    for k in np.unique(pair.point_track_id[pair.point_track_id >= 0]):
        sel = np.flatnonzero((pair.point_track_id == k) & pair.valid)
        if len(sel) == 0:
            continue
        c = track_colour(int(k))
        ax.scatter(end[sel, 0], end[sel, 1], s=1.0, color=c, linewidths=0)
        pick = sel if len(sel) <= arrows_per_object else rng.choice(sel, arrows_per_object, replace=False)
        d = end[pick] - start[pick]
        ax.quiver(start[pick, 0], start[pick, 1], d[:, 0], d[:, 1], color=c, angles="xy", scale_units="xy",
                  scale=1.0, width=0.003, headwidth=4)
    boxes1 = transform_boxes(ego, pair.boxes1) if pair.ego_known and len(pair.boxes1) else pair.boxes1
    for boxes, ids, style in ((boxes1, pair.track_ids1, "--"), (pair.boxes2, pair.track_ids2, "-")):
        for corners, k in zip(bev_corners(boxes) if len(boxes) else [], ids, strict=True):
            ring = np.vstack([corners, corners[:1]])
            ax.plot(ring[:, 0], ring[:, 1], style, color=track_colour(int(k)), linewidth=1.0)
    ax.set_xlim(-extent_m, extent_m)
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, lidar t)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "flow labels: object motion (arrows), boxes t-1 dashed / t solid")
    _save(fig, Path(path))


def plot_error_vs_yaw(result: CheckResult, path: str | Path, config: CheckConfig = CheckConfig()) -> None:
    """PNG: per object, EPE3D (with truth) or the NN residual (without) against |yaw change|, per source,
    with the per-bin means as lines; log scale."""
    objects = result.objects
    column = "epe3d" if result.has_truth else "residual_m"
    fig = _figure(8, 5)
    ax = fig.subplots()
    summary = summarise_objects(objects, config)
    for i, (src, g) in enumerate(objects.groupby("source", sort=False)):
        colour = colormaps["tab10"](i)
        ok = g[column].to_numpy() > 0
        ax.scatter(g["yaw_change_deg"][ok], g[column][ok], s=6, alpha=0.4, color=colour, linewidths=0)
        s = summary[summary["source"] == src]
        mid = s["yaw_mean_deg"].to_numpy()
        mean = s["epe3d_mean" if result.has_truth else "residual_mean"].to_numpy()
        ax.plot(mid, mean, "-o", color=colour, label=f"{src} (bin mean)")
    ax.set_yscale("log")
    ax.set_xlabel("|yaw change| of the object between the lidar frames (deg)")
    ax.set_ylabel("EPE3D vs simulator truth (m)" if result.has_truth else "NN residual to frame t (m)")
    ax.set_title("flow label error against yaw change")
    ax.grid(True, which="both", alpha=0.3)
    if len(objects):
        ax.legend()
    _save(fig, Path(path))

