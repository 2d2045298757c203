"""The GT database on disk and its lazy reader.

Layout of a database folder ``OUT``:

- ``objects.npz``: one row per object, one array per column (:data:`OBJECT_COLUMNS`): its class, KITTI
  difficulty, number of points, ``offset`` into the points file, source (``object``/``tracking``),
  sequence (``""`` for the object dataset), frame, track id (-1 for the object dataset), the lidar box
  ``x y z l w h yaw`` of its source frame and the raw label fields.
- ``points.npy``: every object's points concatenated, (P, 4) float32 ``x y z reflectance`` in
  box-local coordinates (origin at the box's gravity centre, x along the heading, z up); object ``i``
  owns rows ``offset[i] : offset[i] + num_points[i]``. Opened memory-mapped.
- ``pairs.npz`` (tracking source only): one row per consecutive-frame pair of a track (columns
  :data:`PAIR_COLUMNS`): the two object rows and the track's rigid motion between them expressed in
  the t-1 box frame (``dx dy dz`` m, ``dyaw`` rad; ego motion removed where oxts are known,
  ``ego_known``).
- ``manifest.json``: format version, source, root, counts and the inputs skipped (frames without a
  scan or labels).

The tables are uncompressed npz files of typed columns: numbers and booleans in the dtype of the schema,
strings as fixed-width unicode (``<U``) arrays, all of one length. No pickle anywhere: npz and npy
(``allow_pickle=False``) and JSON.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.atomic import atomic_path, write_json, write_npz
from dft_data.errors import DftInputError
from dft_data.gtdb.difficulty import DIFFICULTY_NAMES

FORMAT_VERSION = 2
OBJECTS_FILE = "objects.npz"
POINTS_FILE = "points.npy"
PAIRS_FILE = "pairs.npz"
MANIFEST_FILE = "manifest.json"

# Column dtypes of the tables; ``STRING`` marks a fixed-width unicode column (width set by the data).
STRING = np.dtype("<U1")
BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")
LABEL_FIELDS = ("truncated", "occluded", "alpha", "x1", "y1", "x2", "y2")
_I8, _I64, _F64 = np.dtype("<i1"), np.dtype("<i8"), np.dtype("<f8")
OBJECT_COLUMNS: dict[str, np.dtype] = {
    "class": STRING,
    "difficulty": _I8,
    "num_points": _I64,
    "offset": _I64,
    "source": STRING,
    "seq": STRING,
    "frame": _I64,
    "track_id": _I64,
    **{c: _F64 for c in BOX_COLUMNS},
    "truncated": _F64,
    "occluded": _I64,
    "alpha": _F64,
    "x1": _F64,
    "y1": _F64,
    "x2": _F64,
    "y2": _F64,
}
PAIR_COLUMNS: dict[str, np.dtype] = {
    "seq": STRING,
    "track_id": _I64,
    "frame_tm1": _I64,
    "frame_t": _I64,
    "entry_tm1": _I64,
    "entry_t": _I64,
    "dx": _F64,
    "dy": _F64,
    "dz": _F64,
    "dyaw": _F64,
    "ego_known": np.dtype(bool),
}


def _column(values: pd.Series, dtype: np.dtype) -> NDArray:
    """One table column as the schema's dtype; strings become the narrowest fixed-width unicode array."""
    if dtype == STRING:
        return np.asarray(values.to_numpy(dtype=str), dtype=np.str_)
    return values.to_numpy(dtype=dtype)


def _write_table(path: Path, df: pd.DataFrame, schema: dict[str, np.dtype]) -> None:
    write_npz(path, **{c: _column(df[c], t) for c, t in schema.items()})


def _read_table(path: Path, schema: dict[str, np.dtype]) -> pd.DataFrame:
    """A table written by :func:`_write_table`, every column checked against ``schema``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            cols = {c: z[c] for c in schema if c in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DftInputError(path, f"cannot read the GT database table: {e}") from e
    missing = [c for c in schema if c not in cols]
    if missing:
        raise DftInputError(path, f"missing columns: {', '.join(missing)}")
    lengths = {len(a) if a.ndim == 1 else -1 for a in cols.values()}
    if len(lengths) != 1 or -1 in lengths:
        raise DftInputError(path, "columns are not 1-D arrays of one length")
    for c, t in schema.items():
        got = cols[c].dtype
        if (t == STRING and got.kind != "U") or (t != STRING and got != t):
            want = "unicode" if t == STRING else t.name
            raise DftInputError(path, f"column {c!r} has dtype {got}, expected {want}")
    return pd.DataFrame(cols)


def write_gtdb(
    out: str | Path,
    objects: pd.DataFrame,
    points: NDArray[np.float32],
    pairs: pd.DataFrame | None,
    source: str,
    root: str | Path,
    skipped: list[str] | None = None,
) -> None:
    """Write a database folder: ``objects`` (columns of :data:`OBJECT_COLUMNS`, ``offset`` consistent
    with ``num_points``), ``points`` (P, 4) float32 box-local, ``pairs`` (columns of
    :data:`PAIR_COLUMNS`) or None; ``skipped``: notes on input left out. Every file is written atomically;
    the manifest goes last."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 4)
    offsets = np.asarray(objects["offset"], dtype=np.int64)
    counts = np.asarray(objects["num_points"], dtype=np.int64)
    expected = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else counts
    if not np.array_equal(offsets, expected) or int(counts.sum()) != pts.shape[0]:
        raise ValueError("object offsets / point counts do not match the points array")
    _write_table(out / OBJECTS_FILE, objects, OBJECT_COLUMNS)
    with atomic_path(out / POINTS_FILE) as tmp, tmp.open("wb") as f:
        np.save(f, pts, allow_pickle=False)
    if pairs is not None:
        _write_table(out / PAIRS_FILE, pairs, PAIR_COLUMNS)
    elif (out / PAIRS_FILE).exists():
        (out / PAIRS_FILE).unlink()
    write_json(
        out / MANIFEST_FILE,
        {
            "version": FORMAT_VERSION,
            "source": source,
            "root": str(root),
            "objects": len(objects),
            "points": int(pts.shape[0]),
            "pairs": 0 if pairs is None else len(pairs),
            "skipped": list(skipped or []),
        },
    )


@dataclass(frozen=True)
class GTDatabase:
    """A GT database opened lazily: the object table in memory, the points memory-mapped.

    objects: one row per object (:data:`OBJECT_COLUMNS`); pairs: consecutive-frame pairs of tracks
    (:data:`PAIR_COLUMNS`) or None for an object-dataset database; all_points: (P, 4) float32 memmap;
    skipped: the manifest's notes on input frames left out.
    """

    path: Path
    objects: pd.DataFrame
    all_points: NDArray[np.float32]
    pairs: pd.DataFrame | None
    source: str
    skipped: tuple[str, ...] = ()

    @staticmethod
    def open(path: str | Path) -> GTDatabase:
        """Open a database folder written by :func:`dft_data.gtdb.build_gtdb`."""
        path = Path(path)
        if not (path / OBJECTS_FILE).is_file():
            raise DftInputError(path, f"not a GT database (no {OBJECTS_FILE})")
        objects = _read_table(path / OBJECTS_FILE, OBJECT_COLUMNS)
        try:
            pts = np.load(path / POINTS_FILE, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise DftInputError(path / POINTS_FILE, f"cannot read the GT database points: {e}") from e
        if pts.ndim != 2 or pts.shape[1] != 4 or pts.dtype != np.float32:
            raise DftInputError(
                path / POINTS_FILE, f"expected (P, 4) float32 points, got {pts.shape} {pts.dtype}"
            )
        counts = objects["num_points"].to_numpy()
        ends = objects["offset"].to_numpy() + counts
        if len(objects) and (int(ends.max()) > pts.shape[0] or (counts < 0).any()):
            raise DftInputError(path / OBJECTS_FILE, "object offsets run past the end of the points file")
        pairs = _read_table(path / PAIRS_FILE, PAIR_COLUMNS) if (path / PAIRS_FILE).is_file() else None
        source = str(objects["source"].iloc[0]) if len(objects) else "object"
        skipped: tuple[str, ...] = ()
        if (path / MANIFEST_FILE).is_file():
            try:
                manifest = json.loads((path / MANIFEST_FILE).read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise DftInputError(path / MANIFEST_FILE, f"unreadable manifest: {e}") from e
            skipped = tuple(str(x) for x in manifest.get("skipped", []))
        return GTDatabase(
            path=path, objects=objects, all_points=pts, pairs=pairs, source=source, skipped=skipped
        )

    def __len__(self) -> int:
        return len(self.objects)

    def points(self, index: int) -> NDArray[np.float32]:
        """Points (n, 4) float32 of object ``index`` in its box-local frame (a view of the memmap)."""
        row = self.objects.iloc[index]
        start = int(row["offset"])
        return self.all_points[start : start + int(row["num_points"])]

    def boxes(self, indices: Sequence[int] | NDArray[np.integer] | None = None) -> NDArray[np.float64]:
        """Source-frame lidar boxes (K, 7) of the objects ``indices`` (all when None)."""
        table = self.objects if indices is None else self.objects.iloc[np.asarray(indices, dtype=np.int64)]
        return table[list(BOX_COLUMNS)].to_numpy(dtype=np.float64)

    def select(
        self,
        cls: str,
        min_points: int = 0,
        difficulties: Sequence[int] | None = None,
    ) -> NDArray[np.int64]:
        """Indices of objects of class ``cls`` with at least ``min_points`` points and, when given,
        a difficulty in ``difficulties``."""
        o = self.objects
        keep = (o["class"].to_numpy() == cls) & (o["num_points"].to_numpy() >= min_points)
        if difficulties is not None:
            keep &= np.isin(o["difficulty"].to_numpy(), np.asarray(difficulties, dtype=np.int64))
        return np.flatnonzero(keep).astype(np.int64)

    def summary(self) -> pd.DataFrame:
        """Objects and points per class and difficulty: columns class, difficulty (name), objects,
        points, sorted by class then difficulty code."""
        o = self.objects
        if len(o) == 0:
            return pd.DataFrame({"class": [], "difficulty": [], "objects": [], "points": []})
        g = (
            o.groupby(["class", "difficulty"], sort=True)["num_points"]
            .agg(objects="size", points="sum")
            .reset_index()
        )
        g["_order"] = g["difficulty"].map(lambda d: 3 if d < 0 else int(d))
        g = g.sort_values(["class", "_order"]).drop(columns="_order").reset_index(drop=True)
        g["difficulty"] = g["difficulty"].map(lambda d: DIFFICULTY_NAMES[int(d)])
        return g
