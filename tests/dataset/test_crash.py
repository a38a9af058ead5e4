"""Crash safety: kill -9 a build at random moments; the dataset stays consistent and completes."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from mkdata.dataset.catalog import read_catalog
from mkdata.io.exr import read_exr

from .conftest import TINY, make_source


def _check_consistent(dataset):
    """No catalog row points at a missing or partial EXR; the Parquet files read; ids unique."""
    if not (dataset / "catalog").exists():
        return None
    frame = pd.read_parquet(dataset / "catalog")
    assert frame["id"].is_unique
    for path in frame.loc[frame["status"] == "ok", "exr_path"]:
        assert "albedo" in read_exr(dataset / path).layers
    return frame


def processes():
    """(pid, fields after "(comm)" of /proc/PID/stat: state, ppid, pgrp, session, ...) of every
    process (Linux)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                yield int(entry), handle.read().rsplit(")", 1)[1].split()
        except OSError:
            continue


def _session_processes(session: int) -> list[int]:
    """Pids of the live processes of a session, zombies excluded."""
    return [pid for pid, fields in processes() if int(fields[3]) == session and fields[0] != "Z"]


def _assert_no_survivors(session: int, within: float = 30.0) -> None:
    """Every process the killed build started (workers, the resource tracker) is gone soon."""
    deadline = time.monotonic() + within
    while (left := _session_processes(session)) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not left, f"processes of the killed build still running: {left}"


def kill_build_when(command: list, ready, dataset, timeout: float = 240.0) -> bool:
    """Start the build ``command`` and kill -9 its process group (the driver and its workers, as
    an OOM killer would) once ``ready()`` holds while it runs: progress seen on disk, not a clock
    time, so that a faster machine does not finish the build before the kill. Then check that no
    process survives and the dataset is consistent. True when the kill landed mid-build."""
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline, landed = time.monotonic() + timeout, False
    while process.poll() is None and time.monotonic() < deadline:
        if ready():
            os.killpg(process.pid, signal.SIGKILL)
            landed = True
            break
        time.sleep(0.02)
    process.wait()
    _assert_no_survivors(process.pid)
    _check_consistent(dataset)
    return landed


def test_worker_of_a_dead_driver_exits(tmp_path):
    """A build worker that finds its parent is no longer the driver it was started for exits before
    doing anything (the driver was killed while the worker was still importing)."""
    probe = (
        "import sys; from mkdata.dataset.build import worker_init; "
        "worker_init(1, int(sys.argv[1])); print('ready')"
    )
    ours = subprocess.run(
        [sys.executable, "-c", probe, str(os.getpid())], capture_output=True, text=True, timeout=120
    )
    assert ours.returncode == 0 and ours.stdout.strip() == "ready", ours.stderr
    orphan = subprocess.run(
        [sys.executable, "-c", probe, str(os.getpid() + 1)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert orphan.returncode == 1 and orphan.stdout == ""


@pytest.mark.slow
def test_kill_9_at_random_points_then_resume(tmp_path, portraits):
    src = make_source(tmp_path / "src", portraits, extras=False)
    dataset = tmp_path / "ds"
    command = [
        sys.executable,
        "-m",
        "mkdata",
        "build",
        str(src),
        "-o",
        str(dataset),
        "--pipeline",
        TINY,
        "--workers",
        "2",
    ]
    samples = dataset / "samples"
    rng = random.Random(7)
    landed = []
    for attempt in range(4):
        if attempt % 2 == 0:  # once a sample is written (the first time: mid-build for sure)
            landed.append(kill_build_when(command, lambda: any(samples.glob("*/*")), dataset))
        else:  # at a random point from the start: while starting, building or committing
            started, delay = time.monotonic(), rng.uniform(0.5, 6.0)
            landed.append(
                kill_build_when(command, lambda: time.monotonic() - started > delay, dataset)
            )
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    frame = _check_consistent(dataset)
    assert len(frame) == 4 and set(frame["status"]) == {"ok"}
    # nothing left over: one sample version per sample, no staging folders
    assert len(list((dataset / "samples").glob("*/*"))) == 4
    assert not list(dataset.rglob(".tmp-*")) and not list((dataset / ".catalog").glob(".staging*"))
    assert landed[0], "the first kill did not land mid-build: the test did not test anything"
    # kill only the driver: its workers die with it (no writes after the kill)
    process = subprocess.Popen(
        command + ["--force"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    time.sleep(8.0)
    process.kill()
    process.wait()
    _assert_no_survivors(process.pid)
    time.sleep(1.0)
    snapshot = sorted(p.name for p in (dataset / "rows").iterdir())
    mtimes = {p: p.stat().st_mtime for p in (dataset / "rows").iterdir()}
    time.sleep(6.0)
    assert sorted(p.name for p in (dataset / "rows").iterdir()) == snapshot
    assert {p: p.stat().st_mtime for p in (dataset / "rows").iterdir()} == mtimes
    _check_consistent(dataset)
    assert set(read_catalog(dataset)["status"]) == {"ok"}
