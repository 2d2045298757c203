"""Freed memory kept in the process for the next unit, not handed back to the kernel after every array.

glibc's malloc serves an allocation above its mmap threshold (128 KiB at start, raised to the size of
each freed mapping up to 32 MiB) by a fresh ``mmap`` and unmaps it on ``free``, and gives the top of its
heaps back once more than its trim threshold lies free there. A batch unit allocates a few scan-sized
arrays (a 120k-point scan is 2 MB, its flow 1.5 MB) and frees them when it ends, so each unit made the
kernel fault in and zero fresh pages: on the 2-core development VM, a flow job of 420 pairs run as `dft
flow` runs it took 410k minor page faults and 1.6-2.2 s of system time against 1.8 s of user time (1 and
2 workers; a one-off script, docs/flow.md). With both thresholds set, the freed arrays are reused: 7-11k
faults.

The setting is process-wide and permanent, so the library does not apply it on import: the ``dft``
command line does at start (``cli/main.py``), and so does every spawned worker of the job layer
(:func:`dft_data.jobs.local._worker_init`). A program running jobs through the library may call
:func:`retain_freed_memory` itself. The cost is memory that stays with the process after a peak (up to
:data:`TRIM_THRESHOLD` free at the top of a heap) instead of returning to the system.
"""

from __future__ import annotations

import ctypes
import sys

#: Allocations below this are served from malloc's heaps (glibc's ``M_MMAP_THRESHOLD``); larger ones,
#: rare in a unit, still get their own mapping.
MMAP_THRESHOLD = 64 << 20
#: Free memory at the top of a heap beyond which malloc gives it back (glibc's ``M_TRIM_THRESHOLD``).
TRIM_THRESHOLD = 256 << 20
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def retain_freed_memory() -> bool:
    """Set glibc malloc's mmap and trim thresholds of this process to :data:`MMAP_THRESHOLD` and
    :data:`TRIM_THRESHOLD`; True when set, False where the C library is not glibc (nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError):  # musl and others have no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mmap_set = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))
    return bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)) and mmap_set
