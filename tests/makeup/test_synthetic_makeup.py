"""The parametric makeup generator: the alpha-blend identity holds exactly, layers stay in place."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mkdata.errors import ConfigError
from mkdata.makeup.synthetic import Lipstick, MakeupSpec, apply_makeup, sample_spec, spec_from_toml
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import rasterize_layout


@pytest.fixture(scope="module")
def raster(layout):
    return rasterize_layout(layout, 128)


@pytest.mark.parametrize("seed", range(5))
def test_random_looks_satisfy_the_blend_exactly(raster, seed):
    bare = skin_albedo(raster, np.random.default_rng(seed))
    made = apply_makeup(bare, sample_spec(np.random.default_rng(100 + seed)), raster)
    recon = made.alpha * made.bare + (1 - made.alpha) * made.makeup
    assert torch.allclose(recon, made.albedo, atol=1e-5)
    assert float(made.alpha.min()) >= 0 and float(made.alpha.max()) <= 1
    assert not bool((made.alpha[0][~raster.covered] < 1).any())


def test_lipstick_only_touches_the_lips(raster):
    bare = skin_albedo(raster, np.random.default_rng(0))
    made = apply_makeup(bare, MakeupSpec(lipstick=Lipstick(softness=0.0)), raster)
    painted = made.alpha[0] < 1
    assert bool(painted[raster.masks["lips"]].all())
    assert not bool(painted[~raster.masks["lips"]].any())
    red = made.albedo[:, raster.masks["lips"]].mean(1)
    assert float(red[0]) > 2 * float(red[1])


def test_spec_from_toml(tmp_path):
    path = tmp_path / "look.toml"
    path.write_text(
        "[lipstick]\ncolour = [0.6, 0.05, 0.1]\nopacity = 0.9\n[blush]\nspread = 0.05\n"
    )
    spec = spec_from_toml(path)
    assert (
        spec.lipstick.colour == (0.6, 0.05, 0.1)
        and spec.blush.spread == 0.05
        and spec.eyeshadow is None
    )
    path.write_text("[lipstik]\nopacity = 1\n")
    with pytest.raises(ConfigError, match="unknown makeup layers"):
        spec_from_toml(path)
    path.write_text("[lipstick]\nshine = 1\n")
    with pytest.raises(ConfigError, match="unknown keys"):
        spec_from_toml(path)


def test_prior_extractor_is_exact_and_finds_lipstick(raster):
    from mkdata.makeup.prior_extractor import PriorExtractor

    bare = skin_albedo(raster, np.random.default_rng(7))
    made = apply_makeup(
        bare, MakeupSpec(lipstick=Lipstick(colour=(0.75, 0.05, 0.15), opacity=0.9)), raster
    )
    out = PriorExtractor().extract(made.albedo, raster)
    face = raster.covered
    recon = out.alpha * out.bare + (1 - out.alpha) * out.makeup
    assert torch.allclose(recon[:, face], made.albedo[:, face], atol=1e-5)
    lips, forehead = raster.masks["lips"], raster.masks["forehead"]
    assert float((1 - out.alpha[0])[lips].mean()) > 0.5
    assert float((1 - out.alpha[0])[forehead].mean()) < 0.02
