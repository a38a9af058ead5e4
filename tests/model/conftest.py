"""A dataset written directly from synthetic textures (no pipeline): known makeup for the models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SIZE = 128


def lipstick_look(raster, colour, opacity):
    from mkdata.makeup.synthetic import Lipstick, MakeupSpec

    return MakeupSpec(lipstick=Lipstick(tuple(colour), float(opacity)))


def write_synthetic_dataset(root: Path, n: int = 24, seed: int = 0) -> Path:
    """n makeup samples: procedural bare skin + a lipstick whose colour and opacity vary (a
    two-parameter family), plus 6 non-makeup samples, written as a dataset."""
    from mkdata.dataset.textures import write_texture_dataset
    from mkdata.makeup.synthetic import MakeupSpec, apply_makeup
    from mkdata.synthetic import skin_albedo
    from mkdata.uv.layout import load_layout, rasterize_layout

    raster = rasterize_layout(load_layout(), SIZE)
    rng = np.random.default_rng(seed)
    hwc = lambda x: x.permute(1, 2, 0).numpy()  # noqa: E731
    items = []
    for i in range(n + 6):
        bare = skin_albedo(raster, np.random.default_rng(seed * 1000 + i))
        if i < n:
            t = rng.uniform(0, 1)
            colour = np.array([0.75, 0.10, 0.20]) * (1 - t) + np.array([0.45, 0.05, 0.30]) * t
            made = apply_makeup(bare, lipstick_look(raster, colour, rng.uniform(0.5, 0.9)), raster)
        else:
            made = apply_makeup(bare, MakeupSpec(), raster)
        items.append(
            {
                "key": f"img{i}",
                "label": "makeup" if i < n else "non-makeup",
                "layers": {
                    "albedo": hwc(made.albedo),
                    "bare": hwc(made.bare),
                    "makeup": hwc(made.makeup),
                    "alpha": hwc(made.alpha),
                    "makeup_blend": hwc(made.makeup_blend),
                },
            }
        )
    return write_texture_dataset(root, items, name=f"lipstick-family-{seed}")


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic-ds"))
