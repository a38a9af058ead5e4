"""Static check of the whole tree: no unused imports or variables, no undefined names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_pyflakes_finds_nothing():
    pytest.importorskip("pyflakes", reason="pyflakes is a dev dependency (pip install -e '.[dev]')")
    folders = [str(REPO / name) for name in ("mkdata", "tests", "benchmarks", "scripts")]
    result = subprocess.run([sys.executable, "-m", "pyflakes", *folders], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
