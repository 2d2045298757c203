"""Reading ground truth and tracker files (KITTI tracking format) into validated arrays.

Both label_02 ground truth and tracker results are one object a line: ``frame track_id type truncated
occluded alpha x1 y1 x2 y2 h w l x y z ry [score]``. Blank lines are skipped. Every bad line is one
:class:`DftInputError` naming the file and line: a wrong column count, a non-numeric or non-finite value,
a non-integer frame or id, a frame outside ``0 .. num_frames - 1``, or the same id twice in one frame for
the same type (ids may repeat across types in a frame, as per-class trackers such as AB3DMOT write them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dft_data.errors import DftInputError
from dft_data.kitti.labels import check_integral, float_block, read_rows
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import read_seqmap


@dataclass(frozen=True)
class TrackRows:
    """The rows of one file, in file order.

    frame, track_id, truncation, occlusion, line: (N,) int64 (truncation and occlusion are cut to integers as
    TrackEval does; KITTI tracking writes 0/1/2 and 0-3); type: (N,) lower-case str; box2d: (N, 4) image box
    x1 y1 x2 y2 in pixels; hwl: (N, 3) metres; location: (N, 3) bottom centre in the rectified camera frame;
    ry, score: (N,) (score 1 where a line has 17 columns); line: 1-based line numbers in the file.
    """

    path: Path
    frame: NDArray[np.int64]
    track_id: NDArray[np.int64]
    type: NDArray[np.str_]
    truncation: NDArray[np.int64]
    occlusion: NDArray[np.int64]
    box2d: NDArray[np.float64]
    hwl: NDArray[np.float64]
    location: NDArray[np.float64]
    ry: NDArray[np.float64]
    score: NDArray[np.float64]
    line: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def take(self, index: NDArray[np.integer] | NDArray[np.bool_]) -> TrackRows:
        """The rows selected by an index or mask, order kept."""
        return TrackRows(
            self.path, self.frame[index], self.track_id[index], self.type[index], self.truncation[index],
            self.occlusion[index], self.box2d[index], self.hwl[index], self.location[index], self.ry[index],
            self.score[index], self.line[index],
        )


def empty_rows(path: str | Path) -> TrackRows:
    """No rows (a tracker that wrote nothing for a sequence)."""
    z = np.zeros(0, dtype=np.int64)
    f = np.zeros(0)
    return TrackRows(Path(path), z, z, np.zeros(0, dtype="<U1"), z, z, np.zeros((0, 4)), np.zeros((0, 3)),
                     np.zeros((0, 3)), f, f, z)


def read_tracking_file(path: str | Path, num_frames: int) -> TrackRows:
    """Parse and validate one KITTI tracking file of a sequence with ``num_frames`` frames (DftInputError
    naming the line on bad input; unknown types such as ``Bus`` are kept, and simply never evaluated)."""
    path = Path(path)
    rows, linenos = read_rows(path)
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) == 17:
            row.append("1")
        elif len(row) != 18:
            raise DftInputError(path, f"expected 17 or 18 columns, got {len(row)}", lineno)
    if not rows:
        return empty_rows(path)
    types = np.char.lower(np.array([r[2] for r in rows]))
    values = float_block(path, [r[:2] + r[3:] for r in rows], linenos, "label")
    frame = check_integral(path, values[:, 0], linenos, "frame")
    track_id = check_integral(path, values[:, 1], linenos, "track id")
    outside = (frame < 0) | (frame >= num_frames)
    if outside.any():
        i = int(np.argmax(outside))
        msg = f"frame {frame[i]} outside the sequence (frames 0..{num_frames - 1})"
        raise DftInputError(path, msg, linenos[i])
    out = TrackRows(
        path=path,
        frame=frame,
        track_id=track_id,
        type=types,
        truncation=values[:, 2].astype(np.int64),
        occlusion=values[:, 3].astype(np.int64),
        box2d=values[:, 5:9].copy(),
        hwl=values[:, 9:12].copy(),
        location=values[:, 12:15].copy(),
        ry=values[:, 15].copy(),
        score=values[:, 16].copy(),
        line=np.array(linenos, dtype=np.int64),
    )
    _check_unique_ids(out)
    return out


def _check_unique_ids(rows: TrackRows) -> None:
    """The same (frame, track_id, type) twice is an error; DontCare and negative ids are exempt."""
    keep = np.flatnonzero((rows.track_id >= 0) & (rows.type != "dontcare"))
    if keep.size < 2:
        return
    _, type_code = np.unique(rows.type[keep], return_inverse=True)
    order = np.lexsort((rows.line[keep], type_code, rows.track_id[keep], rows.frame[keep]))
    f, t, c = rows.frame[keep][order], rows.track_id[keep][order], type_code[order]
    same = (f[1:] == f[:-1]) & (t[1:] == t[:-1]) & (c[1:] == c[:-1])
    if same.any():
        i = int(np.argmax(same)) + 1
        row = keep[order[i]]
        raise DftInputError(
            rows.path,
            f"track id {rows.track_id[row]} appears twice in frame {rows.frame[row]} "
            f"(type {rows.type[row]}; first on line {rows.line[keep[order[i - 1]]]})",
            int(rows.line[row]),
        )


def sequence_lengths(root: TrackingRoot, seqs: list[str]) -> dict[str, int]:
    """Frames per sequence: from the seqmaps in the root (``evaluate_tracking.seqmap.*`` beside label_02
    or in the root folder) where one lists the sequence, else :meth:`TrackingRoot.num_frames` (the last
    labelled frame, scan or oxts line). Seqmaps that disagree are an error."""
    listed: dict[str, tuple[int, Path]] = {}
    folders = dict.fromkeys([root.path, root.base])
    for folder in folders:
        for seqmap in sorted(folder.glob("evaluate_tracking.seqmap*")):
            for seq, n in read_seqmap(seqmap).items():
                if seq in listed and listed[seq][0] != n:
                    raise DftInputError(
                        seqmap, f"sequence {seq} has {n} frames here but {listed[seq][0]} in {listed[seq][1]}"
                    )
                listed[seq] = (n, seqmap)
    return {s: listed[s][0] if s in listed else root.num_frames(s) for s in seqs}
