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


@pytest.mark.parametrize(
    "shape, sigma, kernel_size, padding",
    [
        ((1, 7, 64, 64), 2.0, 11, "reflect"),
        ((2, 3, 40, 72), 1.5, 11, "reflect"),
        ((1, 9, 16, 16), 1.5, 11, "reflect"),
        ((1, 3, 4, 9), 1.5, 11, "reflect"),  # a side under the radius: replicated
        ((1, 7, 128, 128), 0.5, 3, "zeros"),
        ((1, 1, 33, 20), 3.0, None, "zeros"),
        ((1, 3, 256, 256), 256 / 14, None, "reflect"),  # the prior extractor's skin field
        ((1, 1, 200, 300), 8.0, None, "zeros"),
    ],
)
def test_small_images_blur_as_matrix_products_like_the_convolutions(
    shape, sigma, kernel_size, padding, monkeypatch
):
    """Up to MATMUL_MAX_SIDE, or with a kernel wide for the image, the blur is two matrix products
    with the padding folded in: the values and the gradient are the convolutions', to float32
    rounding."""
    import mkdata.render.filters as filters

    gen = torch.Generator().manual_seed(sum(shape))
    image = torch.rand(shape, generator=gen)
    weights = torch.rand(shape, generator=gen)
    largest = max(shape[-2:])
    results = []
    for side in (largest, 0):  # the products, then the convolutions
        monkeypatch.setattr(filters, "MATMUL_MAX_SIDE", side)
        monkeypatch.setattr(filters, "MATMUL_WIDE_MAX_SIDE", side)
        x = image.clone().requires_grad_(True)
        out = filters.gaussian_blur2d(x, sigma, kernel_size=kernel_size, padding=padding)
        (out * weights).sum().backward()
        results.append((out.detach(), x.grad))
    (products, grad_products), (convolved, grad_convolved) = results
    torch.testing.assert_close(products, convolved, rtol=0, atol=2e-6)
    torch.testing.assert_close(grad_products, grad_convolved, rtol=0, atol=2e-6)


def test_a_wide_kernel_on_a_large_image_is_blurred_as_products(monkeypatch):
    """Past MATMUL_MAX_SIDE the kernel's width decides: the skin field's sigma of a fourteenth of
    a 512 texture takes the products, an 11-tap kernel the convolutions."""
    import torch.nn.functional as F

    import mkdata.render.filters as filters

    calls = []
    conv2d = F.conv2d

    def counted(*args, **kwargs):
        calls.append(args[0].shape)
        return conv2d(*args, **kwargs)

    monkeypatch.setattr(filters.F, "conv2d", counted)
    image = torch.rand(1, 1, 512, 512)
    filters.gaussian_blur2d(image, 512 / 14)
    assert calls == []
    filters.gaussian_blur2d(image, 1.5, kernel_size=11)
    assert len(calls) == 2
    filters.gaussian_blur2d(torch.rand(1, 1, 2048, 64), 2048 / 14)  # too large for a matrix
    assert len(calls) == 4


def test_normalised_blur_ignores_what_the_weight_leaves_out():
    from mkdata.render.filters import normalised_blur

    weight = torch.zeros(1, 32, 32)
    weight[:, :, :16] = 1
    values = torch.full((2, 32, 32), 0.25)
    values[:, :, 16:] = 7.0  # outside the weight: must not leak into the left half
    out = normalised_blur(values, weight, 2.0)
    assert out.shape == (2, 32, 32)
    assert torch.allclose(out[:, :, :16], torch.full((2, 32, 16), 0.25), atol=1e-6)
