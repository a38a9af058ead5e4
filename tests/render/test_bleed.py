"""The render-back's bleed: the ring-by-ring computation equals the box-convolution definition."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from mkdata.render.render_back import bleed


def _bleed_by_convolution(values, cover, radius):
    """The definition: repeated zero-padded 3x3 box sums over the whole window."""
    out, weight = values * cover, cover.clone()
    kernel = torch.ones(1, 1, 3, 3, dtype=values.dtype)
    for _ in range(radius):
        acc = F.conv2d(out[:, None], kernel, padding=1)[:, 0]
        total = F.conv2d(weight[None, None], kernel, padding=1)[0, 0]
        fill = (weight == 0) & (total > 0)
        out = torch.where(fill, acc / total.clamp(min=1e-12), out)
        weight = torch.where(fill, torch.ones_like(weight), weight)
    return out


@pytest.mark.parametrize("size, radius", [((40, 50), 1), ((120, 90), 4), ((200, 260), 30)])
def test_bleed_equals_the_box_convolution_definition(size, radius):
    torch.manual_seed(radius)
    h, w = size
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
    cover = ((xx**2 + (1.3 * yy) ** 2 + 0.1 * torch.sin(9 * xx)) < 0.6).float()
    cover[: h // 8] = 0  # the face cut by the window's top edge
    cover[h // 2, w // 3] = 0  # a hole inside
    values = torch.rand(3, h, w)
    reference = _bleed_by_convolution(values, cover, radius)
    found = bleed(values, cover, radius)
    assert torch.allclose(found, reference, atol=1e-6, rtol=0)
    # covered pixels keep their values; filled ones are averages of what is around them
    assert torch.equal(found[:, cover > 0], values[:, cover > 0])
    reached = (found.abs().sum(0) > 0) & (cover == 0)
    assert reached.any() and found[:, reached].max() <= 1 and found[:, reached].min() >= 0


def test_bleed_of_nothing_and_of_everything():
    values = torch.rand(2, 10, 12)
    assert torch.equal(bleed(values, torch.zeros(10, 12), 3), torch.zeros(2, 10, 12))
    assert torch.equal(bleed(values, torch.ones(10, 12), 3), values)
