"""Bird's-eye-view previews of augmented pairs: both frames overlaid, pasted objects highlighted, flow
arrows on a subsample of object points, and a zoom on one object where the arrows can be seen. Written as
PDF and PNG in the house style of :mod:`dft_data.plotting`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray

from dft_data.flow.pairs import FramePair
from dft_data.geometry import bev_corners, points_in_boxes
from dft_data.plotting import (
    OKABE_ITO,
    POINTS_TM1,
    draw_bev_boxes,
    line_handle,
    new_figure,
    save_figure,
    set_bev_axes,
    square_window,
    style,
)

FRAME_T = OKABE_ITO["sky_blue"]
PASTED_TM1 = OKABE_ITO["vermillion"]
PASTED_T = OKABE_ITO["purple"]
FLOW = OKABE_ITO["green"]
ZOOM_ARROWS = 60  # at most this many arrows on the zoomed object: each one stays visible


def _zoom_box(pair: FramePair, box_of: NDArray[np.int64], pasted1: NDArray[np.bool_]) -> int | None:
    """Index of the box of t-1 to zoom on: the pasted one with the most valid points, else any box's."""
    counts = np.bincount(box_of[(box_of >= 0) & pair.valid], minlength=len(pair.boxes1))
    for candidates in (np.flatnonzero(pasted1 & (counts > 0)), np.flatnonzero(counts > 0)):
        if len(candidates):
            return int(candidates[np.argmax(counts[candidates])])
    return None


def save_preview(
    path: str | Path, pair: FramePair, title: str = "", extent_m: float = 50.0, max_arrows: int = 400
) -> list[Path]:
    """Write PATH.pdf and PATH.png (a ``.png`` / ``.pdf`` suffix on ``path`` is dropped) of ``pair``;
    returns the paths. Left, the whole view (half width ``extent_m``): frame t-1 points dark grey over
    frame t points sky blue, scene boxes of t-1 / t solid / dashed black, pasted boxes of t-1 / t solid
    vermillion / dashed purple, flow arrows (green) from every k-th object point of t-1 (at most
    ``max_arrows``; deterministic). Right, a zoom on the pasted object with the most labelled points (else
    the scene object with the most), arrows on every k-th of its points (at most ``ZOOM_ARROWS``); no zoom
    without objects.
    """
    pasted1 = pair.pasted1 if pair.pasted1 is not None else np.zeros(len(pair.boxes1), dtype=bool)
    pasted2 = pair.pasted2 if pair.pasted2 is not None else np.zeros(len(pair.boxes2), dtype=bool)
    box_of = points_in_boxes(pair.points1, pair.boxes1)
    obj = np.flatnonzero((box_of >= 0) & pair.valid)
    zoom = _zoom_box(pair, box_of, pasted1)

    def draw(ax: Axes, arrows: NDArray[np.int64], point_size: float, arrow_width: float) -> None:
        for pts, colour in ((pair.points2, FRAME_T), (pair.points1, POINTS_TM1)):
            ax.scatter(pts[:, 0], pts[:, 1], s=point_size, c=colour, linewidths=0, alpha=0.6, rasterized=True)
        draw_bev_boxes(ax, pair.boxes1, [PASTED_TM1 if p else "black" for p in pasted1], "-")
        draw_bev_boxes(ax, pair.boxes2, [PASTED_T if p else "black" for p in pasted2], "--")
        if len(arrows):
            p, f = pair.points1[arrows], pair.flow[arrows]
            ax.quiver(p[:, 0], p[:, 1], f[:, 0], f[:, 1], angles="xy", scale_units="xy", scale=1.0,
                      color=FLOW, width=arrow_width, headwidth=4, headlength=5)

    with style():
        fig = new_figure(13.0 if zoom is not None else 7.5, 7.6)
        axes = fig.subplots(1, 2 if zoom is not None else 1, squeeze=False)[0]
        draw(axes[0], obj[:: max(1, -(-len(obj) // max_arrows))], 0.3, 0.0015)
        set_bev_axes(axes[0], (-extent_m, extent_m), (-extent_m, extent_m))
        axes[0].set_title(f"whole view: {int(pasted1.sum())} pasted objects, {len(pair.boxes1)} boxes at t-1")
        handles = [
            line_handle(POINTS_TM1, "none", "o", "points of frame t-1", 4),
            line_handle(FRAME_T, "none", "o", "points of frame t", 4),
            line_handle("black", "-", label="scene box at t-1"),
            line_handle("black", "--", label="scene box at t"),
            line_handle(PASTED_TM1, "-", label="pasted box at t-1"),
            line_handle(PASTED_T, "--", label="pasted box at t"),
            line_handle(FLOW, "none", r"$\rightarrow$", "flow of object points of t-1", 12),
        ]
        if zoom is not None:
            ax = axes[1]
            mine = np.flatnonzero((box_of == zoom) & pair.valid)
            same = np.flatnonzero(pair.track_ids2 == pair.track_ids1[zoom])
            corners = bev_corners(np.vstack([pair.boxes1[[zoom]], pair.boxes2[same[:1]]])).reshape(-1, 2)
            moved = pair.points1[mine, :2] + pair.flow[mine, :2]
            xlim, ylim = square_window(np.vstack([corners, moved]), margin_m=1.5)
            axes[0].plot([xlim[0], xlim[1], xlim[1], xlim[0], xlim[0]],
                         [ylim[0], ylim[0], ylim[1], ylim[1], ylim[0]], ":", color="black", linewidth=1.2)
            draw(ax, mine[:: max(1, -(-len(mine) // ZOOM_ARROWS))], 6.0, 0.003)
            set_bev_axes(ax, xlim, ylim)
            kind = "pasted" if pasted1[zoom] else "scene"
            ax.set_title(f"zoom (dotted square): {kind} {pair.classes1[zoom]}, "
                         f"track {pair.track_ids1[zoom]}, {len(mine)} points")
            handles.append(line_handle("black", ":", label="zoom window"))
        fig.suptitle(title or "augmented pair")
        fig.legend(handles=handles, loc="outside lower center", ncol=len(axes) * 2, frameon=False)
        return save_figure(fig, path)
