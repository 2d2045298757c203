"""The one error type for bad input files: it names the file and, where known, the line."""

from __future__ import annotations

from pathlib import Path


class DftInputError(ValueError):
    """A malformed or inconsistent input file. ``str(err)`` reads ``path:line: message``."""

    def __init__(self, path: str | Path, message: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self) -> tuple[type, tuple[Path, str, int | None]]:
        """Rebuild from the constructor's arguments, so the error crosses process pools intact."""
        return (type(self), (self.path, self.message, self.line))
