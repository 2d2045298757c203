"""Bird's-eye-view previews of augmented pairs: both frames overlaid, pasted objects highlighted, flow
arrows on a subsample of object points."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from dft_data.atomic import atomic_path  # noqa: E402
from dft_data.augment.sample import AugmentedPair  # noqa: E402
from dft_data.geometry import bev_corners, points_in_boxes  # noqa: E402


def save_preview(
    path: str | Path, pair: AugmentedPair, title: str = "", extent_m: float = 50.0, max_arrows: int = 400
) -> None:
    """Write a BEV PNG of ``pair``: frame t-1 points dark grey over frame t points blue, scene boxes of
    t-1 / t solid / dashed black, pasted boxes red / orange, flow arrows (green) from object points of t-1.
    The arrow subsample is every k-th object point (deterministic)."""
    fig, ax = plt.subplots(figsize=(9, 9), dpi=100)
    for pts, color in ((pair.points2, "tab:blue"), (pair.points1, "0.3")):
        near = (np.abs(pts[:, 0]) < extent_m) & (np.abs(pts[:, 1]) < extent_m)
        ax.scatter(pts[near, 0], pts[near, 1], s=0.15, c=color, linewidths=0, alpha=0.5)
    pasted1 = pair.pasted1 if pair.pasted1 is not None else np.zeros(len(pair.boxes1), dtype=bool)
    pasted2 = pair.pasted2 if pair.pasted2 is not None else np.zeros(len(pair.boxes2), dtype=bool)
    for boxes, pasted, style, hot in (
        (pair.boxes1, pasted1, "-", "red"),
        (pair.boxes2, pasted2, "--", "orange"),
    ):
        for corners, is_pasted in zip(bev_corners(boxes) if len(boxes) else [], pasted, strict=True):
            ax.add_patch(
                Polygon(
                    corners,
                    closed=True,
                    fill=False,
                    linestyle=style,
                    linewidth=1.4 if is_pasted else 0.8,
                    edgecolor=hot if is_pasted else "black",
                )
            )
    obj = np.flatnonzero((points_in_boxes(pair.points1, pair.boxes1) >= 0) & pair.valid)
    if len(obj):
        obj = obj[:: max(1, len(obj) // max_arrows)]
        p, f = pair.points1[obj], pair.flow[obj]
        ax.quiver(
            p[:, 0],
            p[:, 1],
            f[:, 0],
            f[:, 1],
            angles="xy",
            scale_units="xy",
            scale=1.0,
            color="tab:green",
            width=0.0015,
        )
    ax.set_xlim(-extent_m, extent_m)
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.set_title(title or f"{int(pasted1.sum())} pasted objects (red t-1, orange t), flow arrows green")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
