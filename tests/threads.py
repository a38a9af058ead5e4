"""Test helper: torch's threads held fixed."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def held_threads(threads: int):
    """Hold torch's threads at ``threads`` inside the block: otherwise another mkdata process
    taking a CPU seat changes them mid-computation (mkdata.runtime.rebalance), and with them the
    float order of an optimisation and its result. The previous setting comes back after."""
    from mkdata import runtime

    previous = runtime._SHARE.fixed
    runtime.share_cpus(threads=threads)
    try:
        yield
    finally:
        runtime._SHARE.fixed = previous
