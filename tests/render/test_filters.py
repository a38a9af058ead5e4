"""Binary morphology: the separable square max equals the square max-pool, and known answers."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from mkdata.render.filters import dilate, erode


@pytest.mark.parametrize("radius", [1, 3, 12])
def test_separable_morphology_equals_the_square_max_pool(radius):
    torch.manual_seed(radius)
    mask = torch.rand(90, 70) > 0.35
    square = 2 * radius + 1
    grown = F.max_pool2d(mask.float()[None, None], square, stride=1, padding=radius)[0, 0] > 0.5
    shrunk = F.max_pool2d((~mask).float()[None, None], square, stride=1, padding=radius)[0, 0] < 0.5
    assert torch.equal(dilate(mask, radius), grown)
    assert torch.equal(erode(mask, radius), shrunk)


def test_morphology_known_answers():
    mask = torch.zeros(11, 11, dtype=torch.bool)
    mask[5, 5] = True
    assert dilate(mask, 2).sum() == 25 and dilate(mask, 2)[3:8, 3:8].all()
    block = torch.zeros(11, 11, dtype=torch.bool)
    block[2:9, 2:9] = True
    assert torch.equal(erode(block, 2), dilate(mask, 1))  # a 7x7 square eroded by 2: 3x3
    assert torch.equal(erode(mask, 0), mask) and torch.equal(dilate(mask, 0), mask)
