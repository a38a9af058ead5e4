"""benchmarks/bare_folder.py: the folder of links behind the faces-256 trainings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bare_folder.py"


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True
    )


@pytest.fixture
def source(tmp_path):
    root = tmp_path / "source"
    (root / "sub").mkdir(parents=True)
    for name in ("a.png", "b.png", "c.png", "sub/d.png", "sub/a.png"):
        (root / name).write_bytes(name.encode())
    (tmp_path / "secret.png").write_bytes(b"outside")
    return root


def test_links_the_listed_files_and_a_rerun_keeps_them(tmp_path, source):
    listing = tmp_path / "list.txt"
    listing.write_text("# bare faces\na.png\n\nsub/d.png  # a comment\n")
    out = tmp_path / "out"
    first = _run(listing, source, "-o", out)
    assert first.returncode == 0, first.stderr
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "d.png"]
    assert (out / "d.png").resolve() == (source / "sub" / "d.png").resolve()
    assert (out / "a.png").read_bytes() == b"a.png"
    again = _run(listing, source, "-o", out)
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "d.png"]


@pytest.mark.parametrize(
    "lines, reason",
    [
        (["a.png", "../secret.png"], "is not a file of"),
        (["a.png", "missing.png"], "is not a file of"),
        (["a.png", "sub"], "is not a file of"),
        (["a.png", "sub/a.png"], "share the file name"),
    ],
)
def test_a_bad_name_stops_it_before_anything_is_linked(tmp_path, source, lines, reason):
    listing = tmp_path / "list.txt"
    listing.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    result = _run(listing, source, "-o", out)
    assert result.returncode != 0
    assert reason in result.stderr and str(listing) in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())


def test_a_file_in_the_way_is_left_alone(tmp_path, source):
    listing = tmp_path / "list.txt"
    listing.write_text("a.png\nb.png\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "b.png").write_bytes(b"mine")
    result = _run(listing, source, "-o", out)
    assert result.returncode != 0
    assert "exists and is not a link" in result.stderr
    assert (out / "b.png").read_bytes() == b"mine"
    assert not (out / "a.png").exists()
