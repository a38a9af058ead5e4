"""Steps 1-2 on synthetic portraits with known materials (grace_hopper.jpg geometry)."""

from __future__ import annotations

import math

import pytest
import torch

from mkdata.config import load_pipeline
from mkdata.metrics import rmse
from mkdata.shading.sh import fit_directional_light
from mkdata.steps.decompose import decompose
from mkdata.steps.unwrap import loaded_from_linear, unwrap_loaded
from mkdata.synthetic import make_scene


def gained_rmse(estimate, truth, mask):
    """RMSE after one least-squares gain per colour channel (the albedo/light-colour ambiguity)."""
    gain = (estimate * truth)[:, mask].sum(1) / (estimate * estimate)[:, mask].sum(1).clamp(min=1e-8)
    return rmse(estimate * gain[:, None, None], truth, mask)


@pytest.fixture(scope="module")
def scenes(hopper, layout):
    image, geometry = hopper
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    config = load_pipeline("preview")
    out = []
    for seed in (0, 1):
        scene = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=seed)
        unwrapped = unwrap_loaded(loaded_from_linear(scene.image), geometry, config=config, layout=layout)
        out.append((scene, unwrapped, decompose(unwrapped, config)))
    return out


def test_refined_albedo_matches_the_truth(scenes):
    for scene, unwrapped, result in scenes:
        seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
        assert gained_rmse(result.refined.albedo, scene.truth.albedo, seen) <= 0.03


def test_light_direction_within_ten_degrees(scenes):
    for scene, unwrapped, result in scenes:
        seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
        normals = unwrapped.texture.normal.permute(1, 2, 0)[seen][::8]
        fitted, _, _ = fit_directional_light(result.refined.sh, normals)
        angle = math.degrees(math.acos(float((fitted * scene.truth.light_direction).sum().clamp(-1, 1))))
        assert angle <= 10.0, angle


def test_rerender_matches_the_completed_texture(scenes):
    for _, unwrapped, result in scenes:
        skin = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.masks["skin_only"]
        assert rmse(result.refined.reconstruction, result.completion.texture, skin) <= 0.02
        assert torch.allclose(result.refined.normal.norm(dim=0)[unwrapped.raster.covered], torch.ones(1), atol=1e-4)


def test_same_face_under_three_lightings(hopper, layout):
    """Relighting consistency: the refined albedos of one face under three lights agree."""
    image, geometry = hopper
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    config = load_pipeline("preview")
    base = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=5)
    albedos, masks = [], []
    for seed in (11, 12, 13):
        scene = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=seed, albedo=base.truth.albedo)
        unwrapped = unwrap_loaded(loaded_from_linear(scene.image), geometry, config=config, layout=layout)
        albedos.append(decompose(unwrapped, config).refined.albedo)
        masks.append((unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered)
    common = masks[0] & masks[1] & masks[2]
    mutual = [gained_rmse(albedos[i], albedos[j], common) for i in range(3) for j in range(i + 1, 3)]
    assert max(mutual) <= 0.03, mutual
