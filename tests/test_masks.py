"""Image masks from label maps (both label orders) and from the mesh."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mkdata.errors import ConfigError
from mkdata.masks import (
    label_order_names,
    load_label_order,
    mask_from_labels,
    mask_from_mesh,
    resize_nearest,
)
from mkdata.render.mesh_view import face_view
from mkdata.uv.regions import REGION_CODES


def test_label_orders_ship_and_parse():
    assert {"celebamask19", "mt14"} <= set(label_order_names())
    celeb = load_label_order("celebamask19")
    mt = load_label_order("mt14")
    assert len(celeb.classes) == 19 and len(mt.classes) == 14
    assert (
        celeb.classes[12:14] == ("u_lip", "l_lip")
        and mt.classes[7] == "u_lip"
        and mt.classes[9] == "l_lip"
    )
    with pytest.raises(ConfigError, match="unknown label order"):
        load_label_order("ade20k")


@pytest.mark.parametrize(
    "order_name,texture,other",
    [
        ("celebamask19", [1, 2, 3, 10, 12, 13], [0, 4, 5, 6, 11, 17]),
        ("mt14", [1, 2, 3, 6, 7, 9], [0, 4, 5, 8, 10, 13]),
    ],
)
def test_mask_from_labels_known_answer(order_name, texture, other):
    order = load_label_order(order_name)
    labels = np.array([texture + other], dtype=np.uint8)
    mask = mask_from_labels(labels, labels.shape, order)
    np.testing.assert_array_equal(mask[0], [1] * len(texture) + [0] * len(other))


def test_resize_nearest_keeps_labels_and_scales():
    labels = np.arange(16, dtype=np.uint8).reshape(4, 4)
    up = resize_nearest(labels, 8, 8)
    assert set(np.unique(up)) == set(range(16)) and up[0, 0] == 0 and up[7, 7] == 15
    down = resize_nearest(np.kron(labels, np.ones((128, 128), np.uint8)), 361, 361)
    assert down.shape == (361, 361) and set(np.unique(down)) <= set(range(16))


def test_mesh_mask_rejects_an_occluder(hopper, layout):
    image, geometry = hopper
    view = face_view(geometry, layout)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1).clone()
    clean = mask_from_mesh(photo, view)
    covered = view.full_size(view.fragments.covered.float()) > 0.5
    assert float(clean[covered].mean()) > 0.85
    # paint a dark-brown "hair lock" across the forehead
    x0, x1 = (
        int(geometry.box[0] + 0.3 * geometry.face_width),
        int(geometry.box[0] + 0.6 * geometry.face_width),
    )
    y0 = int(geometry.box[1] + 0.05 * geometry.face_width)
    photo[:, y0 : y0 + 25, x0:x1] = torch.tensor([0.03, 0.015, 0.008])[:, None, None]
    masked = mask_from_mesh(photo, view)
    lock = torch.zeros_like(covered)
    lock[y0 + 3 : y0 + 22, x0 + 3 : x1 - 3] = True
    lock &= covered
    assert float(masked[lock].mean()) < 0.05
    assert float(masked[covered & ~lock].mean()) > 0.8


def _striped_disc(side: int):
    """A disc of smooth skin (a gentle luminance ramp) with two patches of 2-texel stripes at
    the scale of ``side``: one reaching the disc's edge, one inside it."""
    yy, xx = torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij")
    centre, radius = side / 2, side * 0.45
    covered = (yy - centre) ** 2 + (xx - centre) ** 2 < radius**2
    pores = 0.02 * torch.randn(side, side, generator=torch.Generator().manual_seed(0))
    log_lum = torch.log(0.3 + 0.2 * xx / side).double() + pores.double()
    stripes = 0.5 * torch.sign(torch.sin(xx * np.pi * 128 / side / 2)).double()
    edge = (yy > side * 0.2) & (yy < side * 0.35) & (xx < side * 0.35) & covered
    inner = (yy > side * 0.55) & (yy < side * 0.7) & (xx > side * 0.4) & (xx < side * 0.6)
    log_lum = log_lum + torch.where(edge | inner, stripes, 0.0)
    return log_lum, covered, edge, inner


@pytest.mark.parametrize("side", [128, 512])
def test_texture_outliers_take_detail_that_reaches_the_border(side):
    from mkdata.masks import texture_outliers

    log_lum, covered, edge, inner = _striped_disc(side)
    flagged = texture_outliers(log_lum, covered, covered, face_width=side * 0.9, threshold=1.0)
    assert float(flagged[edge].float().mean()) > 0.9
    assert float(flagged[inner].float().mean()) < 0.02
    assert float(flagged[covered & ~edge & ~inner].float().mean()) < 0.1
    # without the stripes nothing stands out
    pores = 0.02 * torch.randn(side, side, generator=torch.Generator().manual_seed(1))
    smooth = torch.log(0.3 + 0.2 * torch.arange(side).double() / side) + pores.double()
    none = texture_outliers(smooth, covered, covered, face_width=side * 0.9, threshold=1.0)
    assert not bool(none.any())


def test_mesh_mask_texture_test_rejects_skin_coloured_hair(hopper, layout):
    import dataclasses

    from mkdata.settings import MeshMaskSettings

    image, geometry = hopper
    view = face_view(geometry, layout)
    photo = torch.from_numpy(image.linear).permute(2, 0, 1).clone()
    covered = view.full_size(view.fragments.covered.float()) > 0.5
    ys, xs = torch.nonzero(covered, as_tuple=True)
    # a lock of skin-coloured strands coming in from the face's left edge at the temple height,
    # and the same strands in the middle of a cheek
    left, top = int(xs.min()), int(ys.min())
    height = int(ys.max()) - top
    width = int(xs.max()) - left
    skin = photo[:, covered].median(dim=1).values[:, None, None]
    lock = torch.zeros_like(covered)
    lock[top + height // 4 : top + height // 4 + 20, : left + width // 5] = True
    island = torch.zeros_like(covered)
    row, col = top + 2 * height // 3, left + width // 4
    island[row : row + 14, col : col + 20] = True
    # the test judges skin regions only (lips, brows and eye surrounds keep all their pixels)
    tid = view.fragments.triangle_id
    region = torch.as_tensor(view.layout.triangle_region)[tid.clamp(min=0)]
    skin_codes = [REGION_CODES[n] for n in ("other_skin", "forehead", "left_cheek", "right_cheek")]
    skin_regions = view.full_size(torch.isin(region, torch.tensor(skin_codes)).float()) > 0.5
    lock &= covered & skin_regions
    island &= covered & skin_regions
    assert int(lock.sum()) > 300 and int(island.sum()) > 200
    x = torch.arange(photo.shape[-1])
    strands = 1.0 + 0.45 * torch.sign(torch.sin(x * np.pi / 3))[None, None, :]
    painted = torch.where(lock | island, skin * strands, photo)
    colour_only = mask_from_mesh(painted, view)
    assert float(colour_only[lock].mean()) > 0.8  # the colour test lets them pass
    settings = dataclasses.replace(MeshMaskSettings(), texture_threshold=1.0)
    with_texture = mask_from_mesh(painted, view, settings)
    assert float(with_texture[lock].mean()) < 0.2
    assert float(with_texture[island].mean()) > 0.9  # not connected to the border
    # off by default, and 0 computes what it computed before
    assert MeshMaskSettings().texture_threshold == 0
    assert torch.equal(mask_from_mesh(painted, view, MeshMaskSettings()), colour_only)
