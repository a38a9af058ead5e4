"""A dataset written directly from synthetic textures (no pipeline): known makeup for the models."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

SIZE = 128


def lipstick_look(raster, colour, opacity):
    from mkdata.makeup.synthetic import Lipstick, MakeupSpec

    return MakeupSpec(lipstick=Lipstick(tuple(colour), float(opacity)))


def write_synthetic_dataset(root: Path, n: int = 24, seed: int = 0) -> Path:
    """n makeup samples: procedural bare skin + a lipstick whose colour and opacity vary (a
    two-parameter family), plus 6 non-makeup samples; EXRs and a catalog as mkdata build writes."""
    from mkdata.dataset.build import sample_row_base
    from mkdata.dataset.catalog import commit_catalog
    from mkdata.io.exr import write_exr
    from mkdata.makeup.synthetic import apply_makeup
    from mkdata.synthetic import skin_albedo
    from mkdata.uv.layout import load_layout, rasterize_layout

    raster = rasterize_layout(load_layout(), SIZE)
    rng = np.random.default_rng(seed)
    rows = []
    common = {"uv_layout": "mp468-v1", "uv_size": SIZE, "pipeline_name": "synthetic", "config_hash": "synthetic",
              "build_hash": "synthetic", "extractor_id": "truth", "git_commit": None, "dependencies": {}, "device": "cpu"}
    for i in range(n + 6):
        bare = skin_albedo(raster, np.random.default_rng(seed * 1000 + i))
        makeup = i < n
        if makeup:
            t = rng.uniform(0, 1)
            colour = np.array([0.75, 0.10, 0.20]) * (1 - t) + np.array([0.45, 0.05, 0.30]) * t
            made = apply_makeup(bare, lipstick_look(raster, colour, rng.uniform(0.5, 0.9)), raster)
        else:
            from mkdata.makeup.synthetic import MakeupSpec

            made = apply_makeup(bare, MakeupSpec(), raster)
        hwc = lambda x: x.permute(1, 2, 0).numpy()  # noqa: E731
        sample_id = hashlib.sha256(f"{seed}-{i}".encode()).hexdigest()[:16]
        rel = Path("samples") / sample_id / "v1" / "materials.exr"
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        write_exr(root / rel, {"albedo": hwc(made.albedo), "bare": hwc(made.bare), "makeup": hwc(made.makeup),
                               "alpha": hwc(made.alpha), "makeup_blend": hwc(made.makeup_blend)}, kind="materials",
                  attributes={"mkdata:uv_layout": "mp468-v1"})
        sample = {"id": sample_id, "source_path": f"img{i}.png", "duplicate_paths": [], "label": "makeup" if makeup else "non-makeup",
                  "split": "all", "mask_path": None, "mask_labels": None, "file_bytes": 1, "input_sha256": sample_id * 4}
        row = sample_row_base(sample, common)
        row.update(status="ok", exr_path=rel.as_posix())
        rows.append(row)
    commit_catalog(root, rows)
    return root


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic-ds"))
