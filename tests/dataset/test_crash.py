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


@pytest.mark.slow
def test_kill_9_at_random_points_then_resume(tmp_path, portraits):
    src = make_source(tmp_path / "src", portraits, extras=False)
    dataset = tmp_path / "ds"
    command = [sys.executable, "-m", "mkdata", "build", str(src), "-o", str(dataset), "--pipeline", TINY, "--workers", "2"]
    rng = random.Random(7)
    seen_partial = False
    for _ in range(4):
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(rng.uniform(2.0, 14.0))
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)  # the driver and its workers, as an OOM killer would
        process.wait()
        frame = _check_consistent(dataset)
        if frame is not None and (frame["status"] != "ok").any():
            seen_partial = True
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    frame = _check_consistent(dataset)
    assert len(frame) == 4 and set(frame["status"]) == {"ok"}
    # nothing left over: one sample version per sample, no staging folders
    assert len(list((dataset / "samples").glob("*/*"))) == 4
    assert not list(dataset.rglob(".tmp-*")) and not list((dataset / ".catalog").glob(".staging*"))
    assert seen_partial, "no kill landed mid-build: the test did not test anything"
    # kill only the driver: its workers die with it (no writes after the kill)
    process = subprocess.Popen(command + ["--force"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(8.0)
    process.kill()
    process.wait()
    time.sleep(1.0)
    snapshot = sorted(p.name for p in (dataset / "rows").iterdir())
    mtimes = {p: p.stat().st_mtime for p in (dataset / "rows").iterdir()}
    time.sleep(6.0)
    assert sorted(p.name for p in (dataset / "rows").iterdir()) == snapshot
    assert {p: p.stat().st_mtime for p in (dataset / "rows").iterdir()} == mtimes
    _check_consistent(dataset)
    assert set(read_catalog(dataset)["status"]) == {"ok"}
