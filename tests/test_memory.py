"""glibc malloc's thresholds (dft_data.memory): with them set, freed scan-sized arrays are reused instead of
faulted in afresh; the command line and the job layer's spawned workers set them."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
GLIBC = sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"

# Allocations of 0.5-4 MB freed again, as a unit's scan, flow and masks are; the minor page faults they cost.
_ALLOCATE = """
import os, resource, sys
import numpy as np
from dft_data.jobs.local import _worker_init
from dft_data.memory import retain_freed_memory
mode = sys.argv[1]
if mode == "retain":
    assert retain_freed_memory()
elif mode == "worker":
    _worker_init(os.getppid())
rng = np.random.default_rng(0)
warm = [np.ones(int(n)) for n in rng.integers(1 << 17, 1 << 20, 4)]
del warm
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    scan = np.ones(int(rng.integers(1 << 17, 1 << 20)), np.float32)
    flow = scan * 2
    mask = np.ones(int(rng.integers(1 << 17, 1 << 20)), np.float32)
    del scan, flow, mask
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    run = subprocess.run([sys.executable, "-c", _ALLOCATE, mode], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    return int(run.stdout)


@pytest.mark.skipif(not GLIBC, reason="glibc's mallopt")
def test_freed_arrays_are_reused_once_set() -> None:
    plain, retained, worker = _faults("none"), _faults("retain"), _faults("worker")
    # glibc's own thresholds hand the top of the heap back and fault in ~0.5-4 MB again per array
    assert plain > 1000
    assert retained < plain / 10 and worker < plain / 10


def test_the_command_line_sets_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from dft_cli import main

    calls: list[None] = []
    monkeypatch.setattr(main, "retain_freed_memory", lambda: calls.append(None) or True)
    result = CliRunner().invoke(main.app, ["info", "--help"])
    assert result.exit_code == 0 and calls == [None]
