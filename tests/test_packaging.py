"""The wheel carries pipelines/, schemas/ and catalog/, and finds them by name when installed."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_ships_the_data_folders(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(REPO)],
        capture_output=True,
        text=True,
    )
    if result.returncode != 0 and "hatchling" in (result.stderr + result.stdout).lower():
        pytest.skip("the build backend (hatchling) cannot be installed here")
    assert result.returncode == 0, result.stderr
    wheel = next(tmp_path.glob("mkdata-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in (
        "mkdata/_resources/pipelines/eg2023.toml",
        "mkdata/_resources/pipelines/preview.toml",
        "mkdata/_resources/schemas/exr-v1.json",
        "mkdata/_resources/catalog/mt.toml",
        "mkdata/_resources/catalog/labels/celebamask19.toml",
        "mkdata/uv/data/mp468-v1.npz",
    ):
        assert required in names, required


def test_resources_resolve_from_the_checkout():
    from mkdata.resources import resource_dir

    for folder in ("pipelines", "schemas", "catalog"):
        assert resource_dir(folder).is_dir()
    with pytest.raises(ValueError):
        resource_dir("weights")
