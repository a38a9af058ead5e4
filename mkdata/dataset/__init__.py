"""Datasets: ingest a collection (recipes), build UV materials for every sample, and the catalog."""

from mkdata.dataset.build import BuildSummary, build_dataset
from mkdata.dataset.catalog import TextureDataset, load_textures, read_catalog
from mkdata.dataset.ingest import Sample, scan_source
from mkdata.dataset.recipes import detect_layout, load_recipe

__all__ = ["BuildSummary", "Sample", "TextureDataset", "build_dataset", "detect_layout", "load_recipe",
           "load_textures", "read_catalog", "scan_source"]
