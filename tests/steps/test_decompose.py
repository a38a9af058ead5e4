"""Steps 1-2 on synthetic portraits with known materials (grace_hopper.jpg geometry)."""

from __future__ import annotations

import math

import pytest
import torch

from mkdata.config import load_pipeline
from mkdata.metrics import rmse, rmse_after_gain
from mkdata.shading.sh import fit_directional_light
from mkdata.steps.decompose import decompose
from mkdata.steps.unwrap import loaded_from_linear, unwrap_loaded
from mkdata.synthetic import make_scene


@pytest.fixture(scope="module")
def scenes(hopper, layout):
    image, geometry = hopper
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    config = load_pipeline("preview")
    out = []
    for seed in (0, 1):
        scene = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=seed)
        unwrapped = unwrap_loaded(
            loaded_from_linear(scene.image), geometry, config=config, layout=layout
        )
        out.append((scene, unwrapped, decompose(unwrapped, config)))
    return out


def test_refined_albedo_matches_the_truth(scenes):
    for scene, unwrapped, result in scenes:
        seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
        assert rmse_after_gain(result.refined.albedo, scene.truth.albedo, seen) <= 0.03


def test_light_direction_within_ten_degrees(scenes):
    for scene, unwrapped, result in scenes:
        seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
        normals = unwrapped.texture.normal.permute(1, 2, 0)[seen][::8]
        fitted, _, _ = fit_directional_light(result.refined.sh, normals)
        angle = math.degrees(
            math.acos(float((fitted * scene.truth.light_direction).sum().clamp(-1, 1)))
        )
        assert angle <= 10.0, angle


def test_rerender_matches_the_completed_texture(scenes):
    for _, unwrapped, result in scenes:
        skin = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.masks["skin_only"]
        assert rmse(result.refined.reconstruction, result.completion.texture, skin) <= 0.02
        assert torch.allclose(
            result.refined.normal.norm(dim=0)[unwrapped.raster.covered], torch.ones(1), atol=1e-4
        )


def test_same_face_under_three_lightings(hopper, layout):
    """Relighting consistency: the refined albedos of one face under three lights agree."""
    image, geometry = hopper
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    config = load_pipeline("preview")
    base = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=5)
    albedos, masks = [], []
    for seed in (11, 12, 13):
        scene = make_scene(
            photo, geometry, layout, uv_size=config.uv_size, seed=seed, albedo=base.truth.albedo
        )
        unwrapped = unwrap_loaded(
            loaded_from_linear(scene.image), geometry, config=config, layout=layout
        )
        albedos.append(decompose(unwrapped, config).refined.albedo)
        masks.append((unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered)
    common = masks[0] & masks[1] & masks[2]
    mutual = [
        rmse_after_gain(albedos[i], albedos[j], common) for i in range(3) for j in range(i + 1, 3)
    ]
    assert max(mutual) <= 0.03, mutual


def test_a_pca_albedo_prior_file_plugs_in(hopper, layout, tmp_path):
    """A prior file (mean + components) drives the coarse step; its mean shows up in D_c."""
    import json

    import numpy as np

    from mkdata.priors import builtin_prior, load_albedo_prior
    from mkdata.steps.coarse import CoarseSettings, fit_coarse
    from mkdata.uv.layout import rasterize_layout

    raster = rasterize_layout(layout, 128)
    mean = builtin_prior(raster).mean.numpy()
    mean[0] *= 1.3  # a redder mean than the built-in one
    components = np.zeros((2, 3, 128, 128), np.float32)
    components[0, 1] = raster.covered.numpy() * 0.01
    np.savez(
        tmp_path / "albedo.npz",
        mean=mean,
        components=components,
        explained_variance=np.array([1.0, 0.5], np.float32),
        meta=np.array(json.dumps({"uv_layout": "mp468-v1", "kind": "albedo"})),
    )
    prior = load_albedo_prior(tmp_path / "albedo.npz", raster)
    assert prior.basis.shape == (2, 3, 128, 128) and prior.name == "albedo.npz"
    image, geometry = hopper
    from mkdata.config import load_pipeline
    from mkdata.steps.unwrap import unwrap_loaded

    unwrapped = unwrap_loaded(
        image, geometry, config=load_pipeline("preview").with_overrides(uv_size=128), layout=layout
    )
    coarse = fit_coarse(
        unwrapped.texture, unwrapped.raster, prior, CoarseSettings(iterations=30, fit_size=64)
    )
    assert coarse.albedo_coefficients.shape == (2,)
    bad = tmp_path / "bad.npz"
    np.savez(bad, mean=mean[:2], components=components, explained_variance=np.ones(2, np.float32))
    from mkdata.errors import ConfigError

    with pytest.raises(ConfigError, match="shapes"):
        load_albedo_prior(bad, raster)


@pytest.mark.parametrize("per_pass", [4, 3, 1])
def test_table1_rows_in_one_pass_equal_each_alone(scenes, monkeypatch, per_pass):
    """The rows of several textures rendered together (all four at once, three then one, one at
    a time: a large photo) are each one's own row, bit for bit, and the composites are
    render_back's."""
    from mkdata.metrics import ssim
    from mkdata.render.render_back import render_back
    from mkdata.steps import decompose as module
    from mkdata.steps.decompose import _srgb, table1_rows, table1_textures

    _, unwrapped, result = scenes[0]
    pixels = unwrapped.image_tensor()[0].numel()
    monkeypatch.setattr(module, "STACKED_ELEMENTS", 3 * pixels * per_pass)
    textures = table1_textures(result, {"half": result.refined.reconstruction * 0.5})
    rows, images = table1_rows(textures, unwrapped, keep=tuple(textures))
    assert table1_rows(textures, unwrapped, keep=("half",))[1].keys() == {"half"}
    assert list(rows) == ["coarse_no_specular", "coarse", "refined", "half"]
    photo = unwrapped.image_tensor()
    for name, texture in textures.items():
        alone = render_back(texture, unwrapped.view, photo)
        region = (alone.alpha >= 1.0) & (unwrapped.mask > 0.5)
        a, b = _srgb(alone.image), _srgb(photo)
        assert torch.equal(images[name], alone.image), name
        assert rows[name] == {
            "rmse": rmse(a, b, region),
            "ssim": ssim(a, b, region),
            "pixels": int(region.sum()),
        }, name
    assert rows["half"]["rmse"] > 2 * rows["refined"]["rmse"]
    assert rows["refined"]["pixels"] > 1000


def test_one_light_colour_shades_the_face_in_one_chromaticity(scenes, layout):
    """``preview-one-light``: the coarse and refined SH are of one colour, so the diffuse shading
    has one chromaticity over the face; on a scene lit by a light of one colour the albedo is as
    good as with free SH, and the free SH's shading changes colour across the face."""
    from mkdata.shading.sh import one_light_colour

    config = load_pipeline("preview-one-light")
    assert config.coarse.one_light_colour and config.refine.one_light_colour
    scene, unwrapped, free = scenes[0]
    result = decompose(unwrapped, config)
    face = unwrapped.raster.covered & (result.refined.diffuse_shading > 1e-2).all(0)
    for sh, shading in (
        (result.coarse.sh, result.coarse.diffuse_shading),
        (result.refined.sh, result.refined.diffuse_shading),
    ):
        torch.testing.assert_close(one_light_colour(sh), sh)
        ratio = (shading[0] / shading[2])[face]
        assert float(ratio.std()) < 1e-3 * float(ratio.mean())
    free_ratio = (free.refined.diffuse_shading[0] / free.refined.diffuse_shading[2])[face]
    assert float(free_ratio.std()) > 10 * float(ratio.std())
    seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
    assert rmse_after_gain(result.refined.albedo, scene.truth.albedo, seen) <= 0.03
