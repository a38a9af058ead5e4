"""Static checks of the whole tree with ruff (configured in pyproject.toml): pyflakes'
checks, pycodestyle at the configured line length, import order, and the formatter's layout."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("mkdata", "tests", "benchmarks", "scripts")


def _ruff() -> list[str]:
    local = Path(sys.executable).with_name("ruff")
    if local.is_file():
        return [str(local)]
    if shutil.which("ruff"):
        return ["ruff"]
    pytest.skip("ruff is a dev dependency (pip install -e '.[dev]')")


def test_ruff_check_finds_nothing():
    result = subprocess.run([*_ruff(), "check", *FOLDERS], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_would_change_nothing():
    result = subprocess.run(
        [*_ruff(), "format", "--check", *FOLDERS], cwd=REPO, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr
