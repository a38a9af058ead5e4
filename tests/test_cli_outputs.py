"""Outputs that cannot be written are one-line errors before any work (landed holes: tracebacks from
a read-only folder, -o naming a file, a path under a file; mkdata run found out after a minute)."""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mkdata.cli import app

runner = CliRunner()
TINY = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")


@pytest.fixture
def no_work(monkeypatch):
    """Any per-image work started is a failure of the test."""
    import mkdata.pipeline
    import mkdata.steps.unwrap

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(mkdata.pipeline, "run_portrait", refuse)
    monkeypatch.setattr(mkdata.steps.unwrap, "unwrap_portrait", refuse)


def _read_only(folder: Path, monkeypatch) -> None:
    """A folder that cannot be written: chmod for a normal user; root writes through modes, so
    for root the file system's refusal (EROFS, as on a read-only mount) is simulated."""
    folder.mkdir(exist_ok=True)
    if os.geteuid() != 0:
        folder.chmod(0o555)
        return
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == folder.resolve():
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)


def test_run_refuses_unwritable_outputs_before_any_work(portraits, tmp_path, monkeypatch, no_work):
    image = str(portraits["grace_hopper"])
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep me")
    locked = tmp_path / "locked"
    _read_only(locked, monkeypatch)
    cases = [
        (a_file, "not a folder"),
        (a_file / "sub", "is a file"),
        (locked / "out", "cannot write"),
        (locked, "cannot write"),
    ]
    for output, reason in cases:
        result = runner.invoke(app, ["run", image, "-o", str(output), "--pipeline", TINY])
        assert result.exit_code == 2, (output, result.output)
        assert reason in result.output and "Traceback" not in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    assert a_file.read_text() == "keep me"


@pytest.mark.parametrize(
    "args",
    [
        ["unwrap", "{image}", "-o", "{file}"],
        ["decompose", "{image}", "-o", "{file}/x"],
        ["build", "{folder}", "-o", "{file}"],
        ["edit", "{folder}", "-o", "{file}"],
        ["report", "{folder}", "-o", "{folder}"],
        ["model", "fit", "{folder}", "-o", "{file}/m.npz"],
        ["eval", "removal", "{folder}", "-o", "{file}/r.json"],
        ["eval", "false-makeup", "{folder}", "-o", "{folder}"],
        ["train", "prior", "{folder}", "-o", "{file}/n.json"],
        ["layout", "export", "{file}/x.obj"],
    ],
)
def test_every_command_checks_its_output_first(portraits, tmp_path, args, no_work):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    folder = tmp_path / "folder"
    folder.mkdir()
    filled = [a.format(image=portraits["grace_hopper"], file=a_file, folder=folder) for a in args]
    result = runner.invoke(app, filled)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and (
        "file" in result.output or "folder" in result.output
    ), result.output


def test_names_in_brackets_are_printed_as_they_are(portraits, tmp_path):
    """Rich reads [red] or [b] in a string as a style: a file or folder named so must still be
    printed whole, in errors and in the list of what was written."""
    missing = tmp_path / "[red]look.jpg"
    result = runner.invoke(app, ["run", str(missing), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2 and f"{missing}: no such file" in result.output
    out = tmp_path / "[b]out"
    result = runner.invoke(
        app, ["unwrap", str(portraits["grace_hopper"]), "-o", str(out), "--pipeline", "preview"]
    )
    assert result.exit_code == 0, result.output
    assert str(out / "uv.exr") in result.output.replace("\n", "")
