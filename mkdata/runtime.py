"""Process settings that make mkdata's CPU work faster: the C allocator's retention of freed memory.

An optimisation at 512x512 allocates and frees tens of maps of 1-7 MB per iteration. glibc's
malloc serves blocks that large with fresh ``mmap`` pages, or gives the top of its heap back to the
system when they are freed, so every iteration faults in and zeroes hundreds of thousands of pages
anew: on the 2-core reference machine about 8,000 page faults and 15-20 ms of system time per
512x512 refinement iteration; ``python benchmarks/run.py --default-allocator`` measures without it.

:func:`keep_freed_memory` raises glibc's mmap and trim thresholds so freed blocks stay in the
heap and are reused. The process keeps its peak memory instead of returning it; that is all it
changes. The ``mkdata`` command, its build workers and the benchmarks call it; a program that
calls the library itself may too. Elsewhere than on glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc <malloc.h>
#: Blocks up to this size come from the heap (glibc's largest mmap threshold on 64-bit).
MMAP_THRESHOLD = 32 * 1024 * 1024
#: Free memory the heap keeps at its top before giving it back.
TRIM_THRESHOLD = 2**31 - 1

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed blocks for reuse (see the module's docstring); idempotent.

    Returns:
        True when the setting is in effect (Linux with glibc), False elsewhere.
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others have no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
    return _applied


def allocator_setting() -> str:
    """How the allocator runs in this process, for provenance: "keep-freed" or "default"."""
    return "keep-freed" if _applied else "default"


#: what the OpenMP runtime of torch does with a thread that waits: sleep at once (``PASSIVE``)
#: instead of spinning for a while. Spinning is fast for one process alone on a machine and ruinous
#: for two: each process's threads burn the cores the other one's need (two ``mkdata run`` at once
#: took 5x the time of one, not 2x). Set before torch is imported, unless the user set it.
OPENMP_WAIT_POLICY = "PASSIVE"


def prefer_sharing_cpus() -> bool:
    """Make torch's OpenMP threads sleep while they wait (:data:`OPENMP_WAIT_POLICY`), so that
    processes running at once share the cores fairly. Effective only before torch is imported
    (the ``mkdata`` command calls it first thing); returns whether it was."""
    import os

    if "torch" in sys.modules:
        return os.environ.get("OMP_WAIT_POLICY", "").upper() == OPENMP_WAIT_POLICY
    os.environ.setdefault("OMP_WAIT_POLICY", OPENMP_WAIT_POLICY)
    return True


def default_threads(workers: int = 1) -> int:
    """The compute threads of each of ``workers`` processes of one job: its share of the cores
    this process may use (at least 1)."""
    import os

    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, workers))


def set_threads(threads: int | None = None, *, workers: int = 1) -> int:
    """Limit torch's intra-op threads to ``threads`` (None: :func:`default_threads`); returns the
    number set."""
    import torch

    n = max(1, int(threads)) if threads else default_threads(workers)
    torch.set_num_threads(n)
    return n
