"""Fixtures of the dataset tests: small sources made from the public-domain portraits."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

TINY = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")


def make_source(root: Path, portraits: dict[str, Path], *, extras: bool = True) -> Path:
    """An MT-layout source: the two portraits as non-makeup, their mirror images as makeup
    (different content, still faces), a mask for one of them; with ``extras``: a duplicate, a
    mask without image, an unreadable image, a symlink outside the root, a split list."""
    (root / "images" / "makeup").mkdir(parents=True)
    (root / "images" / "non-makeup").mkdir(parents=True)
    (root / "segs" / "makeup").mkdir(parents=True)
    for name, path in portraits.items():
        image = Image.open(path).convert("RGB")
        image.save(root / "images" / "non-makeup" / f"{name}.png")
        image.transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(
            root / "images" / "makeup" / f"{name}_flip.png"
        )
    if extras:
        (root / "images" / "non-makeup" / "copy_of_hopper.png").write_bytes(
            (root / "images" / "non-makeup" / "grace_hopper.png").read_bytes()
        )
        Image.fromarray(np.zeros((32, 32), np.uint8)).save(root / "segs" / "makeup" / "orphan.png")
        (root / "images" / "makeup" / "broken.png").write_bytes(
            b"\x89PNG\r\n\x1a\nnot really a png"
        )
        outside = root.parent / "outside.png"
        outside.write_bytes((root / "images" / "non-makeup" / "astronaut.png").read_bytes())
        os.symlink(outside, root / "images" / "makeup" / "link_out.png")
        (root / "makeup_test.txt").write_text("makeup/astronaut_flip.png\n")
    return root


@pytest.fixture()
def source(tmp_path, portraits) -> Path:
    return make_source(tmp_path / "src", portraits)


@pytest.fixture(scope="module")
def built(tmp_path_factory, portraits):
    """A source and a dataset built from it once with the tiny pipeline (2 worker processes)."""
    from mkdata.dataset import build_dataset

    root = tmp_path_factory.mktemp("built")
    src = make_source(root / "src", portraits)
    dataset = root / "ds"
    summary = build_dataset(src, dataset, pipeline=TINY, workers=2)
    return src, dataset, summary
