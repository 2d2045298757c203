"""Drawing one frame of a :class:`~dft_bench.viz.scene.ShowSequence`: from above (BEV) and on the image.

Styles: a tracker box in its track's colour (a stable colour per track id and type), its heading as a
line from the centre to the front, its id beside it and its trail (the last centres of the track);
ground truth of a shown class as a black dashed outline, other ground truth (van, truck, ...) as a grey
dotted one; a red cross on a false positive, a black ring on a missed ground-truth box, a magenta star
on an identity switch; lidar points as small grey dots; the ego vehicle as a black triangle at the lidar
origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon, Rectangle
from numpy.typing import NDArray

from dft_bench.viz.scene import NOT_SCORED, ShowSequence
from dft_data.geometry import bev_corners, project_boxes

_TAB20 = colormaps["tab20"]
# tab20 without its greys (indices 14, 15; ground-truth and points are grey) and reds (6, 7; false positives)
_PALETTE = tuple(_TAB20(i) for i in range(20) if i not in (6, 7, 14, 15))
_TYPE_CODE = {"car": 0, "pedestrian": 1, "cyclist": 2}

FP_STYLE = {"marker": "X", "color": "red", "markersize": 9, "markeredgecolor": "white",
            "markeredgewidth": 0.6}
MISS_STYLE = {"marker": "o", "markerfacecolor": "none", "markeredgecolor": "black", "markersize": 11,
              "markeredgewidth": 1.6, "color": "black"}
IDSW_STYLE = {"marker": "*", "color": "magenta", "markersize": 15, "markeredgecolor": "black",
              "markeredgewidth": 0.5}
GT_STYLE = {"edgecolor": "black", "linestyle": "--", "linewidth": 1.1, "facecolor": "none"}
OTHER_GT_STYLE = {"edgecolor": "0.55", "linestyle": ":", "linewidth": 1.0, "facecolor": "none"}


def track_colour(track_type: str, track_id: int) -> tuple[float, float, float, float]:
    """The stable RGBA colour of a track (the same id and type always get the same colour)."""
    code = _TYPE_CODE.get(track_type, 3)
    return _PALETTE[(int(track_id) * 5 + code * 3) % len(_PALETTE)]


@dataclass(frozen=True)
class View:
    """The BEV window in the lidar frame (m): x forward, y left."""

    x: tuple[float, float]
    y: tuple[float, float]

    @property
    def aspect(self) -> float:
        """Height / width of the window."""
        return (self.y[1] - self.y[0]) / (self.x[1] - self.x[0])


def choose_view(boxes: NDArray[np.float64], margin: float = 5.0) -> View:
    """A window around the centres of boxes (N, 7): x within [-20, 80], y within [-40, 40], at least 20 m
    each way and the y span at least 0.4 of the x span; 0-60 m forward x +-20 m without boxes."""
    if len(boxes) == 0:
        return View((0.0, 60.0), (-20.0, 20.0))
    x0 = max(-20.0, min(0.0, float(np.floor(boxes[:, 0].min() - margin))))
    x1 = min(80.0, max(x0 + 20.0, float(np.ceil(boxes[:, 0].max() + margin))))
    y0 = max(-40.0, float(np.floor(boxes[:, 1].min() - margin)))
    y1 = min(40.0, float(np.ceil(boxes[:, 1].max() + margin)))
    span = max(20.0, y1 - y0, 0.4 * (x1 - x0))
    mid = 0.5 * (y0 + y1)
    return View((x0, x1), (mid - span / 2, mid + span / 2))


def _trail(show: ShowSequence, row: int, frame: int, length: int) -> NDArray[np.float64]:
    """(K, 2) BEV centres of the row's track over frames frame-length+1 .. frame, in frame order."""
    t = show.trk
    same = (t.track_id == t.track_id[row]) & (t.type == t.type[row]) & (t.frame <= frame)
    same &= t.frame > frame - length
    idx = np.flatnonzero(same)
    return show.trk_boxes[idx[np.argsort(t.frame[idx], kind="stable")], :2]


def draw_bev(
    ax: Axes,
    show: ShowSequence,
    frame: int,
    view: View,
    points: NDArray[np.floating] | None = None,
    trail: int = 10,
) -> None:
    """Draw a frame from above on ``ax`` (lidar frame; x forward to the right, y left upwards)."""
    if points is not None and len(points):
        p = np.asarray(points)[:, :2]
        inside = (p[:, 0] >= view.x[0]) & (p[:, 0] <= view.x[1])
        inside &= (p[:, 1] >= view.y[0]) & (p[:, 1] <= view.y[1])
        ax.scatter(p[inside, 0], p[inside, 1], s=1.5, c="0.6", marker=".", linewidths=0, rasterized=True,
                   zorder=1)
    ax.plot([0.0], [0.0], marker=">", color="black", markersize=8, linestyle="none", zorder=5)
    for r in show.gt_rows(frame):
        style = GT_STYLE if show.gt_match[r] != NOT_SCORED else OTHER_GT_STYLE
        ax.add_patch(Polygon(bev_corners(show.gt_boxes[r : r + 1])[0], closed=True, zorder=5, **style))
        if show.gt_match[r] == -1:
            ax.plot(*show.gt_boxes[r, :2], linestyle="none", zorder=6, **MISS_STYLE)
    for r in show.trk_rows(frame):
        colour = track_colour(str(show.trk.type[r]), int(show.trk.track_id[r]))
        box = show.trk_boxes[r]
        ax.add_patch(Polygon(bev_corners(box[None])[0], closed=True, facecolor=(*colour[:3], 0.25),
                             edgecolor=colour, linewidth=1.6, zorder=4))
        front = box[:2] + 0.5 * box[3] * np.array([np.cos(box[6]), np.sin(box[6])])
        ax.plot([box[0], front[0]], [box[1], front[1]], color=colour, linewidth=1.4, zorder=4)
        path = _trail(show, r, frame, trail)
        if len(path) > 1:
            ax.plot(path[:, 0], path[:, 1], color=colour, linewidth=1.0, marker=".", markersize=3, zorder=4)
        ax.annotate(str(int(show.trk.track_id[r])), (box[0], box[1]), xytext=(4, 4),
                    textcoords="offset points", fontsize=7.5, color=colour, zorder=7, clip_on=True,
                    fontweight="bold")
        if show.trk_match[r] == -1:
            ax.plot(box[0], box[1], linestyle="none", zorder=6, **FP_STYLE)
        if show.trk_idsw[r]:
            ax.plot(box[0], box[1], linestyle="none", zorder=6, **IDSW_STYLE)
    ax.set_xlim(*view.x)
    ax.set_ylim(*view.y)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.grid(True, linewidth=0.3, color="0.85")


def draw_image(ax: Axes, show: ShowSequence, frame: int, image: NDArray[np.floating]) -> None:
    """Draw the camera image with the frame's boxes projected with P2 (clipped 2D hulls of the corners)."""
    h, w = image.shape[:2]
    ax.imshow(image, interpolation="nearest")

    def boxes2d(boxes: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        xyxy, _, visible = project_boxes(boxes, show.calib.cam_from_lidar, show.calib.P2, (w, h))
        return xyxy, visible

    g = show.gt_rows(frame)
    gxy, gvis = boxes2d(show.gt_boxes[g])
    for r, b, vis in zip(g, gxy, gvis, strict=True):
        if not vis:
            continue
        style = GT_STYLE if show.gt_match[r] != NOT_SCORED else OTHER_GT_STYLE
        ax.add_patch(Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], zorder=3, **style))
        if show.gt_match[r] == -1:
            ax.plot(0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]), linestyle="none", **MISS_STYLE)
    t = show.trk_rows(frame)
    txy, tvis = boxes2d(show.trk_boxes[t])
    for r, b, vis in zip(t, txy, tvis, strict=True):
        if not vis:
            continue
        colour = track_colour(str(show.trk.type[r]), int(show.trk.track_id[r]))
        ax.add_patch(Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], facecolor="none", edgecolor=colour,
                               linewidth=1.6, zorder=2))
        ax.text(b[0], b[1] - 3, str(int(show.trk.track_id[r])), color=colour, fontsize=7.5, fontweight="bold",
                clip_on=True, bbox={"facecolor": "white", "alpha": 0.7, "pad": 0.6, "linewidth": 0})
        centre = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]))
        if show.trk_match[r] == -1:
            ax.plot(*centre, linestyle="none", **FP_STYLE)
        if show.trk_idsw[r]:
            ax.plot(*centre, linestyle="none", **IDSW_STYLE)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_axis_off()


def legend_handles(has_gt: bool, has_points: bool, trail: int, sim_name: str, iou: float) -> list:
    """Proxy artists naming every colour and marker used."""
    handles: list = [
        Patch(facecolor=(*_PALETTE[0][:3], 0.25), edgecolor=_PALETTE[0], linewidth=1.6,
              label="tracker box: colour = track id (number = id), line = heading"),
        Line2D([], [], color=_PALETTE[2], marker=".", markersize=3, linewidth=1.0,
               label=f"trail: the track's last {trail} centres"),
    ]
    if has_gt:
        handles += [
            Patch(label="ground truth (car, pedestrian, cyclist)", **GT_STYLE),
            Patch(label="other ground truth (van, truck, ...; not matched)", **OTHER_GT_STYLE),
            Line2D([], [], linestyle="none", label=f"false positive (no {sim_name} IoU >= {iou:g} match)",
                   **FP_STYLE),
            Line2D([], [], linestyle="none", label="miss (ground truth without a match)", **MISS_STYLE),
            Line2D([], [], linestyle="none", label="identity switch (object taken over by this id)",
                   **IDSW_STYLE),
        ]
    if has_points:
        handles.append(Line2D([], [], linestyle="none", marker=".", color="0.6", markersize=5,
                              label="lidar points"))
    handles.append(Line2D([], [], linestyle="none", marker=">", color="black", markersize=8,
                          label="ego vehicle (lidar origin)"))
    return handles
