"""What a cluster does to a build (issue K): workers killed at random points, the driver killed at
random points, each followed by a rerun; the end result equals an uninterrupted build's."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from mkdata.dataset.build import read_journal, verify_row

from .conftest import TINY, make_source
from .test_crash import _assert_no_survivors, _check_consistent, processes

KILLS = 5


def _command(src, dataset, *extra):
    return [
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
        *extra,
    ]


def _workers(driver: int) -> list[int]:
    """Pids of the build workers of a driver (spawned children, not the resource tracker)."""
    found = []
    for pid, fields in processes():
        if int(fields[1]) != driver:
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as handle:
                cmdline = handle.read().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmdline and "resource_tracker" not in cmdline:
            found.append(pid)
    return found


def _result(dataset) -> pd.DataFrame:
    frame = pd.read_parquet(dataset / "catalog").sort_values("id").reset_index(drop=True)
    return frame[["id", "status", "recon_rmse", "recon_ssim", "mean_makeup"]]


def _assert_same_as_uninterrupted(dataset, reference) -> None:
    got, want = _result(dataset), _result(reference)
    assert list(got["id"]) == list(want["id"]) and list(got["status"]) == list(want["status"])
    pd.testing.assert_frame_equal(got, want, check_exact=False, atol=1e-4, rtol=0)
    rows = read_journal(dataset)
    assert all(
        verify_row(dataset, r, hashes=True) is None for r in rows.values() if r["status"] == "ok"
    )
    assert not list(dataset.rglob(".tmp-*"))
    assert len(list((dataset / "samples").glob("*/*"))) == (got["status"] == "ok").sum()


@pytest.fixture(scope="module")
def reference(tmp_path_factory, portraits):
    root = tmp_path_factory.mktemp("cluster")
    src = make_source(root / "src", portraits, extras=False)
    dataset = root / "uninterrupted"
    done = subprocess.run(_command(src, dataset), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return src, dataset


@pytest.mark.slow
def test_workers_killed_at_random_points_lose_nothing(reference, tmp_path):
    src, uninterrupted = reference
    dataset = tmp_path / "ds"
    rng = random.Random(11)
    process = subprocess.Popen(
        _command(src, dataset),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    kills = 0
    deadline = time.monotonic() + 300
    while process.poll() is None and kills < KILLS and time.monotonic() < deadline:
        time.sleep(rng.uniform(0.5, 2.5))
        workers = _workers(process.pid)
        if workers:
            os.kill(rng.choice(workers), signal.SIGKILL)
            kills += 1
    out, err = process.communicate(timeout=600)
    assert kills >= KILLS, (
        f"only {kills} workers were killed before the build ended: the test did not test enough"
    )
    assert process.returncode == 0, err  # the build carried on
    assert "Traceback" not in err and "BrokenProcessPool" not in err
    _check_consistent(dataset)
    # what the deaths failed (a sample killed 3 times) a plain rerun builds
    done = subprocess.run(_command(src, dataset), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    _assert_same_as_uninterrupted(dataset, uninterrupted)
    versions = sorted(p.name for p in (dataset / "samples").glob("*/*"))
    again = subprocess.run(_command(src, dataset), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr  # a rerun is a no-op: no sample built again
    assert sorted(p.name for p in (dataset / "samples").glob("*/*")) == versions


@pytest.mark.slow
def test_the_driver_killed_at_random_points_then_rerun(reference, tmp_path):
    src, uninterrupted = reference
    dataset = tmp_path / "ds"
    rng = random.Random(5)
    for _ in range(KILLS):
        process = subprocess.Popen(
            _command(src, dataset),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        time.sleep(rng.uniform(1.0, 9.0))
        if process.poll() is None:
            process.kill()  # the driver only: its workers must go with it
        process.wait()
        _assert_no_survivors(process.pid)
        _check_consistent(dataset)
    done = subprocess.run(_command(src, dataset), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    _assert_same_as_uninterrupted(dataset, uninterrupted)
