"""Named KITTI tracking splits, TrackEval seqmaps (``SSSS empty 000000 NNNNNN``, NNNNNN = frames) and the
one rule that turns ``--split`` / ``--seqs`` / ``--seqmap`` into a list of sequences.

Built-in split names: ``paper-train`` (0000-0015), ``paper-val`` (0016-0020) and ``paper``
(= ``paper-val``, the seed's evaluation split); ``ab3dmot-val`` (0001 0006 0008 0010 0012 0013 0014 0015
0016 0018 0019), ``ab3dmot-train`` (the other ten training sequences) and ``ab3dmot`` (= ``ab3dmot-val``);
``all`` (0000-0020). A bare name means its validation part because splits are named where sequences are
evaluated; ask for ``-train`` explicitly. Built-in names ignore case.

A root's own seqmaps are split names too: ``--split NAME`` with ``evaluate_tracking.seqmap.NAME`` in the
root (beside ``label_02``, or in the root folder of a nested root) means that file's rows, as TrackEval
would read them, and such a file wins over a built-in name of the same spelling (matched exactly).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from dft_data.atomic import write_text
from dft_data.errors import DftInputError
from dft_data.kitti.labels import read_rows
from dft_data.kitti.root import TrackingRoot

ALL_TRAINING = tuple(f"{i:04d}" for i in range(21))
SEQMAP_PREFIX = "evaluate_tracking.seqmap"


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
    """Every built-in name :func:`split_sequences` accepts."""
    parts = {base: [base] if base == "all" else [base, f"{base}-train", f"{base}-val"] for base in SPLITS}
    return [n for names in parts.values() for n in names]


def root_seqmaps(root: TrackingRoot) -> dict[str, Path]:
    """``{NAME: path}`` of the root's ``evaluate_tracking.seqmap.NAME`` files, by name. They are looked for
    in the root folder and beside ``label_02`` (where TrackEval looks); for a name in both, the latter."""
    found: dict[str, Path] = {}
    for folder in dict.fromkeys([root.path, root.base]):
        for path in sorted(folder.glob(f"{SEQMAP_PREFIX}.?*")):
            if path.is_file():
                found[path.name[len(SEQMAP_PREFIX) + 1:]] = path
    return dict(sorted(found.items()))


def _known(root: TrackingRoot | None) -> str:
    text = f"known: {', '.join(split_names())}"
    if root is not None and (seqmaps := root_seqmaps(root)):
        text += f"; seqmaps of {root.path}: {', '.join(seqmaps)}"
    return text


def split_sequences(name: str, root: TrackingRoot | None = None) -> tuple[str, ...]:
    """Sequences of a split name: a seqmap of ``root`` (its rows in file order), else a built-in name such as
    ``paper``, ``paper-train``, ``ab3dmot-val`` or ``all``. An unknown name lists the known ones."""
    seqmaps = root_seqmaps(root) if root is not None else {}
    if name.strip() in seqmaps:
        return tuple(read_seqmap(seqmaps[name.strip()]))
    base, _, part = name.strip().lower().partition("-")
    if base not in SPLITS or part not in ("", "train", "val") or (base == "all" and part):
        raise DftInputError("--split", f"unknown split {name!r} ({_known(root)})")
    split = SPLITS[base]
    return split.train if part == "train" else split.val


def normalise_sequence(seq: str | int) -> str:
    """A sequence name as 4 digits: ``16``, ``"16"`` and ``"0016"`` all give ``"0016"``."""
    text = str(seq).strip()
    if not text.isdigit() or len(text) > 4:
        raise DftInputError("--seqs", f"sequence {seq!r} is not a number of at most 4 digits")
    return f"{int(text):04d}"


def seqmap_sequences(
    path: str | Path, root: TrackingRoot | None = None, available: Iterable[str] | None = None
) -> list[str]:
    """The sequences of a seqmap file, sorted. With ``available`` every row's sequence must be in it; with
    ``root`` every row's frame count must equal the root's :meth:`TrackingRoot.num_frames` (from its
    labels, scans and oxts; not checked for a sequence that has none of them, the rule `dft info` uses).
    Both errors name the seqmap file and line."""
    path = Path(path)
    avail = None if available is None else {normalise_sequence(s) for s in available}
    rows = _seqmap_rows(path)
    if not rows:
        raise DftInputError(path, "the seqmap lists no sequences")
    where = f" {root.path}" if root is not None else ""
    for seq, frames, lineno in rows:
        if avail is not None and seq not in avail:
            raise DftInputError(path, f"sequence {seq} is not in the root{where}", lineno)
        have = root.num_frames(seq) if root is not None else 0
        if have and have != frames:
            raise DftInputError(
                path, f"sequence {seq} has {frames} frames here but {have} in the root{where} "
                "(its labels, scans and oxts)", lineno)
    return sorted(seq for seq, _, _ in rows)


def resolve_sequences(
    split: str | None = None,
    seqs: str | Sequence[str | int] | None = None,
    available: Iterable[str] | None = None,
    *,
    seqmap: str | Path | None = None,
    root: TrackingRoot | str | Path | None = None,
) -> list[str]:
    """The sequences to work on, sorted. The first given of: explicit ``seqs`` (a list or a comma / space
    separated string), a ``seqmap`` file, a ``split`` name; none of them means every available sequence.

    ``available`` defaults to the sequences of ``root`` when that is given. A named built-in split keeps
    the sequences available (an error if none is); an explicit sequence or a seqmap row that is not
    available is an error. With ``root``, ``split`` may name one of its seqmaps (:func:`root_seqmaps`,
    winning over a built-in name), and a seqmap's frame counts are checked (:func:`seqmap_sequences`).
    """
    tr = TrackingRoot(root) if root is not None and not isinstance(root, TrackingRoot) else root
    if available is None and tr is not None:
        available = tr.sequences()
    avail = sorted({normalise_sequence(s) for s in available}) if available is not None else None
    if seqs is not None and not (isinstance(seqs, str) and not seqs.strip()):
        items = seqs.replace(",", " ").split() if isinstance(seqs, str) else list(seqs)
        chosen = sorted({normalise_sequence(s) for s in items})
        if avail is not None:
            missing = [s for s in chosen if s not in avail]
            if missing:
                raise DftInputError("--seqs", f"sequences not in the root: {', '.join(missing)}")
        return chosen
    if seqmap is not None:
        return seqmap_sequences(seqmap, tr, avail)
    if split is None:
        if avail is None:
            raise DftInputError("--split", "no split, sequences or available sequences given")
        return avail
    own = root_seqmaps(tr) if tr is not None else {}
    if split.strip() in own:
        return seqmap_sequences(own[split.strip()], tr, avail)
    chosen = sorted(split_sequences(split, tr))
    if avail is not None:
        chosen = [s for s in chosen if s in avail]
        if not chosen:
            raise DftInputError("--split", f"none of split {split!r}'s sequences is in the root")
    return chosen


def _seqmap_rows(path: Path) -> list[tuple[str, int, int]]:
    """``(sequence, frames, line number)`` of each row of a seqmap, in file order."""
    rows, linenos = read_rows(path)
    out: list[tuple[str, int, int]] = []
    seen: set[str] = set()
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != 4 or not row[0].isdigit() or not row[2].isdigit() or not row[3].isdigit():
            raise DftInputError(path, "expected 'SSSS empty 000000 NNNNNN'", lineno)
        seq = f"{int(row[0]):04d}"
        if seq in seen:
            raise DftInputError(path, f"sequence {seq} listed twice", lineno)
        seen.add(seq)
        out.append((seq, int(row[3]), lineno))
    return out


def read_seqmap(path: str | Path) -> dict[str, int]:
    """A TrackEval seqmap as ``{sequence: number of frames}`` in file order (the last line may lack its
    newline). Each line is ``SSSS empty 000000 NNNNNN``; anything else names the line."""
    return {seq: frames for seq, frames, _ in _seqmap_rows(Path(path))}


def write_seqmap(path: str | Path, frames: Mapping[str, int]) -> None:
    """Write ``{sequence: number of frames}`` as a seqmap, atomically, with a final newline."""
    lines = [f"{normalise_sequence(s)} empty 000000 {int(n):06d}\n" for s, n in frames.items()]
    write_text(path, "".join(lines))
