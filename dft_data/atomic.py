"""Atomic output: write to a temporary file in the target folder, then rename over the target, so a
crash or Ctrl-C never leaves a half-written file behind."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

# The process umask, read once at import (os.umask can only be read by setting it).
_UMASK = os.umask(0o022)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, on error removed.

    An OSError about the temporary file (or about no file: a full disk) is raised naming ``path``.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as e:  # a file where the output folder should be
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), e.filename) from e
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(target)) from e
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files; give the output the permissions a plain open() would.
        os.chmod(tmp_path, 0o666 & ~_UMASK)
        os.replace(tmp_path, target)
    except OSError as e:
        if e.errno is not None and (e.filename is None or str(e.filename) == tmp):
            raise OSError(e.errno, e.strerror, str(target)) from e
        raise
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any) -> None:
    """Pretty JSON with sorted keys (stable bytes for the same content)."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_npz(path: str | Path, **arrays: Any) -> None:
    """Uncompressed npz with the bytes ``np.savez`` writes (fixed zip timestamps, so identical arrays give
    identical files), written straight into the temporary file: a C-contiguous array's buffer goes to the
    zip member as it is, where ``np.savez`` copies it in chunks first (a fifth of a flow npz's write time,
    with the GIL held). Object arrays are refused (they would need pickle)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f, zipfile.ZipFile(
        f, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True
    ) as zf:
        for name, value in arrays.items():
            _write_member(zf, name, np.asarray(value))


def _write_member(zf: zipfile.ZipFile, name: str, a: np.ndarray) -> None:
    """One ``name.npy`` member, as ``np.savez`` writes it (zip64 forced, numpy's own header)."""
    if a.dtype.hasobject:
        raise ValueError(f"npz array {name!r} holds Python objects (dtype {a.dtype}); they are not saved")
    with zf.open(zipfile.ZipInfo(name + ".npy"), "w", force_zip64=True) as member:
        if not a.flags.c_contiguous:
            npy_format.write_array(member, a, allow_pickle=False)
            return
        header = npy_format.header_data_from_array_1_0(a)
        try:
            npy_format.write_array_header_1_0(member, header)
        except ValueError:  # a header over 64 KiB: format 2.0, as numpy picks it
            npy_format.write_array_header_2_0(member, header)
        if a.size and a.dtype.itemsize:
            member.write(a.reshape(-1).view(np.uint8))


def is_within(path: str | Path, folder: str | Path) -> bool:
    """Whether ``path`` is ``folder`` or lies inside it (both resolved): the test behind every command's
    refusal to write into its inputs."""
    p, f = Path(path).resolve(), Path(folder).resolve()
    return p == f or f in p.parents
