"""The default extractor's lip test: the lips are judged as one region against natural lips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from mkdata.makeup.prior_extractor import LIP_TEST_STATS, PriorExtractor, PriorExtractorSettings, lip_log_ratio
from mkdata.makeup.synthetic import Lipstick, MakeupSpec, apply_makeup
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import load_layout, rasterize_layout


@pytest.fixture(scope="module")
def raster():
    return rasterize_layout(load_layout(), 128)


def average_lipped(raster, seed):
    """A procedural bare face whose lips have exactly the mean colour the lip test expects of
    bare lips under the prior without a subspace."""
    extractor = PriorExtractor()
    bare = skin_albedo(raster, np.random.default_rng(seed))
    lips = raster.masks["lips"]
    mean = torch.tensor(LIP_TEST_STATS["ratio"][0])[:, None]
    for _ in range(3):  # the prior's detail term follows the lips a little: settle it
        prior, _ = extractor.bare_prior(bare, raster)
        bare[:, lips] = (prior[:, lips] * torch.exp(mean)).clamp(0, 1)
    return bare


def test_lip_distance_is_the_mahalanobis_distance(raster):
    extractor = PriorExtractor()
    mean, cov = (torch.tensor(v, dtype=torch.float64) for v in LIP_TEST_STATS["ratio"])
    prior = torch.full((3, raster.size, raster.size), 0.3)
    lips = raster.masks["lips"]
    chol = torch.linalg.cholesky(cov)
    for k, direction in ((0.0, (1.0, 0.0, 0.0)), (2.0, (0.0, 0.6, 0.8)), (5.0, (1.0, 0.0, 0.0))):
        step = (mean + k * chol @ torch.tensor(direction, dtype=torch.float64)).float()
        albedo = prior.clone()
        albedo[:, lips] = prior[:, lips] * torch.exp(step)[:, None]
        assert torch.allclose(lip_log_ratio(albedo, prior, raster), step, atol=1e-5)
        assert abs(float(extractor.lip_distance(albedo, prior, raster)) - k) < 1e-3


def test_region_lip_test_finds_lipsticks_near_the_natural_colour(raster):
    """A lipstick close to natural lips moves every lip texel a little: texel by texel it stays
    under the noise, the region's mean does not."""
    lips = raster.masks["lips"]
    region = PriorExtractor()
    per_texel = PriorExtractor(replace(PriorExtractorSettings(), lip_test=False))
    assert region.settings.lip_test
    lip_rmse = lambda out, made: float((out.makeup_blend - made.makeup_blend)[:, lips].pow(2).mean().sqrt())  # noqa: E731
    for seed in (0, 1, 2):
        bare = average_lipped(raster, seed)
        assert float(region.lip_distance(bare, region.bare_prior(bare, raster)[0], raster)) < 1e-3
        assert float((1 - region.extract(bare, raster).alpha[0])[lips].mean()) < 0.01  # natural lips stay bare
        made = apply_makeup(bare, MakeupSpec(lipstick=Lipstick(colour=(0.75, 0.3, 0.3), opacity=0.6)), raster)
        found, missed = region.extract(made.albedo, raster), per_texel.extract(made.albedo, raster)
        assert float((1 - found.alpha[0])[lips].mean()) > 0.4
        assert float((1 - missed.alpha[0])[lips].mean()) < 0.1
        assert lip_rmse(found, made) < 0.3 * lip_rmse(missed, made)
