"""Locate the data folders that ship with mkdata: ``pipelines/``, ``schemas/`` and ``catalog/``.

In a wheel they sit inside the package (``mkdata/_resources/<name>``); in a source checkout
(editable install) they are the folders at the repository root.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from mkdata.errors import ConfigError

_FOLDERS = ("pipelines", "schemas", "catalog")


def resource_dir(folder: str) -> Path:
    """Path of one of the shipped data folders."""
    if folder not in _FOLDERS:
        raise ValueError(f"unknown resource folder {folder!r}; expected one of {_FOLDERS}")
    package = Path(__file__).resolve().parent
    for candidate in (package / "_resources" / folder, package.parent / folder):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"mkdata resource folder {folder!r} is missing from the installation")


def preset_names() -> list[str]:
    """The names of the shipped pipeline presets (``pipelines/*.toml``), sorted."""
    return sorted(p.stem for p in resource_dir("pipelines").glob("*.toml"))


def read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML ({exc})", path) from exc
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc})", path) from exc


def load_schema(name: str) -> dict:
    """A JSON schema file from ``schemas/`` by file name (``exr-v1.json``, ...)."""
    with open(resource_dir("schemas") / name) as handle:
        return json.load(handle)
