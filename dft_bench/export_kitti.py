"""``dft export-kitti``: a KITTI tracking test-server submission from a tracker's result files.

One file ``OUT/SSSS.txt`` per sequence of the subset (testing: the 29 sequences 0000-0028; training: the
21 sequences 0000-0020), empty where the tracker wrote none, optionally zipped to ``OUT.zip`` with the
files at the archive's root (as KITTI asks). Lines are the label format plus a score (18 columns):
``frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry score``.

Every input line is checked as the server's devkit reads it, and bad input is refused with the file and
line (:class:`DftInputError`); nothing is written until every file passed:

- 17 or 18 columns (17: score 1 is added); every number finite; frame and track id integers;
- a KITTI tracking type (any case, written as KITTI spells it; Person_sitting becomes Person); DontCare
  is ground truth only, so refused;
- frame >= 0, and below the sequence's length when ROOT tells it (seqmap, scans, oxts or labels);
- track id >= 0, unique within a frame among rows of one type (Car and Van count as one, as the
  devkit loads them together);
- the 2D box: with ROOT (unless ``reproject`` is off), re-projected from the 3D box with the sequence
  calib (the clipped hull of the corners, image size from ``image_02`` or 1242 x 375), which needs
  positive h, w, l; otherwise the file's box, which needs x1 < x2 and y1 < y2, clipped to the image. A
  box that ends up outside the image (nothing left after clipping) cannot be scored in 2D: its line is
  dropped and counted.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from PIL import Image

from dft_bench.constants import SUBSETS
from dft_bench.eval.data import sequence_lengths
from dft_bench.eval.layouts import check_output_folder, resolve_tracker_files, select_tracker
from dft_data.atomic import write_bytes, write_text
from dft_data.errors import DftInputError
from dft_data.geometry import KITTI_IMAGE_SIZE, camera_to_lidar_boxes, project_boxes
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import LABEL_COLUMNS, check_integral, float_block, read_rows, write_tracking_labels
from dft_data.kitti.root import TrackingRoot

#: The types a result line may carry (looked up case-insensitively) and how they are written: KITTI
#: tracking's spelling, which TrackEval's KITTI reader requires (it fails on any other type name, so the
#: object dataset's Person_sitting becomes Person).
_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person", "Cyclist", "Tram", "Misc")
RESULT_TYPES = {t.lower(): t for t in _TYPES} | {"person_sitting": "Person"}
# The old devkit loads Van rows with Car rows: ids must be unique per frame within each group.
_ID_GROUP = {"van": "car"}
_NUMERIC = [c for c in LABEL_COLUMNS if c != "type"] + ["score"]


@dataclass(frozen=True)
class SequenceSource:
    """What is known of a sequence: its length (None: unknown), calib and image size (width, height)."""

    num_frames: int | None
    calib: Calib | None
    image_size: tuple[int, int]


@dataclass(frozen=True)
class ExportSummary:
    """The written submission: folder, zip (or None), tracker, files with and without results, lines
    written, lines dropped as outside the image, whether 2D boxes were re-projected, warnings."""

    out: Path
    zip: Path | None
    tracker: str
    sequences: tuple[str, ...]
    empty: tuple[str, ...]
    rows: int
    dropped: int
    reprojected: bool
    warnings: tuple[str, ...]


def check_result_file(path: Path, source: SequenceSource) -> tuple[pd.DataFrame, int]:
    """The checked, submission-ready rows of one result file (``LABEL_COLUMNS`` + score, file order) and
    the number of lines dropped as outside the image; bad input raises :class:`DftInputError`."""
    rows, linenos = read_rows(path)
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) == 17:
            row.append("1")
        elif len(row) != 18:
            raise DftInputError(path, f"expected 18 columns (17 without a score), got {len(row)}", lineno)
    if not rows:
        return pd.DataFrame(columns=[*LABEL_COLUMNS, "score"]), 0
    types = []
    for row, lineno in zip(rows, linenos, strict=True):
        t = row[2].lower()
        if t == "dontcare":
            raise DftInputError(path, "DontCare is a ground-truth type; a result line cannot have it", lineno)
        if t not in RESULT_TYPES:
            known = ", ".join(_TYPES)
            raise DftInputError(path, f"unknown type {row[2]!r} (KITTI types: {known})", lineno)
        types.append(RESULT_TYPES[t])
    values = float_block(path, [r[:2] + r[3:] for r in rows], linenos, "result")
    df = pd.DataFrame(values, columns=_NUMERIC)
    df.insert(2, "type", types)
    df["frame"] = check_integral(path, values[:, 0], linenos, "frame")
    df["track_id"] = check_integral(path, values[:, 1], linenos, "track id")
    lines = np.asarray(linenos)
    _check_frames_and_ids(path, df, lines, source.num_frames)
    boxes = _image_boxes(path, df, lines, source)
    df[["x1", "y1", "x2", "y2"]] = boxes
    visible = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    return df[visible].reset_index(drop=True), int((~visible).sum())


def _check_frames_and_ids(
    path: Path, df: pd.DataFrame, lines: NDArray[np.int64], num_frames: int | None
) -> None:
    frame, tid = df["frame"].to_numpy(), df["track_id"].to_numpy()
    bad = (frame < 0) | (frame >= num_frames if num_frames is not None else False)
    if bad.any():
        i = int(np.argmax(bad))
        limit = f"0..{num_frames - 1}" if num_frames is not None else ">= 0"
        raise DftInputError(path, f"frame {frame[i]} outside the sequence (frames {limit})", int(lines[i]))
    if (tid < 0).any():
        i = int(np.argmax(tid < 0))
        raise DftInputError(path, f"track id {tid[i]} is negative (ids must be >= 0)", int(lines[i]))
    group = [_ID_GROUP.get(t.lower(), t.lower()) for t in df["type"]]
    first: dict[tuple[int, str, int], int] = {}
    for f, g, t, line in zip(frame.tolist(), group, tid.tolist(), lines.tolist(), strict=True):
        if (f, g, t) in first:
            raise DftInputError(
                path, f"track id {t} appears twice in frame {f} (first on line {first[(f, g, t)]})", line
            )
        first[(f, g, t)] = line


def _image_boxes(path: Path, df: pd.DataFrame, lines: NDArray[np.int64], source: SequenceSource) -> NDArray:
    """(N, 4) image boxes clipped to the image: re-projected with the calib, else the file's own."""
    w, h = source.image_size
    if source.calib is not None:
        hwl = df[["h", "w", "l"]].to_numpy()
        bad = ~(hwl > 0).all(axis=1)
        if bad.any():
            msg = "non-positive 3D box dimension (h w l); cannot re-project the 2D box"
            raise DftInputError(path, msg, int(lines[int(np.argmax(bad))]))
        cam = source.calib.cam_from_lidar
        boxes = camera_to_lidar_boxes(df[["x", "y", "z"]].to_numpy(), hwl, df["ry"].to_numpy(), cam)
        xyxy, _, _ = project_boxes(boxes, cam, source.calib.P2, (w, h))
        return xyxy
    xyxy = df[["x1", "y1", "x2", "y2"]].to_numpy().copy()
    bad = ~((xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1]))
    if bad.any():
        msg = "2D box needs x1 < x2 and y1 < y2 (give --root with calib to project it from the 3D box)"
        raise DftInputError(path, msg, int(lines[int(np.argmax(bad))]))
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0.0, w - 1.0)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0.0, h - 1.0)
    return xyxy


def _image_size(root: TrackingRoot, seq: str) -> tuple[int, int]:
    """(width, height) of the sequence's first ``image_02`` PNG, else KITTI's usual 1242 x 375."""
    images = sorted((root.base / "image_02" / seq).glob("*.png"))
    if not images:
        return KITTI_IMAGE_SIZE
    try:
        with Image.open(images[0]) as im:
            return int(im.size[0]), int(im.size[1])
    except OSError as e:
        raise DftInputError(images[0], f"not a readable image ({e})") from None


def _check_out(out: Path, sequences: tuple[str, ...]) -> None:
    """OUT may be absent, empty, or an earlier export of the same subset (SSSS.txt files only)."""
    if out.exists() and not out.is_dir():
        raise DftInputError(out, "output exists and is not a folder")
    if out.is_dir():
        allowed = {f"{s}.txt" for s in sequences}
        other = sorted(p.name for p in out.iterdir() if p.name not in allowed)
        if other:
            shown = ", ".join(other[:3])
            raise DftInputError(out, f"output folder holds other files ({shown}); use an empty one")


def _write_zip(folder: Path, names: list[str], path: Path) -> None:
    """A zip of the files at its root, byte-identical for identical files (fixed times, sorted names)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(names):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, (folder / name).read_bytes())
    write_bytes(path, buf.getvalue())


def export_kitti(
    tracker_dir: str | Path,
    out: str | Path,
    root: str | Path | None = None,
    subset: str = "testing",
    tracker: str | None = None,
    make_zip: bool = False,
    reproject: bool = True,
    on_sequence: Callable[[], None] | None = None,
) -> ExportSummary:
    """Check one tracker's results (any layout of :func:`resolve_tracker_files`) and write the submission
    folder ``out`` (and ``out.zip`` beside it when ``make_zip``). With a ``root``, frames are checked
    against its sequence lengths and, when ``reproject``, 2D boxes are projected from the 3D boxes."""
    if subset not in SUBSETS:
        raise DftInputError("--subset", f"must be one of {', '.join(SUBSETS)}, got {subset!r}")
    out = Path(out)
    seqs = SUBSETS[subset]
    name, folder = select_tracker(resolve_tracker_files(tracker_dir), tracker, tracker_dir)
    inputs: dict[str, str | Path] = {"tracker folder": tracker_dir}
    if root is not None:
        inputs["KITTI root"] = root
    check_output_folder(out, inputs)
    _check_out(out, seqs)
    numbered = (p for p in folder.glob("*.txt") if len(p.stem) == 4 and p.stem.isdigit())
    extra = sorted(p for p in numbered if p.stem not in seqs)
    if extra:
        msg = f"sequence {extra[0].stem} is not a {subset} sequence ({seqs[0]}-{seqs[-1]})"
        raise DftInputError(extra[0], msg)
    tr = TrackingRoot(root, subset) if root is not None else None
    warnings: list[str] = []
    checked: dict[str, pd.DataFrame] = {}
    empty: list[str] = []
    dropped = 0
    for seq in seqs:
        path = folder / f"{seq}.txt"
        if not path.is_file():
            empty.append(seq)
        else:
            frames_df, n_dropped = check_result_file(path, _source(tr, seq, reproject, warnings))
            checked[seq] = frames_df
            dropped += n_dropped
            if frames_df.empty:
                empty.append(seq)
        if on_sequence is not None:
            on_sequence()
    for seq in seqs:
        df = checked.get(seq)
        if df is None or df.empty:
            write_text(out / f"{seq}.txt", "")
        else:
            write_tracking_labels(out / f"{seq}.txt", df.sort_values("frame", kind="stable"))
    zip_path = out.parent / f"{out.name}.zip" if make_zip else None
    if zip_path is not None:
        _write_zip(out, [f"{s}.txt" for s in seqs], zip_path)
    rows = sum(len(df) for df in checked.values())
    return ExportSummary(
        out, zip_path, name, seqs, tuple(empty), rows, dropped, tr is not None and reproject, tuple(warnings)
    )


def _source(tr: TrackingRoot | None, seq: str, reproject: bool, warnings: list[str]) -> SequenceSource:
    """The sequence's length, calib (when re-projecting) and image size from the root (nothing known
    without a root)."""
    if tr is None:
        return SequenceSource(None, None, KITTI_IMAGE_SIZE)
    if reproject and not tr.has_calib(seq):
        raise DftInputError(tr.calib_path(seq), "calibration missing (needed to re-project the 2D boxes)")
    n = sequence_lengths(tr, [seq])[seq]
    if n == 0:
        warnings.append(f"sequence {seq}: the root does not tell its length; frame numbers checked only >= 0")
    return SequenceSource(n or None, tr.calib(seq) if reproject else None, _image_size(tr, seq))
