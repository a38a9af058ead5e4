"""Nothing lost (issue K): a full disk, a truncated EXR in a built dataset, unreadable samples in a
model fit. Each case reproduces what was seen on the landed code."""

from __future__ import annotations

import errno
import shutil

import pytest
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.dataset import build_dataset
from mkdata.dataset.build import read_journal, verify_row
from mkdata.dataset.catalog import read_catalog

from .conftest import TINY, make_source

runner = CliRunner()


@pytest.fixture(scope="module")
def clean(tmp_path_factory, portraits):
    root = tmp_path_factory.mktemp("clean")
    src = make_source(root / "src", portraits, extras=False)
    dataset = root / "ds"
    build_dataset(src, dataset, pipeline=TINY, workers=0)
    return src, dataset


def _copy(dataset, tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy, symlinks=True)
    return copy


def test_disk_full_fails_samples_with_a_reason_and_a_plain_rerun_retries_them(
    clean, tmp_path, monkeypatch
):
    import mkdata.io.exr

    src, dataset = clean
    copy = tmp_path / "fresh"
    real = mkdata.io.exr.write_exr

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(
        mkdata.io.exr, "write_exr", full
    )  # the build worker imports it when it runs
    summary = build_dataset(src, copy, pipeline=TINY, workers=0)
    frame = read_catalog(copy)
    assert summary.failed == 4 and set(frame["status"]) == {"failed"}
    assert all(
        "No space left on device" in e for e in frame["error"]
    )  # landed: "cannot write ...exr: "
    assert {r["failure"] for r in read_journal(copy).values()} == {"environment"}
    monkeypatch.setattr(mkdata.io.exr, "write_exr", real)
    summary = build_dataset(src, copy, pipeline=TINY, workers=0)  # no --retry-failed
    assert summary.built == 4 and set(read_catalog(copy)["status"]) == {"ok"}


def test_failures_of_the_input_are_not_retried_without_asking(source, tmp_path):
    dataset = tmp_path / "ds"
    build_dataset(source, dataset, pipeline=TINY, workers=0)
    failed = read_catalog(dataset, "status == 'failed'")
    assert len(failed) >= 1
    assert {read_journal(dataset)[i]["failure"] for i in failed["id"]} == {"input"}
    again = build_dataset(source, dataset, pipeline=TINY, workers=0)
    assert again.built == 0
    retried = build_dataset(source, dataset, pipeline=TINY, workers=0, retry_failed=True)
    assert retried.built == len(failed)


def test_a_full_disk_at_the_lock_or_the_catalog_is_one_line_and_keeps_the_catalog(
    clean, tmp_path, monkeypatch
):
    import builtins

    import pyarrow.parquet as pq

    src, dataset = clean
    copy = _copy(dataset, tmp_path)
    before = read_catalog(copy)
    real_open = builtins.open

    def lock_full(path, *args, **kwargs):
        if str(path).endswith(".lock"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", lock_full)
    result = runner.invoke(
        app, ["build", str(src), "-o", str(copy), "--pipeline", TINY, "--workers", "0"]
    )
    monkeypatch.setattr(builtins, "open", real_open)
    assert (
        result.exit_code == 2
        and "No space left" in result.output
        and "Traceback" not in result.output
    )

    def table_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pq, "write_table", table_full)
    result = runner.invoke(
        app, ["build", str(src), "-o", str(copy), "--pipeline", TINY, "--workers", "0", "--force"]
    )
    monkeypatch.undo()
    assert result.exit_code == 2 and "previous catalog is kept" in result.output, result.output
    assert read_catalog(copy).equals(before)


def test_a_truncated_exr_is_rebuilt_and_model_fit_skips_unreadable_samples(clean, tmp_path):
    src, dataset = clean
    copy = _copy(dataset, tmp_path)
    frame = read_catalog(copy, "status == 'ok'")
    victim = frame.iloc[0]
    exr = copy / victim["exr_path"]
    data = exr.read_bytes()
    exr.write_bytes(data[: len(data) // 2])
    import json

    journal_row = json.loads((copy / "rows" / f"{victim['id']}.json").read_text())
    assert "bytes, the journal recorded" in verify_row(copy, journal_row)
    # model fit: skipped with a warning naming it, or stopped under --strict
    model = tmp_path / "m.npz"
    result = runner.invoke(
        app,
        [
            "model",
            "fit",
            str(copy),
            "-o",
            str(model),
            "--kind",
            "albedo",
            "--components",
            "2",
            "--holdout",
            "0",
        ],
    )
    assert result.exit_code == 0, result.output
    assert f"sample {victim['id']} skipped" in result.output
    result = runner.invoke(
        app,
        [
            "model",
            "fit",
            str(copy),
            "-o",
            str(model),
            "--kind",
            "albedo",
            "--components",
            "2",
            "--holdout",
            "0",
            "--strict",
        ],
    )
    assert (
        result.exit_code == 2 and victim["id"] in result.output and "Traceback" not in result.output
    )
    # a rebuild notices (sizes are always checked) and builds that sample again
    summary = build_dataset(src, copy, pipeline=TINY, workers=0)
    assert summary.built == 1 and summary.reused == 3
    rows = read_journal(copy)
    assert all(verify_row(copy, r, hashes=True) is None for r in rows.values())


def test_verify_checks_hashes_of_files_whose_size_is_right(clean, tmp_path):
    src, dataset = clean
    copy = _copy(dataset, tmp_path)
    victim = read_catalog(copy, "status == 'ok'").iloc[0]
    exr = copy / victim["exr_path"]
    data = bytearray(exr.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, other bytes
    exr.write_bytes(bytes(data))
    assert build_dataset(src, copy, pipeline=TINY, workers=0).built == 0  # sizes match: reused
    assert build_dataset(src, copy, pipeline=TINY, workers=0, verify=True).built == 1
