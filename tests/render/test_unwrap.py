"""Unwrap and render-back on a real detected geometry (grace_hopper.jpg, public domain)."""

from __future__ import annotations

import pytest
import torch

from mkdata.render.filters import gaussian_blur2d
from mkdata.render.mesh_view import face_view
from mkdata.render.render_back import render_back
from mkdata.render.unwrap import UnwrapSettings, unwrap
from mkdata.uv.layout import rasterize_layout


def smooth_texture(size: int, seed: int = 0) -> torch.Tensor:
    """A band-limited random texture in [0.1, 0.7] (what skin-like textures look like)."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.rand(1, 3, size, size, generator=g)
    tex = gaussian_blur2d(noise, sigma=size / 64)[0]
    tex = (tex - tex.amin((1, 2), keepdim=True)) / (
        tex.amax((1, 2), keepdim=True) - tex.amin((1, 2), keepdim=True)
    )
    return 0.1 + 0.6 * tex


@pytest.mark.parametrize("size,subdivision", [(512, 0), (512, 1), (256, 0)])
def test_render_then_unwrap_round_trip(hopper, layout, size, subdivision, device):
    image, geometry = hopper
    view = face_view(geometry, layout, subdivision=subdivision, device=device)
    raster = rasterize_layout(view.layout, size, device=device)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1).to(device)
    texture = smooth_texture(size).to(device)
    rendered = render_back(texture, view, photo)
    for name, picture, tolerance in (
        ("render", rendered.render, 0.02),
        ("composite", rendered.image, 0.02),
    ):
        back = unwrap(picture, view, raster)
        sel = back.visibility > 0.5
        assert float(sel.float().sum() / raster.covered.float().sum()) > 0.5
        rmse = float(((back.observed - texture)[:, sel] ** 2).mean().sqrt())
        assert rmse <= tolerance, (name, rmse)


def test_visibility_invariants(hopper, layout):
    image, geometry = hopper
    view = face_view(geometry, layout)
    raster = rasterize_layout(layout, 256)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    tex = unwrap(photo, view, raster)
    vis = tex.visibility
    assert float(vis.min()) >= 0 and float(vis.max()) <= 1
    assert not bool((vis[~raster.covered] > 0).any())
    assert not bool((vis[tex.cosine < UnwrapSettings().cos_min] > 0).any())  # facing away -> 0
    assert float(vis[tex.cosine > 0.9].mean()) > 0.95  # frontal, unoccluded skin -> ~1
    # foreshortening: visibility does not increase as the surface turns away
    order = torch.argsort(tex.cosine[raster.covered])
    v = vis[raster.covered][order]
    low, high = v[: len(v) // 4].mean(), v[-len(v) // 4 :].mean()
    assert low < high


def test_image_mask_zeroes_visibility(hopper, layout):
    image, geometry = hopper
    view = face_view(geometry, layout)
    raster = rasterize_layout(layout, 256)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    mask = torch.ones(photo.shape[1:])
    mask[:, : int(geometry.box[0] + geometry.face_width / 2)] = (
        0  # hide the image's left half of the face
    )
    tex = unwrap(photo, view, raster, mask=mask)
    left_of_photo = tex.image_xy[..., 0] < geometry.box[0] + geometry.face_width / 2 - 2
    assert not bool((tex.visibility[left_of_photo & raster.covered] > 0).any())
    assert float(tex.visibility[~left_of_photo & raster.covered].mean()) > 0.5


def test_texels_off_the_image_are_invisible(hopper, layout):
    image, geometry = hopper
    raster = rasterize_layout(layout, 256)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    crop_x = int(geometry.box[0] + 0.3 * geometry.face_width)
    import dataclasses

    cropped_geometry = dataclasses.replace(
        geometry,
        vertices=geometry.vertices - [crop_x, 0, 0],
        image_size=(photo.shape[1], photo.shape[2] - crop_x),
        box=(geometry.box[0] - crop_x, geometry.box[1], geometry.box[2] - crop_x, geometry.box[3]),
    )
    cview = face_view(cropped_geometry, layout)
    tex = unwrap(photo[:, :, crop_x:].contiguous(), cview, raster)
    off = tex.image_xy[..., 0] < 0
    assert bool(off.any()) and not bool((tex.visibility[off] > 0).any())


def test_render_back_composite_keeps_the_background_off_the_face(hopper, layout):
    image, geometry = hopper
    view = face_view(geometry, layout)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1)
    out = render_back(torch.zeros(3, 256, 256), view, photo)
    far = view.full_size(torch.zeros_like(view.fragments.depth), fill=1.0) > 0.5
    assert torch.equal(out.image[:, far], photo[:, far])
    assert out.image.shape == photo.shape and float(out.alpha.max()) == 1.0
    inside = out.alpha >= 1.0
    assert float(out.image[:, inside].abs().max()) == 0.0
