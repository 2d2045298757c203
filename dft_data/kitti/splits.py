"""Named KITTI tracking splits and TrackEval seqmaps (``SSSS empty 000000 NNNNNN``, NNNNNN = frames).

Split names for :func:`resolve_sequences`: ``paper-train`` (0000-0015), ``paper-val`` (0016-0020) and
``paper`` (= ``paper-val``, the seed's evaluation split); ``ab3dmot-val`` (0001 0006 0008 0010 0012 0013
0014 0015 0016 0018 0019), ``ab3dmot-train`` (the other ten training sequences) and ``ab3dmot``
(= ``ab3dmot-val``); ``all`` (0000-0020). A bare name means its validation part because splits are named
where sequences are evaluated; ask for ``-train`` explicitly.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.kitti.labels import read_rows

ALL_TRAINING = tuple(f"{i:04d}" for i in range(21))


@dataclass(frozen=True)
class Split:
    """A train / validation partition of the KITTI tracking training sequences (4-digit names)."""

    train: tuple[str, ...]
    val: tuple[str, ...]


_AB3DMOT_VAL = ("0001", "0006", "0008", "0010", "0012", "0013", "0014", "0015", "0016", "0018", "0019")

SPLITS: dict[str, Split] = {
    "paper": Split(train=ALL_TRAINING[:16], val=ALL_TRAINING[16:]),
    "ab3dmot": Split(train=tuple(s for s in ALL_TRAINING if s not in _AB3DMOT_VAL), val=_AB3DMOT_VAL),
    "all": Split(train=ALL_TRAINING, val=ALL_TRAINING),
}


def split_names() -> list[str]:
    """Every name :func:`split_sequences` accepts."""
    parts = {base: [base] if base == "all" else [base, f"{base}-train", f"{base}-val"] for base in SPLITS}
    return [n for names in parts.values() for n in names]


def split_sequences(name: str) -> tuple[str, ...]:
    """Sequences of a split name such as ``paper``, ``paper-train``, ``ab3dmot-val`` or ``all``."""
    base, _, part = name.strip().lower().partition("-")
    if base not in SPLITS or part not in ("", "train", "val") or (base == "all" and part):
        raise DftInputError("--split", f"unknown split {name!r} (known: {', '.join(split_names())})")
    split = SPLITS[base]
    return split.train if part == "train" else split.val


def normalise_sequence(seq: str | int) -> str:
    """A sequence name as 4 digits: ``16``, ``"16"`` and ``"0016"`` all give ``"0016"``."""
    text = str(seq).strip()
    if not text.isdigit() or len(text) > 4:
        raise DftInputError("--seqs", f"sequence {seq!r} is not a number of at most 4 digits")
    return f"{int(text):04d}"


def resolve_sequences(
    split: str | None = None,
    seqs: str | Sequence[str | int] | None = None,
    available: Iterable[str] | None = None,
) -> list[str]:
    """The sequences to work on, sorted: explicit ``seqs`` (a list or a comma / space separated string)
    win over ``split``; neither means every available sequence. With ``available`` given, a named split
    keeps the sequences present (an error if none is) and an explicit sequence that is absent is an error.
    """
    avail = sorted({normalise_sequence(s) for s in available}) if available is not None else None
    if seqs is not None and not (isinstance(seqs, str) and not seqs.strip()):
        items = seqs.replace(",", " ").split() if isinstance(seqs, str) else list(seqs)
        chosen = sorted({normalise_sequence(s) for s in items})
        if avail is not None:
            missing = [s for s in chosen if s not in avail]
            if missing:
                raise DftInputError("--seqs", f"sequences not in the root: {', '.join(missing)}")
        return chosen
    if split is None:
        if avail is None:
            raise DftInputError("--split", "no split, sequences or available sequences given")
        return avail
    chosen = sorted(split_sequences(split))
    if avail is not None:
        chosen = [s for s in chosen if s in avail]
        if not chosen:
            raise DftInputError("--split", f"none of split {split!r}'s sequences is in the root")
    return chosen


def read_seqmap(path: str | Path) -> dict[str, int]:
    """A TrackEval seqmap as ``{sequence: number of frames}`` in file order (the last line may lack its
    newline). Each line is ``SSSS empty 000000 NNNNNN``; anything else names the line."""
    path = Path(path)
    rows, linenos = read_rows(path)
    out: dict[str, int] = {}
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != 4 or not row[0].isdigit() or not row[2].isdigit() or not row[3].isdigit():
            raise DftInputError(path, "expected 'SSSS empty 000000 NNNNNN'", lineno)
        seq = f"{int(row[0]):04d}"
        if seq in out:
            raise DftInputError(path, f"sequence {seq} listed twice", lineno)
        out[seq] = int(row[3])
    return out


def write_seqmap(path: str | Path, frames: Mapping[str, int]) -> None:
    """Write ``{sequence: number of frames}`` as a seqmap, atomically, with a final newline."""
    lines = [f"{normalise_sequence(s)} empty 000000 {int(n):06d}\n" for s, n in frames.items()]
    write_text(path, "".join(lines))
