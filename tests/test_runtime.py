"""keep_freed_memory: glibc keeps freed blocks for reuse, so a 512x512 refinement stops faulting
in fresh pages on every iteration (page faults counted, not timed)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import resource, sys
    from types import SimpleNamespace
    import torch
    from mkdata.runtime import allocator_setting, keep_freed_memory
    from mkdata.steps.refine import RefineSettings, refine
    applied = keep_freed_memory() if sys.argv[1] == "keep" else False
    n = 512
    g = torch.Generator().manual_seed(0)
    face = torch.zeros(n, n, dtype=torch.bool)
    face[20:-20, 20:-20] = True
    normal = torch.randn(3, n, n, generator=g) * 0.1 + torch.tensor([0.0, 0.0, -1.0])[:, None, None]
    sh = torch.randn(3, 9, generator=g) * 0.1 + torch.tensor([1.0] + [0.0] * 8)
    albedo, specular = torch.rand(3, n, n, generator=g), torch.rand(3, n, n, generator=g) * 0.05
    normal = normal / normal.norm(dim=0)
    coarse = SimpleNamespace(albedo=albedo, normal=normal, specular=specular, sh=sh)
    target = torch.rand(3, n, n, generator=g)
    # the heap grows to its working size
    refine(target, face, coarse, RefineSettings(stages=((n, 3),)))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    refine(target, face, coarse, RefineSettings(stages=((n, 20),)))
    print(applied, allocator_setting(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _faults(mode: str) -> tuple[str, str, int]:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0], out[1], int(out[2])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_keep_freed_memory_stops_the_page_faults_of_a_refinement():
    applied, setting, kept = _faults("keep")
    _, default_setting, default = _faults("default")
    assert (applied, setting, default_setting) == ("True", "keep-freed", "default")
    # 20 iterations at 512: by default the pages are faulted in anew on every iteration (150,000
    # to 215,000 measured here; with 10 iterations one clean-clone run read only 24,730), kept:
    # about 8,000 in all, however many iterations
    assert default > 30_000
    assert kept < default / 4


def test_processes_computing_at_once_share_the_cores(tmp_path, monkeypatch):
    """Each computing mkdata process takes a seat (a flock'd file); the threads are the cores
    divided by the seats taken, follow another process coming and going, and a dead one's seat
    stops counting at once."""
    import os

    import torch

    import mkdata.runtime as runtime

    share = runtime._CpuShare()
    monkeypatch.setattr(share, "folder", lambda: tmp_path)
    monkeypatch.setattr(runtime, "_SHARE", share)
    monkeypatch.setattr(runtime, "_cores", lambda: 4)
    threads = torch.get_num_threads()
    try:
        assert runtime.share_cpus() == 4 and torch.get_num_threads() == 4
        holder = (
            "import fcntl, sys, time; h = open(sys.argv[1], 'w'); fcntl.flock(h, fcntl.LOCK_EX);"
            " print('seated', flush=True); time.sleep(60)"
        )
        other = subprocess.Popen(
            [sys.executable, "-c", holder, str(tmp_path / "seat-999999")],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert other.stdout.readline().strip() == "seated"
        runtime.rebalance(every_s=0)
        assert torch.get_num_threads() == 2  # two processes computing: two threads each
        (tmp_path / "seat-999998").write_text("")  # a seat nobody holds: a process that died
        runtime.rebalance(every_s=0)
        assert torch.get_num_threads() == 2 and not (tmp_path / "seat-999998").exists()
        other.kill()
        other.wait()
        runtime.rebalance(every_s=0)
        assert torch.get_num_threads() == 4  # alone again
        assert runtime.share_cpus(3) == 3  # --threads fixes it
        runtime.rebalance(every_s=0)
        assert torch.get_num_threads() == 3
        assert os.path.exists(tmp_path / f"seat-{os.getpid()}")
    finally:
        torch.set_num_threads(threads)
