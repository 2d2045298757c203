"""AB3DMOT detection files: comma-separated
``frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, ry, alpha`` with type 1 = Pedestrian, 2 = Car,
3 = Cyclist; 3D values in the rectified camera frame as in the KITTI labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.kitti.labels import check_integral, float_block, read_rows

AB3DMOT_TYPES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}
AB3DMOT_TYPE_IDS = {name: i for i, name in AB3DMOT_TYPES.items()}
AB3DMOT_COLUMNS = ["frame", "type_id", "x1", "y1", "x2", "y2", "score",
                   "h", "w", "l", "x", "y", "z", "ry", "alpha"]
DETECTION_COLUMNS = ["frame", "type", "type_id", *AB3DMOT_COLUMNS[2:]]


def read_ab3dmot_detections(path: str | Path) -> pd.DataFrame:
    """An AB3DMOT detection file as a DataFrame with :data:`DETECTION_COLUMNS`: frame / type_id int64,
    type the class name, the rest float64. A bad line (column count, type id, value) is named."""
    path = Path(path)
    rows, linenos = read_rows(path, sep=",")
    n = len(AB3DMOT_COLUMNS)
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != n:
            raise DftInputError(path, f"expected {n} comma-separated values, got {len(row)}", lineno)
    if not rows:
        dtypes = {c: str if c == "type" else np.int64 if c in ("frame", "type_id") else np.float64
                  for c in DETECTION_COLUMNS}
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in dtypes.items()})
    values = float_block(path, rows, linenos, "detection")
    frame = check_integral(path, values[:, 0], linenos, "frame")
    type_id = check_integral(path, values[:, 1], linenos, "type")
    bad = ~np.isin(type_id, list(AB3DMOT_TYPES)) | (frame < 0)
    if bad.any():
        i = int(np.argmax(bad))
        what = f"type {type_id[i]} (expected 1, 2 or 3)" if frame[i] >= 0 else "frame must be >= 0"
        raise DftInputError(path, what, linenos[i])
    names = [AB3DMOT_TYPES[int(t)] for t in type_id]
    data: dict[str, object] = {"frame": frame, "type": names, "type_id": type_id}
    for j, c in enumerate(AB3DMOT_COLUMNS[2:], start=2):
        data[c] = values[:, j]
    return pd.DataFrame(data)[DETECTION_COLUMNS]


def write_ab3dmot_detections(path: str | Path, df: pd.DataFrame, precision: int = 6) -> None:
    """Write detections atomically; the type comes from ``type_id`` or else from the ``type`` name."""
    if "type_id" in df.columns:
        type_id = df["type_id"].to_numpy(np.int64)
    else:
        unknown = sorted(set(df["type"]) - set(AB3DMOT_TYPE_IDS))
        if unknown:
            raise ValueError(f"AB3DMOT files hold only {', '.join(AB3DMOT_TYPE_IDS)}; got {unknown}")
        type_id = np.array([AB3DMOT_TYPE_IDS[t] for t in df["type"]], dtype=np.int64)
    floats = df[AB3DMOT_COLUMNS[2:]].to_numpy(np.float64)
    frames = df["frame"].to_numpy(np.int64)
    fmt = f"%.{precision}f"
    lines = [f"{f},{t}," + ",".join(fmt % v for v in row)
             for f, t, row in zip(frames, type_id, floats, strict=True)]
    write_text(path, "".join(line + "\n" for line in lines))
