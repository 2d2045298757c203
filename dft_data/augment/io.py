"""Augmented-pair files (``OUT/NNNNNN.npz``, the SPEC's keys) and a lazy loader of a folder of them."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from dft_data.atomic import write_npz
from dft_data.errors import DftInputError
from dft_data.flow.pairs import FramePair

KEYS = (
    "points1",
    "points2",
    "boxes1",
    "boxes2",
    "track_ids1",
    "track_ids2",
    "classes1",
    "classes2",
    "flow",
    "valid",
)
_NAME = re.compile(r"^\d{6}\.npz$")


def sample_path(out: str | Path, index: int) -> Path:
    """``OUT/NNNNNN.npz`` of sample ``index``."""
    return Path(out) / f"{index:06d}.npz"


def write_augmented(path: str | Path, pair: FramePair) -> None:
    """Write one augmented pair atomically: the arrays of :data:`KEYS` (the SPEC's keys; uncompressed npz,
    byte-identical for identical arrays)."""
    write_npz(path, **{k: getattr(pair, k) for k in KEYS})


def load_augmented(path: str | Path) -> FramePair:
    """Read an augmented-pair file (no ego motion, point track ids or pasted flags: the file has none); a
    missing key or inconsistent shapes raise :class:`DftInputError`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise DftInputError(path, f"missing arrays: {', '.join(missing)}")
            arrays = {k: z[k] for k in KEYS}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        if isinstance(e, DftInputError):
            raise
        raise DftInputError(path, f"cannot read augmented pair: {e}") from e
    try:
        return FramePair(**arrays)
    except ValueError as e:
        raise DftInputError(path, str(e)) from e


class AugmentedDataset:
    """The augmented pairs of a folder, read on access: ``len(ds)``, ``ds[i] -> FramePair``."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DftInputError(self.folder, "augmented-pair folder does not exist")
        self.files = sorted(p for p in self.folder.iterdir() if _NAME.match(p.name))

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> FramePair:
        return load_augmented(self.files[index])
