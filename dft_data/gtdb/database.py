"""The GT database on disk and its lazy reader.

Layout of a database folder ``OUT``:

- ``objects.parquet``: one row per object (columns :data:`OBJECT_COLUMNS`): its class, KITTI
  difficulty, number of points, ``offset`` into the points file, source (``object``/``tracking``),
  sequence (``""`` for the object dataset), frame, track id (-1 for the object dataset), the lidar box
  ``x y z l w h yaw`` of its source frame and the raw label fields.
- ``points.npy``: every object's points concatenated, (P, 4) float32 ``x y z reflectance`` in
  box-local coordinates (origin at the box's gravity centre, x along the heading, z up); object ``i``
  owns rows ``offset[i] : offset[i] + num_points[i]``. Opened memory-mapped.
- ``pairs.parquet`` (tracking source only): one row per consecutive-frame pair of a track (columns
  :data:`PAIR_COLUMNS`): the two object rows and the track's rigid motion between them expressed in
  the t-1 box frame (``dx dy dz`` m, ``dyaw`` rad; ego motion removed where oxts are known,
  ``ego_known``).
- ``manifest.json``: format version, source, root, counts and the inputs skipped (frames without a
  scan or labels).

No pickle anywhere: Parquet, npy (``allow_pickle=False``) and JSON.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from dft_data.atomic import atomic_path, write_json
from dft_data.errors import DftInputError
from dft_data.gtdb.difficulty import DIFFICULTY_NAMES

FORMAT_VERSION = 1
OBJECTS_FILE = "objects.parquet"
POINTS_FILE = "points.npy"
PAIRS_FILE = "pairs.parquet"
MANIFEST_FILE = "manifest.json"

BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")
LABEL_FIELDS = ("truncated", "occluded", "alpha", "x1", "y1", "x2", "y2")
OBJECT_COLUMNS: dict[str, pa.DataType] = {
    "class": pa.string(),
    "difficulty": pa.int8(),
    "num_points": pa.int64(),
    "offset": pa.int64(),
    "source": pa.string(),
    "seq": pa.string(),
    "frame": pa.int64(),
    "track_id": pa.int64(),
    **{c: pa.float64() for c in BOX_COLUMNS},
    "truncated": pa.float64(),
    "occluded": pa.int64(),
    "alpha": pa.float64(),
    "x1": pa.float64(),
    "y1": pa.float64(),
    "x2": pa.float64(),
    "y2": pa.float64(),
}
PAIR_COLUMNS: dict[str, pa.DataType] = {
    "seq": pa.string(),
    "track_id": pa.int64(),
    "frame_tm1": pa.int64(),
    "frame_t": pa.int64(),
    "entry_tm1": pa.int64(),
    "entry_t": pa.int64(),
    "dx": pa.float64(),
    "dy": pa.float64(),
    "dz": pa.float64(),
    "dyaw": pa.float64(),
    "ego_known": pa.bool_(),
}


def _table(df: pd.DataFrame, schema: dict[str, pa.DataType]) -> pa.Table:
    return pa.Table.from_arrays(
        [pa.array(df[c].to_numpy(), type=t) for c, t in schema.items()],
        schema=pa.schema(list(schema.items())),
    )


def _write_parquet(path: Path, df: pd.DataFrame, schema: dict[str, pa.DataType]) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(_table(df, schema), tmp)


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
    _write_parquet(out / OBJECTS_FILE, objects, OBJECT_COLUMNS)
    with atomic_path(out / POINTS_FILE) as tmp, tmp.open("wb") as f:
        np.save(f, pts, allow_pickle=False)
    if pairs is not None:
        _write_parquet(out / PAIRS_FILE, pairs, PAIR_COLUMNS)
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


def _read_parquet(path: Path, schema: dict[str, pa.DataType]) -> pd.DataFrame:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as e:
        raise DftInputError(path, f"cannot read the GT database table: {e}") from e
    missing = [c for c in schema if c not in table.column_names]
    if missing:
        raise DftInputError(path, f"missing columns: {', '.join(missing)}")
    return table.to_pandas()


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
        objects = _read_parquet(path / OBJECTS_FILE, OBJECT_COLUMNS)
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
        pairs = _read_parquet(path / PAIRS_FILE, PAIR_COLUMNS) if (path / PAIRS_FILE).is_file() else None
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
