"""Pictures of flow labels: a pair seen from above (with a zoom on one moving object), and error against
yaw change. Each is written as PDF and PNG in the house style of :mod:`dft_data.plotting`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray

from dft_data.flow.check import CheckConfig, CheckResult, summarise_objects
from dft_data.flow.pairs import FramePair
from dft_data.geometry import transform_boxes
from dft_data.plotting import (
    AXIS,
    POINTS_T,
    SERIES,
    class_colour,
    draw_bev_boxes,
    line_handle,
    new_figure,
    save_figure,
    set_bev_axes,
    square_window,
    style,
)

MOVING_M = 0.05  # an object whose labels move it less than this (m) gets no motion arrow
MARKERS = ("o", "s", "^", "D", "v", "P")


def _track_classes(pair: FramePair) -> dict[int, str]:
    """Type of each track id of the pair (frame t's name where both frames have the track)."""
    out = {int(k): str(c) for k, c in zip(pair.track_ids1, pair.classes1, strict=True)}
    out.update({int(k): str(c) for k, c in zip(pair.track_ids2, pair.classes2, strict=True)})
    return out


def _motion_arrow(ax: Axes, start: NDArray[np.float64], end: NDArray[np.float64], width: float) -> None:
    ax.annotate("", xy=(end[0], end[1]), xytext=(start[0], start[1]),
                arrowprops={"arrowstyle": "-|>", "color": "black", "lw": width, "mutation_scale": 12,
                            "shrinkA": 0, "shrinkB": 0})


def plot_pair_bev(pair: FramePair, path: str | Path, extent_m: float | None = None,
                  arrows_per_object: int = 40, title: str = "") -> list[Path]:
    """PATH.pdf and PATH.png of a pair from above, in frame t's lidar coordinates; returns the paths.

    Left, the whole view: grey the points of t, in the colour of their object's type the labelled points
    of t-1 moved by their flow (``p + flow``), boxes at t-1 dashed (moved by the ego motion) and at t
    solid, and per moving object one black arrow: the mean of its labels' own motion (from where its points
    would be if static, the ego motion applied, to ``p + flow``). Right, a zoom on the moving object with the
    most labelled points: its points at t-1 (hollow, ego motion applied), at most ``arrows_per_object``
    per-point flow arrows and ``p + flow`` (filled). No zoom when no object moves.
    ``extent_m``: half width of the whole view (default: the boxes plus 5 m, at most 40 m).
    """
    if extent_m is None:
        reach = np.abs(pair.boxes2[:, :2]).max() + 5.0 if len(pair.boxes2) else 40.0
        extent_m = float(min(reach, 40.0))
    if pair.point_track_id is None:
        raise ValueError("plot_pair_bev needs the pair's point track ids (a pair of load_pair)")
    ego = pair.lidar_t_SE3_lidar_tm1
    p1 = pair.points1[:, :3].astype(np.float64)
    start = ego.transform_from(p1) if ego is not None else p1
    end = p1 + pair.flow
    classes = _track_classes(pair)
    tracks = {int(k): np.flatnonzero((pair.point_track_id == k) & pair.valid)
              for k in np.unique(pair.point_track_id[pair.point_track_id >= 0])}
    tracks = {k: sel for k, sel in tracks.items() if len(sel)}
    motion = {k: (start[sel].mean(axis=0), end[sel].mean(axis=0)) for k, sel in tracks.items()}
    moving = [k for k, (a, b) in motion.items() if np.linalg.norm(b - a) >= MOVING_M]
    zoom = max(moving, key=lambda k: (len(tracks[k]), -k)) if moving else None
    boxes1 = transform_boxes(ego, pair.boxes1) if ego is not None and len(pair.boxes1) else pair.boxes1

    def draw_scene(ax: Axes, point_size: float, arrows: bool) -> None:
        ax.scatter(pair.points2[:, 0], pair.points2[:, 1], s=point_size, c=POINTS_T, linewidths=0,
                   rasterized=True)
        for k, sel in tracks.items():
            ax.scatter(end[sel, 0], end[sel, 1], s=3 * point_size, color=class_colour(classes.get(k, "")),
                       linewidths=0, rasterized=True)
        draw_bev_boxes(ax, boxes1, [class_colour(classes.get(int(k), "")) for k in pair.track_ids1], "--")
        draw_bev_boxes(ax, pair.boxes2, [class_colour(classes.get(int(k), "")) for k in pair.track_ids2], "-")
        if arrows:
            for k in moving:
                _motion_arrow(ax, *motion[k], width=1.4)

    with style():
        fig = new_figure(13.0 if zoom is not None else 7.5, 7.6)
        axes = fig.subplots(1, 2 if zoom is not None else 1, squeeze=False)[0]
        near = np.abs(pair.points2[:, :2]).max(axis=1) <= extent_m
        overview = axes[0]
        draw_scene(overview, 0.3, arrows=True)
        set_bev_axes(overview, (-extent_m, extent_m), (-extent_m, extent_m))
        overview.set_title(f"whole view: {len(tracks)} labelled objects, {len(moving)} moving, "
                           f"{int(near.sum()):,} points of t")
        handles = [line_handle(POINTS_T, "none", "o", "points of frame t", 4)]
        for name in sorted({classes.get(k, "") for k in tracks}):
            handles.append(line_handle(class_colour(name), "none", "o", f"{name}: p + flow", 4))
        handles += [line_handle("black", "--", label="box at t-1 (ego motion applied)"),
                    line_handle("black", "-", label="box at t")]
        if zoom is not None:  # some object moves
            arrow = r"$\rightarrow$"
            handles.append(line_handle("black", "none", arrow, "object motion (mean of its labels)", 14))
            ax = axes[1]
            sel = tracks[zoom]
            xlim, ylim = square_window(np.vstack([start[sel, :2], end[sel, :2]]), margin_m=1.5)
            overview.plot([xlim[0], xlim[1], xlim[1], xlim[0], xlim[0]],
                          [ylim[0], ylim[0], ylim[1], ylim[1], ylim[0]], ":", color="black", linewidth=1.2)
            draw_scene(ax, 4.0, arrows=False)
            colour = class_colour(classes.get(zoom, ""))
            ax.scatter(start[sel, 0], start[sel, 1], s=14, facecolors="none", edgecolors=colour,
                       linewidths=0.7, rasterized=True)
            rng = np.random.default_rng(0)
            pick = np.sort(sel if len(sel) <= arrows_per_object else rng.choice(sel, arrows_per_object,
                                                                               replace=False))
            d = end[pick] - start[pick]
            ax.quiver(start[pick, 0], start[pick, 1], d[:, 0], d[:, 1], color="black", angles="xy",
                      scale_units="xy", scale=1.0, width=0.0025, headwidth=4, headlength=5)
            set_bev_axes(ax, xlim, ylim)
            moved = float(np.linalg.norm(motion[zoom][1] - motion[zoom][0]))
            ax.set_title(f"zoom (dotted square): track {zoom} ({classes.get(zoom, '?')}), {len(sel)} points, "
                         f"moves {moved:.2f} m")
            handles += [line_handle(colour, "none", "o", "object point at t-1 (ego motion applied)", 5,
                                    hollow=True),
                        line_handle("black", "none", r"$\rightarrow$", "its flow (per point)", 12),
                        line_handle("black", ":", label="zoom window")]
        ego_note = "" if ego is not None else " (ego motion unknown: not removed from the arrows)"
        fig.suptitle((title or "flow labels from above") + ego_note)
        fig.legend(handles=handles, loc="outside lower center", ncol=len(axes) * 2, frameon=False)
        return save_figure(fig, path)


def plot_error_vs_yaw(result: CheckResult, path: str | Path,
                      config: CheckConfig = CheckConfig()) -> list[Path]:
    """PATH.pdf and PATH.png: per object and pair, EPE3D against simulator truth (with truth) and the
    nearest-neighbour residual to frame t against |yaw change|, one colour and marker per source, with each
    source's mean per yaw bin as a line; log error axis. Returns the paths, [] (nothing written) when
    there are no objects."""
    objects = result.objects
    if objects.empty:
        return []
    summary = summarise_objects(objects, config)
    panels = [("epe3d", "epe3d_mean", AXIS["epe"] + " vs simulator truth")] if result.has_truth else []
    panels.append(("residual_m", "residual_mean", AXIS["residual"] + " of p + flow to frame t"))
    with style():
        fig = new_figure(6.0 * len(panels) + 0.5, 5.2)
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        handles = []
        for ax, (column, mean_column, ylabel) in zip(axes, panels, strict=True):
            hidden = 0
            for i, (src, g) in enumerate(objects.groupby("source", sort=False)):
                colour, marker = SERIES[i % len(SERIES)], MARKERS[i % len(MARKERS)]
                value = g[column].to_numpy(dtype=np.float64)
                ok = value > 0
                hidden += int((~ok).sum())
                ax.scatter(g["yaw_change_deg"].to_numpy()[ok], value[ok], s=14, alpha=0.6, marker=marker,
                           facecolors="none", edgecolors=colour, linewidths=0.8)
                s = summary[summary["source"] == src]
                ax.plot(s["yaw_mean_deg"], s[mean_column], "-", marker=marker, color=colour, linewidth=1.8,
                        markersize=6, markeredgecolor="white")
                if ax is axes[0]:
                    handles += [
                        line_handle(colour, "none", marker, f"{src}: one object, one pair", 5, hollow=True),
                        line_handle(colour, "-", marker, f"{src}: mean per yaw bin"),
                    ]
            ax.set_yscale("log")
            ax.set_xlabel(AXIS["yaw"] + " between the lidar frames")
            ax.set_ylabel(ylabel)
            ax.grid(True, which="major", alpha=0.35)
            ax.grid(True, which="minor", alpha=0.12)
            if hidden:
                ax.text(0.99, 0.01, f"{hidden} objects at 0 m not drawn (log axis)", transform=ax.transAxes,
                        ha="right", va="bottom", fontsize=8)
        fig.suptitle("flow label error against the object's yaw change")
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False)
        return save_figure(fig, path)
