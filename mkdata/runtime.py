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


def _cores() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_threads(workers: int = 1) -> int:
    """The compute threads of each of ``workers`` processes of one job: its share of the cores
    this process may use (at least 1)."""
    return max(1, _cores() // max(1, workers))


class _CpuShare:
    """This process's seat among the mkdata processes computing on this machine at once.

    Each computing process holds an exclusive ``flock`` on a file of its own in a folder of the
    machine's temporary directory (the kernel releases it when the process dies, so a killed
    process stops counting at once). The share is the cores divided by the seats taken, at
    least one thread: two ``mkdata run`` started together compute with one thread each on a
    2-core machine instead of four threads fighting over two cores, and one alone uses both.
    :func:`rebalance` re-reads the seats (at most twice a second) from the optimisation loops.
    """

    def __init__(self) -> None:
        self.handle = None
        self.fixed: int | None = None
        self.current = 0
        self.checked = 0.0

    def folder(self):
        import os
        import tempfile
        from pathlib import Path

        return Path(tempfile.gettempdir()) / f"mkdata-cpu-share-{os.getuid()}"

    def take(self) -> None:
        import fcntl
        import os

        if self.handle is not None:
            return
        try:
            folder = self.folder()
            folder.mkdir(mode=0o700, exist_ok=True)
            seat = folder / f"seat-{os.getpid()}"
            handle = open(seat, "w")
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            self.handle = handle
            import atexit

            atexit.register(lambda: seat.unlink(missing_ok=True))
        except OSError:
            self.handle = None  # no shared temporary folder: compute as if alone

    def seats(self) -> int:
        import fcntl
        import os

        if self.handle is None:
            return 1
        taken = 0
        try:
            entries = list(os.scandir(self.folder()))
        except OSError:
            return 1
        for entry in entries:
            if not entry.name.startswith("seat-"):
                continue
            if entry.name == f"seat-{os.getpid()}":
                taken += 1
                continue
            try:
                with open(entry.path) as other:
                    try:
                        fcntl.flock(other, fcntl.LOCK_SH | fcntl.LOCK_NB)
                    except BlockingIOError:
                        taken += 1  # held: a live process
                        continue
                    os.unlink(entry.path)  # its process is gone
            except OSError:
                continue
        return max(1, taken)


_SHARE = _CpuShare()


def share_cpus(threads: int | None = None) -> int:
    """Take this process's seat among the computing mkdata processes and set torch's threads:
    ``threads`` when given, else the cores divided by the seats taken (see :class:`_CpuShare`).
    Returns the number set. The ``mkdata`` commands and build workers call it; a program using
    the library may."""
    import time

    import torch

    from mkdata.errors import check_number

    check_number("--threads", threads, at_least=1)
    _SHARE.take()
    _SHARE.fixed = int(threads) if threads is not None else None
    n = _SHARE.fixed or max(1, _cores() // _SHARE.seats())
    torch.set_num_threads(n)
    _SHARE.current, _SHARE.checked = n, time.monotonic()
    return n


def rebalance(every_s: float = 0.5) -> None:
    """Follow the machine's share while computing (called from the optimisation loops; costs a
    clock read unless ``every_s`` passed): more processes computing, fewer threads each."""
    import time

    if _SHARE.handle is None or _SHARE.fixed is not None:
        return
    now = time.monotonic()
    if now - _SHARE.checked < every_s:
        return
    _SHARE.checked = now
    n = max(1, _cores() // _SHARE.seats())
    if n != _SHARE.current:
        import torch

        torch.set_num_threads(n)
        _SHARE.current = n
