"""Loading weights and checkpoints weights-only: a file holding anything but tensors and plain containers is
refused with one :class:`DftInputError` naming it, never unpickled."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import torch

from dft_data.errors import DftInputError


def read_state(path: str | Path, map_location: str | torch.device = "cpu", what: str = "checkpoint") -> Any:
    """The object saved in ``path`` (a state dict, or a checkpoint dict of them) by ``torch.save``.

    Loaded with ``weights_only=True``; an untrusted file (pickled Python objects), a damaged or non-torch
    file and an unreadable path each raise :class:`DftInputError` ``cannot read <what>: <why>``.
    """
    path = Path(path)
    try:
        with warnings.catch_warnings():  # torch warns about old pickle protocols before failing on them
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(path, map_location=map_location, weights_only=True)
    except OSError as e:
        why = e.strerror or one_line(e)
    except Exception as e:  # torch's weights-only refusal, or a damaged file (RuntimeError, EOFError, ...)
        if str(e).startswith("Weights only load failed"):
            why = ("refused, it holds pickled Python objects, not only tensors (an untrusted file is never "
                   "unpickled)")
        elif type(e).__name__ == "UnpicklingError":
            why = "not a PyTorch file"
        else:
            why = f"not a readable PyTorch file ({one_line(e)})"
    raise DftInputError(path, f"cannot read {what}: {why}")


def one_line(error: BaseException, limit: int = 200) -> str:
    """An exception's text on one line (torch's messages span many), cut to ``limit`` characters."""
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
