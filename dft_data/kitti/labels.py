"""KITTI labels: tracking ``label_02/SSSS.txt`` (17 columns, results add an 18th ``score``) and object
``label_2/NNNNNN.txt`` (15 columns, results add a 16th), as pandas DataFrames or typed records, and their
conversion to and from lidar boxes.

Camera-frame columns: ``h w l`` (m), ``x y z`` the bottom centre in the rectified camera frame, ``ry``
about camera +y, ``alpha`` the observation angle, ``x1 y1 x2 y2`` the 2D box in image pixels. DontCare rows
carry track id -1 and dummy 3D values (-1000 / -10, or -1 dimensions in label_2); they are read and written
like any other row, and are the only rows allowed box dimensions <= 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.geometry import (
    KITTI_IMAGE_SIZE,
    alpha_from_ry,
    camera_to_lidar_boxes,
    lidar_to_camera_boxes,
    project_boxes,
)
from dft_data.kitti.calib import Calib

#: Types of the KITTI tracking labels (``Person`` is KITTI's person sitting) and of the object labels.
TRACKING_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person", "Cyclist", "Tram", "Misc", "DontCare")
OBJECT_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")

OBJECT_COLUMNS = ["type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
                  "h", "w", "l", "x", "y", "z", "ry"]
LABEL_COLUMNS = ["frame", "track_id", *OBJECT_COLUMNS]
_INT_COLUMNS = ("frame", "track_id", "occluded")


def read_rows(path: Path, sep: str | None = None) -> tuple[list[list[str]], list[int]]:
    """Tokens of each non-blank line of a text file and the lines' 1-based numbers."""
    try:
        text = path.read_text()
    except OSError as e:
        raise DftInputError(path, f"cannot read: {e.strerror}") from e
    except UnicodeDecodeError as e:
        raise DftInputError(path, "not a text file") from e
    rows: list[list[str]] = []
    linenos: list[int] = []
    for i, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            rows.append([t.strip() for t in line.split(sep)] if sep else line.split())
            linenos.append(i)
    return rows, linenos


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def float_block(path: Path, rows: list[list[str]], linenos: list[int], what: str) -> NDArray[np.float64]:
    """Parse equally long token rows (N, K) as finite float64; a bad value names its line."""
    if not rows:
        return np.zeros((0, 0))
    try:
        values = np.array(rows, dtype=np.float64)
    except ValueError:  # find the culprit with Python's parser, which also takes what numpy refuses
        parsed = []
        for row, lineno in zip(rows, linenos, strict=True):
            try:
                parsed.append([float(token) for token in row])
            except ValueError:
                token = next(t for t in row if not _is_float(t))
                raise DftInputError(path, f"non-numeric {what} value {token!r}", lineno) from None
        values = np.array(parsed, dtype=np.float64)
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        raise DftInputError(path, f"non-finite {what} value", linenos[int(np.argmax(bad))])
    return values


def check_integral(
    path: Path, values: NDArray[np.float64], linenos: list[int], name: str
) -> NDArray[np.int64]:
    """Integer column (N,) from parsed floats; a fractional value names its line."""
    bad = (values != np.round(values)) | (np.abs(values) > 2.0**53)
    if bad.any():
        raise DftInputError(path, f"{name} must be an integer", linenos[int(np.argmax(bad))])
    return values.astype(np.int64)


def _parse_labels(path: str | Path, columns: list[str], types: tuple[str, ...]) -> pd.DataFrame:
    path = Path(path)
    rows, linenos = read_rows(path)
    n = len(columns)
    if not rows:
        return _empty(columns)
    ncols = len(rows[0])
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != ncols or ncols not in (n, n + 1):
            raise DftInputError(
                path, f"expected {n} or {n + 1} columns (the same on every line), got {len(row)}", lineno
            )
    cols = columns + (["score"] if ncols == n + 1 else [])
    t = cols.index("type")
    type_col = [r[t] for r in rows]
    known = set(types)
    for name, lineno in zip(type_col, linenos, strict=True):
        if name not in known:
            raise DftInputError(path, f"unknown type {name!r} (expected one of {', '.join(types)})", lineno)
    values = float_block(path, [r[:t] + r[t + 1:] for r in rows], linenos, "label")
    numeric = [c for c in cols if c != "type"]
    data: dict[str, object] = {"type": type_col}
    for j, c in enumerate(numeric):
        col = check_integral(path, values[:, j], linenos, c) if c in _INT_COLUMNS else values[:, j]
        if c == "frame" and (col < 0).any():
            raise DftInputError(path, "frame must be >= 0", linenos[int(np.argmax(col < 0))])
        data[c] = col
    types = np.array(type_col)
    _check_dimensions(path, types, np.stack([data["h"], data["w"], data["l"]], axis=1), linenos)
    if "track_id" in cols:
        per_type = "score" in cols
        _check_unique_tracks(path, types, data["frame"], data["track_id"], per_type, linenos)
    return pd.DataFrame(data)[cols]


def _check_dimensions(
    path: Path, types: NDArray[np.str_], hwl: NDArray[np.float64], linenos: list[int]
) -> None:
    """Every object but DontCare (whose -1 / -1000 dummies are KITTI's convention) needs h, w, l > 0
    (types (N,), hwl (N, 3))."""
    bad = (types != "DontCare") & (hwl <= 0).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        h, w, l = hwl[i]  # noqa: E741  (KITTI's name for the length)
        raise DftInputError(
            path, f"box dimensions h w l must be > 0 for a {types[i]} row, got {h:g} {w:g} {l:g}", linenos[i]
        )


def _check_unique_tracks(
    path: Path,
    types: NDArray[np.str_],
    frames: NDArray[np.int64],
    track_ids: NDArray[np.int64],
    per_type: bool,
    linenos: list[int],
) -> None:
    """A track id (>= 0, DontCare rows aside) may appear at most once a frame; names the second line
    (types, frames, track_ids (N,), one per line).

    Ground truth (17 columns) numbers tracks across types, as KITTI does. Tracker results (18 columns,
    ``per_type``) are scored class by class, and per-class trackers such as AB3DMOT number each class on
    its own, so there the rule holds within a type."""
    rows = np.flatnonzero((types != "DontCare") & (track_ids >= 0))
    keys = [frames[rows], track_ids[rows]]
    if per_type:
        keys.append(np.unique(types[rows], return_inverse=True)[1])
    order = np.lexsort(keys[::-1])  # stable: the rows of one key stay in line order
    repeat = np.ones(max(len(rows) - 1, 0), dtype=bool)
    for k in keys:
        ks = k[order]
        repeat &= ks[1:] == ks[:-1]
    if not repeat.any():
        return
    by_key = rows[order]
    at = int(np.flatnonzero(repeat)[np.argmin(by_key[1:][repeat])]) + 1  # the earliest repeated line
    first = at
    while first > 0 and repeat[first - 1]:
        first -= 1
    second = int(by_key[at])
    raise DftInputError(
        path, f"track id {int(track_ids[second])} appears twice in frame {int(frames[second])} "
        f"(first on line {linenos[int(by_key[first])]})", linenos[second],
    )


def _empty(columns: list[str]) -> pd.DataFrame:
    return pd.DataFrame(
        {c: pd.Series(dtype=str if c == "type" else np.int64 if c in _INT_COLUMNS else np.float64)
         for c in columns}
    )


def _format_labels(df: pd.DataFrame, columns: list[str], precision: int) -> str:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"label DataFrame lacks columns {missing}")
    cols = columns + (["score"] if "score" in df.columns else [])
    values: list[list[object]] = []
    formats: list[str] = []
    for c in cols:
        v = df[c].to_numpy()
        if c == "type":
            values.append(v.astype(str).tolist())
            formats.append("%s")
        elif c in _INT_COLUMNS:
            values.append(v.astype(np.int64).tolist())
            formats.append("%d")
        else:
            values.append(v.astype(np.float64).tolist())
            formats.append(f"%.{precision}f")
    fmt = " ".join(formats) + "\n"
    return "".join([fmt % row for row in zip(*values, strict=True)])


def read_tracking_labels(path: str | Path) -> pd.DataFrame:
    """A ``label_02`` file (17 columns, or 18 with ``score``) as a DataFrame with :data:`LABEL_COLUMNS`
    (+ ``score``): frame / track_id / occluded int64, type str, the rest float64. An empty file gives an
    empty frame. A wrong column count, unknown type, non-numeric or non-finite value, a box dimension <= 0
    (DontCare rows aside) or a track id >= 0 twice in one frame raises :class:`DftInputError` naming the
    line."""
    return _parse_labels(path, LABEL_COLUMNS, TRACKING_TYPES)


def write_tracking_labels(path: str | Path, df: pd.DataFrame, precision: int = 6) -> None:
    """Write a label DataFrame as KITTI tracking labels, atomically; ``score`` present -> 18 columns."""
    write_text(path, _format_labels(df, LABEL_COLUMNS, precision))


def read_object_labels(path: str | Path) -> pd.DataFrame:
    """A ``label_2`` file (15 columns, or 16 with ``score``) as a DataFrame with :data:`OBJECT_COLUMNS`;
    bad rows are refused as in :func:`read_tracking_labels`."""
    return _parse_labels(path, OBJECT_COLUMNS, OBJECT_TYPES)


def write_object_labels(path: str | Path, df: pd.DataFrame, precision: int = 6) -> None:
    """Write object labels atomically (6 decimals round-trip to 5e-7; KITTI's own files use 2)."""
    write_text(path, _format_labels(df, OBJECT_COLUMNS, precision))


def labels_to_lidar_boxes(df: pd.DataFrame, calib: Calib) -> NDArray[np.float64]:
    """Lidar boxes (M, 7) ``(x, y, z, l, w, h, yaw)`` of the label rows (camera frame) via ``calib``.
    DontCare rows give their dummy boxes; filter them first if they are not wanted."""
    return camera_to_lidar_boxes(
        df[["x", "y", "z"]].to_numpy(np.float64),
        df[["h", "w", "l"]].to_numpy(np.float64),
        df["ry"].to_numpy(np.float64),
        calib.cam_from_lidar,
    )


def lidar_boxes_to_labels(
    boxes: NDArray[np.floating],
    calib: Calib,
    types: str | Sequence[str],
    track_ids: Sequence[int] | NDArray[np.integer] | None = None,
    frames: Sequence[int] | NDArray[np.integer] | int | None = None,
    image_size: tuple[int, int] = KITTI_IMAGE_SIZE,
    truncated: Sequence[float] | NDArray[np.floating] | None = None,
    occluded: Sequence[int] | NDArray[np.integer] | None = None,
    scores: Sequence[float] | NDArray[np.floating] | None = None,
) -> pd.DataFrame:
    """Label rows (:data:`LABEL_COLUMNS`, + ``score`` if given) of lidar boxes (M, 7).

    Location / dimensions / ry by the exact inverse of :func:`labels_to_lidar_boxes`,
    ``alpha = ry - atan2(x, z)``, the 2D box from :func:`dft_data.geometry.project_boxes` with ``calib.P2``
    (clipped to ``image_size`` = (width, height); zeros for a box outside the image). Defaults: frame 0,
    track id -1, truncated = the projected truncation fraction in [0, 1], occluded 0.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    m = len(b)
    loc, hwl, ry = lidar_to_camera_boxes(b, calib.cam_from_lidar)
    xyxy, trunc, _ = project_boxes(b, calib.cam_from_lidar, calib.P2, image_size)

    def column(v: object, default: object, dtype: type) -> NDArray:
        if v is None:
            v = default
        a = np.asarray(v, dtype=dtype)
        a = np.broadcast_to(a, (m,)) if a.ndim == 0 else a
        if a.shape != (m,):
            raise ValueError(f"expected {m} values, got shape {a.shape}")
        return np.array(a)

    data = {
        "frame": column(frames, 0, np.int64),
        "track_id": column(track_ids, -1, np.int64),
        "type": pd.Series(column(types, "", object), dtype=str),
        "truncated": column(truncated, trunc, np.float64),
        "occluded": column(occluded, 0, np.int64),
        "alpha": alpha_from_ry(ry, loc),
        "x1": xyxy[:, 0], "y1": xyxy[:, 1], "x2": xyxy[:, 2], "y2": xyxy[:, 3],
        "h": hwl[:, 0], "w": hwl[:, 1], "l": hwl[:, 2],
        "x": loc[:, 0], "y": loc[:, 1], "z": loc[:, 2],
        "ry": ry,
    }
    if scores is not None:
        data["score"] = column(scores, 0.0, np.float64)
    return pd.DataFrame(data)
