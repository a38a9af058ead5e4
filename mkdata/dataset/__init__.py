"""Datasets: ingest a collection (recipes), build UV materials for every sample, and the catalog.

The names below load their modules on first use, so that ``mkdata run`` (which needs one helper
of this package) does not import the builder, pandas and pyarrow.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "BuildOptions": "mkdata.dataset.build",
    "BuildSummary": "mkdata.dataset.build",
    "build_dataset": "mkdata.dataset.build",
    "TextureDataset": "mkdata.dataset.catalog",
    "load_textures": "mkdata.dataset.catalog",
    "read_catalog": "mkdata.dataset.catalog",
    "Sample": "mkdata.dataset.ingest",
    "scan_source": "mkdata.dataset.ingest",
    "fit_dataset": "mkdata.dataset.model_fit",
    "detect_layout": "mkdata.dataset.recipes",
    "load_recipe": "mkdata.dataset.recipes",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mkdata.dataset' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
