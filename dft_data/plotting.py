"""The house style of every figure: each one written as PDF and PNG, one resolution, one palette, the same
axis words in every command.

Figures are plain ``matplotlib.figure.Figure`` objects on the Agg canvas (no pyplot state, no display, safe
in worker processes). Draw inside :func:`style` so the fonts and line widths are the house ones.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from dft_data.atomic import atomic_path
from dft_data.geometry import bev_corners

DPI = 200
FORMATS = ("pdf", "png")

# Okabe & Ito's palette, safe for the common colour-vision deficiencies (and readable in grey scale
# thanks to the line styles and markers the plots add).
OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "purple": "#CC79A7",
}
# Sequence for series (sources, trackers): yellow left out, too light on white.
SERIES = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
POINTS_T = "0.55"  # grey of the frame-t points under everything
POINTS_TM1 = "0.2"

# One colour per KITTI type; others take SERIES colours in name order.
CLASS_COLOURS = {
    "Car": OKABE_ITO["blue"],
    "Van": OKABE_ITO["sky_blue"],
    "Truck": OKABE_ITO["purple"],
    "Pedestrian": OKABE_ITO["vermillion"],
    "Person_sitting": OKABE_ITO["orange"],
    "Cyclist": OKABE_ITO["green"],
    "Tram": OKABE_ITO["black"],
    "Misc": "#8C6D31",
}

AXIS = {
    "x": "x (m, forward)",
    "y": "y (m, left)",
    "yaw": "|yaw change| (deg)",
    "epe": "EPE3D (m)",
    "residual": "NN residual (m)",
}

RC = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "axes.grid": False,
    "savefig.dpi": DPI,
    "pdf.fonttype": 42,  # TrueType in the PDF: text stays text for journals' checks
}


@contextlib.contextmanager
def style() -> Iterator[None]:
    """The house rcParams for the figures drawn inside the block."""
    with matplotlib.rc_context(RC):
        yield


def new_figure(width_in: float, height_in: float) -> Figure:
    """An empty figure on the Agg canvas, laid out with the constrained layout engine."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path_without_suffix: str | Path) -> list[Path]:
    """Write ``fig`` as ``PATH.pdf`` and ``PATH.png`` (:data:`DPI`), each atomically; a ``.pdf`` / ``.png``
    suffix on the path is dropped first. The PDF carries no creation date, so the same figure gives the
    same bytes. Returns the paths written."""
    base = Path(path_without_suffix)
    if base.suffix.lower() in (".pdf", ".png"):
        base = base.with_suffix("")
    written = []
    for fmt in FORMATS:
        path = base.parent / f"{base.name}.{fmt}"
        metadata = {"CreationDate": None} if fmt == "pdf" else None
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=DPI, metadata=metadata)
        written.append(path)
    return written


def class_colour(name: str) -> str:
    """The colour of a KITTI type (:data:`CLASS_COLOURS`; other names a stable SERIES colour)."""
    if name in CLASS_COLOURS:
        return CLASS_COLOURS[name]
    return SERIES[sum(name.encode()) % len(SERIES)]


def draw_bev_boxes(ax: Axes, boxes: NDArray[np.float64], colours: Sequence[str], linestyle: str,
                   linewidth: float = 1.2) -> None:
    """Outline lidar boxes (M, 7) from above, one colour each."""
    if len(boxes) == 0:
        return
    for corners, colour in zip(bev_corners(boxes), colours, strict=True):
        ring = np.vstack([corners, corners[:1]])
        ax.plot(ring[:, 0], ring[:, 1], linestyle=linestyle, color=colour, linewidth=linewidth)


def set_bev_axes(ax: Axes, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    """Equal-aspect BEV axes in lidar coordinates with the house axis words."""
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel(AXIS["x"])
    ax.set_ylabel(AXIS["y"])


def square_window(xy: NDArray[np.floating], margin_m: float, min_half_m: float = 3.0
                  ) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square x / y limits around points (K, 2): their bounding box's centre, half width the larger
    half extent plus ``margin_m`` (at least ``min_half_m``)."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 + margin_m, min_half_m)
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


def line_handle(colour: str, linestyle: str = "-", marker: str = "", label: str = "",
                markersize: float = 6.0, hollow: bool = False) -> Line2D:
    """A legend entry for a style drawn without a label of its own (``linestyle="none"``: a marker)."""
    return Line2D([], [], color=colour, linestyle=linestyle, marker=marker, markersize=markersize,
                  markerfacecolor="none" if hollow else colour, label=label)
