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
