"""OUT/manifest.json of a job: reading it, the rerun rule, and cleaning OUT before a resume or overwrite.

The rerun rule: a manifest with the same ``command``, ``version``, ``options`` and ``inputs`` resumes;
any other difference is refused with a :class:`DftInputError` naming the manifest, unless ``overwrite``,
which first deletes the previous outputs. A manifest of another command is refused even then (its files
are not this command's to delete).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from dft_data.atomic import is_within
from dft_data.errors import DftInputError
from dft_data.jobs.spec import Job

MANIFEST_NAME = "manifest.json"
#: The temporary files of :func:`dft_data.atomic.atomic_path`: ``.<name>.<8 mkstemp characters>.tmp``.
TMP_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")
_IDENTITY = ("command", "version", "options", "inputs")


def read_manifest(out: str | Path) -> dict[str, Any] | None:
    """OUT/manifest.json, or None when absent; unreadable JSON is a DftInputError."""
    path = Path(out) / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DftInputError(path, f"not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise DftInputError(path, "manifest is not a JSON object")
    return data


def identity(job: Job) -> dict[str, Any]:
    """The manifest fields a rerun must match to resume."""
    return {"command": job.command, "version": job.version, "options": job.options, "inputs": job.inputs}


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    for part in _IDENTITY:
        a, b = old.get(part), new[part]
        if isinstance(a, dict) and isinstance(b, dict):
            keys = sorted(set(a) | set(b))
            out += [f"{k} {a.get(k)!r} -> {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]
        elif a != b and not (part == "command" and a is None):
            out.append(f"{part} {a!r} -> {b!r}")
    return out


def rerun_decision(job: Job, old: dict[str, Any] | None, overwrite: bool) -> str:
    """``"fresh"`` (no manifest), ``"resume"`` (same options and inputs) or ``"overwrite"``; else
    :class:`DftInputError` on OUT/manifest.json. A manifest without ``command`` (written before the job
    layer) counts as this command's."""
    if old is None:
        return "fresh"
    path = job.out / MANIFEST_NAME
    if old.get("command", job.command) != job.command:
        raise DftInputError(path, f"OUT holds the output of `dft {old.get('command')}`, not of "
                            f"`dft {job.command}`; choose another OUT")
    if overwrite:
        return "overwrite"
    diff = _differences(old, identity(job))
    if not diff:
        return "resume"
    shown = "; ".join(diff[:3]) + ("; ..." if len(diff) > 3 else "")
    raise DftInputError(path, f"written with other options ({shown}); rerun with --overwrite or another OUT")


def previous_outputs(job: Job, old: dict[str, Any]) -> set[str]:
    """Relative paths to clear before an overwrite: what the previous manifest lists (the outputs of its
    finished units, ``units``, and of the planned units it had not finished, ``pending``, so a unit
    half-written with the old options goes too; its ``files``), and this job's own unit outputs and
    files (all a manifest from before ``pending`` can name)."""
    listed: set[Any] = {p for u in job.units for p in u.outputs} | set(job.files)
    units, files, pending = old.get("units"), old.get("files"), old.get("pending")
    if isinstance(units, dict):
        listed |= {p for rec in units.values() if isinstance(rec, dict) for p in rec.get("outputs", [])}
    for extra in (files, pending):
        if isinstance(extra, list):
            listed |= set(extra)
    return {p for p in listed if isinstance(p, str)}


def remove_outputs(out: Path, relative: Iterable[str]) -> int:
    """Delete the regular files ``out / p`` (never a folder, a link or anything outside OUT, nor the
    manifest); returns how many were deleted."""
    removed = 0
    for rel in sorted(relative):
        path = out / rel
        if rel == MANIFEST_NAME or not is_within(path, out) or path.is_symlink() or not path.is_file():
            continue
        path.unlink()
        removed += 1
    return removed


def remove_stale_tmp(out: Path, folders: Iterable[Path]) -> int:
    """Delete the atomic writer's leftover temporary files (:data:`TMP_PATTERN`) in ``folders`` (those
    the job writes to, inside OUT), left there by a killed run; returns how many were deleted."""
    removed = 0
    for folder in sorted(set(folders)):
        if not is_within(folder, out) or not folder.is_dir():
            continue
        with os.scandir(folder) as entries:
            for entry in entries:
                if TMP_PATTERN.match(entry.name) and entry.is_file(follow_symlinks=False):
                    os.unlink(entry.path)
                    removed += 1
    return removed
