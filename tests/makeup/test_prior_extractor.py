"""The default extractor: the lips judged as one region against natural lips, one opacity over them,
the eye sockets' natural colour, visibility, and the natural colours measured on bare faces."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from mkdata.makeup.prior_extractor import PriorExtractor, PriorExtractorSettings, lip_log_ratio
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
    mean = torch.tensor(extractor.lip_stats[0])[:, None]
    for _ in range(3):  # the prior's detail term follows the lips a little: settle it
        prior, _ = extractor.bare_prior(bare, raster)
        bare[:, lips] = (prior[:, lips] * torch.exp(mean)).clamp(0, 1)
    return bare


def test_lip_distance_is_the_mahalanobis_distance(raster):
    extractor = PriorExtractor()
    mean, cov = (torch.tensor(v, dtype=torch.float64) for v in extractor.lip_stats)
    prior = torch.full((3, raster.size, raster.size), 0.3)
    lips = raster.masks["lips"]
    chol = torch.linalg.cholesky(cov)
    for k, direction in ((0.0, (1.0, 0.0, 0.0)), (2.0, (0.0, 0.6, 0.8)), (5.0, (1.0, 0.0, 0.0))):
        step = (mean + k * chol @ torch.tensor(direction, dtype=torch.float64)).float()
        albedo = prior.clone()
        albedo[:, lips] = prior[:, lips] * torch.exp(step)[:, None]
        assert torch.allclose(lip_log_ratio(albedo, prior, raster), step, atol=1e-5)
        assert abs(float(extractor.lip_distance(albedo, prior, raster)) - k) < 1e-3


def test_lip_halves_take_the_nearer_half(raster):
    """A lipstick moves both halves of the lips; a half sampled wrongly (a grazing view) moves
    only its own: with ``lip_halves`` the distance is the nearer half's, so one wrong half no
    longer makes a lipstick, and a real one still does."""
    extractor = PriorExtractor()
    whole = PriorExtractor(replace(PriorExtractorSettings(), lip_halves=False))
    assert extractor.settings.lip_halves
    mean, cov = (torch.tensor(v, dtype=torch.float64) for v in extractor.lip_stats)
    chol = torch.linalg.cholesky(cov)
    prior = torch.full((3, raster.size, raster.size), 0.3)
    lips = raster.masks["lips"]
    # the left half and a little more: past the median of the whole lips
    left = lips & (torch.arange(raster.size)[None, :] < int(0.56 * raster.size))

    def shifted(region, k):
        step = (mean + k * chol @ torch.tensor((1.0, 0.0, 0.0), dtype=torch.float64)).float()
        albedo = prior.clone()
        albedo[:, lips] = prior[:, lips] * torch.exp(mean.float())[:, None]
        albedo[:, region] = prior[:, region] * torch.exp(step)[:, None]
        return albedo

    one_half = shifted(left, 8.0)
    assert float(extractor.lip_distance(one_half, prior, raster)) < 1e-3
    assert float(whole.lip_distance(one_half, prior, raster)) > 3
    both = shifted(lips, 8.0)
    assert abs(float(extractor.lip_distance(both, prior, raster)) - 8.0) < 1e-3
    # a half the photo did not show does not count: the other half decides alone
    hidden = torch.ones(raster.size, raster.size)
    hidden[:, : raster.size // 2] = 0
    assert (
        abs(float(extractor.lip_distance(shifted(lips, 8.0), prior, raster, hidden)) - 8.0) < 1e-3
    )
    assert float(extractor.lip_distance(one_half, prior, raster, hidden)) < 1e-3


def test_region_lip_test_finds_lipsticks_near_the_natural_colour(raster):
    """A lipstick close to natural lips moves every lip texel a little: texel by texel it stays
    under the noise, the region's mean does not."""
    lips = raster.masks["lips"]
    region = PriorExtractor()
    per_texel = PriorExtractor(replace(PriorExtractorSettings(), lip_test=False))
    assert region.settings.lip_test
    lip_rmse = lambda out, made: float(
        (out.makeup_blend - made.makeup_blend)[:, lips].pow(2).mean().sqrt()
    )  # noqa: E731
    for seed in (0, 1, 2):
        bare = average_lipped(raster, seed)
        assert float(region.lip_distance(bare, region.bare_prior(bare, raster)[0], raster)) < 1e-3
        assert (
            float((1 - region.extract(bare, raster).alpha[0])[lips].mean()) < 0.01
        )  # natural lips stay bare
        made = apply_makeup(
            bare, MakeupSpec(lipstick=Lipstick(colour=(0.75, 0.3, 0.3), opacity=0.8)), raster
        )
        found, missed = region.extract(made.albedo, raster), per_texel.extract(made.albedo, raster)
        found_cover, missed_cover = (
            float((1 - out.alpha[0])[lips].mean()) for out in (found, missed)
        )
        assert found_cover > 0.55 and missed_cover < 0.6 * found_cover
        assert lip_rmse(found, made) < 0.5 * lip_rmse(missed, made)


def test_a_lipstick_found_covers_the_lips_with_one_opacity(raster):
    lips = raster.masks["lips"]
    bare = average_lipped(raster, 4)
    made = apply_makeup(
        bare, MakeupSpec(lipstick=Lipstick(colour=(0.8, 0.1, 0.3), opacity=0.7)), raster
    )
    uniform = PriorExtractor().extract(made.albedo, raster)
    per_texel = PriorExtractor(replace(PriorExtractorSettings(), lip_uniform=False)).extract(
        made.albedo, raster
    )
    inner = lips & (
        torch.nn.functional.max_pool2d((~lips).float()[None, None], 5, 1, 2)[0, 0] == 0
    )  # away from the alpha blur
    cov = (1 - uniform.alpha[0])[inner]
    assert float(cov.min()) > 0.6 and float(cov.max() - cov.min()) < 1e-3
    assert float((1 - per_texel.alpha[0])[inner].std()) > 10 * float(cov.std())
    # the blend still holds exactly, and the bare lips come back near the natural lips
    torch.testing.assert_close(
        uniform.alpha * uniform.bare + (1 - uniform.alpha) * uniform.makeup,
        made.albedo,
        atol=2e-3,
        rtol=0,
    )
    assert float((uniform.bare - bare)[:, lips].abs().mean()) < 0.6 * float(
        (made.albedo - bare)[:, lips].abs().mean()
    )


def test_eye_sockets_keep_their_natural_colour_in_the_prior(raster):
    extractor = PriorExtractor()
    plain = PriorExtractor(replace(PriorExtractorSettings(), eye_ratio=False))
    albedo = skin_albedo(raster, np.random.default_rng(5))
    eyes = raster.masks["eye_surrounds"]
    with_ratio, _ = extractor.bare_prior(albedo, raster)
    without, _ = plain.bare_prior(albedo, raster)
    ratio = torch.tensor(extractor.natural.eye_ratio)
    assert all(r < 1 for r in extractor.natural.eye_ratio)  # sockets are darker than the skin tone
    got = (with_ratio[:, eyes] / without[:, eyes].clamp(min=1e-4)).median(1).values
    torch.testing.assert_close(got, ratio, atol=0.02, rtol=0)


def test_the_lip_test_judges_the_texels_the_photo_showed(raster):
    # the whole lips' distance (with halves, the right half alone would already decide)
    extractor = PriorExtractor(replace(PriorExtractorSettings(), lip_halves=False))
    bare = average_lipped(raster, 6)
    prior, _ = extractor.bare_prior(bare, raster)
    lips = raster.masks["lips"]
    left = lips & (
        torch.arange(raster.size)[None, :] < int(0.56 * raster.size)
    )  # more than half: past the median
    guessed = bare.clone()
    guessed[:, left] = torch.tensor([0.9, 0.9, 0.9])[
        :, None
    ]  # the completion's guess where the photo showed nothing
    visibility = (~left).float()
    assert float(extractor.lip_distance(guessed, prior, raster)) > 5
    assert float(extractor.lip_distance(guessed, prior, raster, visibility)) < 1e-3
    assert (
        float((1 - extractor.extract(guessed, raster, visibility=visibility).alpha[0])[lips].mean())
        < 0.01
    )


def test_natural_colours_measured_on_faces_of_known_colour(raster, tmp_path):
    from mkdata.errors import ConfigError
    from mkdata.makeup.natural_colours import NaturalColours
    from mkdata.makeup.training import measure_natural_colours

    raw = PriorExtractor(natural=None)
    lips, eyes = raster.masks["lips"], raster.masks["eye_surrounds"]
    lip_log, eye_log = torch.tensor([-0.2, -0.8, -0.6]), torch.tensor([-0.3, -0.4, -0.45])
    faces = []
    for seed in range(8):
        albedo = skin_albedo(raster, np.random.default_rng(100 + seed))
        field = raw.skin_field(albedo, raster)
        jitter = torch.tensor([0.02, -0.03, 0.01]) * (seed - 3.5) / 3.5
        albedo[:, lips] = field[:, lips] * torch.exp(lip_log + jitter)[:, None]
        albedo[:, eyes] = field[:, eyes] * torch.exp(eye_log)[:, None]
        faces.append((albedo, raster))
    natural = measure_natural_colours(faces, source="procedural")
    np.testing.assert_allclose(natural.lip_log_mean, lip_log.numpy(), atol=0.02)
    np.testing.assert_allclose(natural.eye_log_mean, eye_log.numpy(), atol=0.03)
    assert natural.faces == 8 and np.asarray(natural.lip_test_cov).shape == (3, 3)
    path = natural.save(tmp_path / "natural.json")
    assert NaturalColours.load(path) == natural
    (tmp_path / "bad.json").write_text(
        '{"format": "mkdata-natural-colours-v1", "lip_log_mean": [1, 2]}'
    )
    with pytest.raises(ConfigError, match="bad.json"):
        NaturalColours.load(tmp_path / "bad.json")
    with pytest.raises(ConfigError, match="at least 5"):
        measure_natural_colours(faces[:3])


def test_the_shipped_natural_colours_say_what_they_saw():
    natural = PriorExtractor().natural
    assert "mt-sample" in natural.source and natural.faces == 31
