"""Datasets: ingest a collection (recipes), build UV materials for every sample, and the catalog."""

from mkdata.dataset.build import BuildOptions, BuildSummary, build_dataset
from mkdata.dataset.catalog import TextureDataset, load_textures, read_catalog
from mkdata.dataset.ingest import Sample, scan_source
from mkdata.dataset.model_fit import fit_dataset
from mkdata.dataset.recipes import detect_layout, load_recipe

__all__ = [
    "BuildOptions",
    "BuildSummary",
    "Sample",
    "TextureDataset",
    "build_dataset",
    "detect_layout",
    "fit_dataset",
    "load_recipe",
    "load_textures",
    "read_catalog",
    "scan_source",
]
