"""SH shading and the virtual light stage: known answers, gradients, invariants."""

from __future__ import annotations

import math

import pytest
import torch

from mkdata.shading import (
    blinn_phong,
    dominant_direction,
    icosahedron_directions,
    sh_basis,
    sh_shading,
    sh_uniform,
)
from mkdata.shading.sh import fibonacci_sphere, fit_directional_light
from mkdata.synthetic import directional_sh


def normal_map(n: int = 8, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(torch.randn(1, 3, n, n, generator=g, dtype=dtype), dim=1)


def test_uniform_light_gives_constant_shading(device):
    n = normal_map().to(device)
    shading = sh_shading(n, sh_uniform(level=0.7, device=device))
    assert torch.allclose(shading, torch.full_like(shading, 0.7), atol=1e-6)


def test_directional_light_approximates_clamped_cosine():
    d = torch.nn.functional.normalize(torch.tensor([0.3, -0.2, -1.0]), dim=0)
    coeffs = directional_sh(d, 1.0, 0.0, torch.ones(3))
    normals = fibonacci_sphere(2000)
    shading = sh_basis(normals) @ coeffs[0]
    exact = (normals @ d).clamp(min=0)
    # order-2 SH reproduces Lambertian irradiance to within a few per cent of its peak
    assert float((shading - exact).abs().max()) < 0.1
    # at the peak the order-2 truncation overshoots by about 6 % (Ramamoorthi and Hanrahan 2001
    # give a worst case of about 9 % for the clamped cosine)
    assert float(shading[torch.argmax(normals @ d)]) == pytest.approx(1.0, abs=0.08)


def test_shading_is_linear_in_the_coefficients():
    n = normal_map()
    a, b = torch.randn(1, 3, 9), torch.randn(1, 3, 9)
    assert torch.allclose(
        sh_shading(n, a + 2 * b), sh_shading(n, a) + 2 * sh_shading(n, b), atol=1e-5
    )


def test_shading_is_the_basis_weighted_by_the_coefficients():
    # sh_shading evaluates the basis channel-first; it must equal sum_k L_ck Y_k(n) per texel
    n = normal_map(6, seed=3, dtype=torch.float64)
    c = torch.randn(2, 3, 9, dtype=torch.float64)
    expected = torch.einsum(
        "bhwk,bck->bchw", sh_basis(n.expand(2, -1, -1, -1).permute(0, 2, 3, 1)), c
    )
    assert torch.allclose(sh_shading(n.expand(2, -1, -1, -1), c), expected, rtol=1e-12, atol=1e-14)
    assert torch.allclose(
        sh_shading(n, c), expected, rtol=1e-12, atol=1e-14
    )  # one normal map, two lights
    # the hand-written gradient, with one light shared by a batch of normal maps
    normals = (
        normal_map(4, seed=4, dtype=torch.float64)
        .expand(3, -1, -1, -1)
        .clone()
        .requires_grad_(True)
    )
    assert torch.autograd.gradcheck(sh_shading, (normals, c[:1].clone().requires_grad_(True)))


def test_gradients_float64():
    n = normal_map(4, dtype=torch.float64).requires_grad_(True)
    c = torch.randn(1, 3, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sh_shading, (n, c))
    i = torch.rand(1, 3, dtype=torch.float64, requires_grad=True)
    rho = torch.full((1, 3), 20.0, dtype=torch.float64, requires_grad=True)
    front = torch.nn.functional.normalize(
        torch.tensor([[[0.1, 0.1, -1.0], [0.3, 0.0, -1.0], [0.0, 0.2, -1.0]]], dtype=torch.float64),
        dim=-1,
    )
    assert torch.autograd.gradcheck(
        lambda d_, i_, r_: blinn_phong(n, d_, i_, r_), (front.requires_grad_(True), i, rho)
    )


def test_icosahedron_directions():
    d = icosahedron_directions()
    assert d.shape == (20, 3)
    assert torch.allclose(d.norm(dim=1), torch.ones(20), atol=1e-6)
    cos = d @ d.T - 2 * torch.eye(20)
    nearest = cos.max(1).values
    assert torch.allclose(nearest, nearest[0].expand(20), atol=1e-5)  # every face centre alike
    assert torch.allclose(d.sum(0), torch.zeros(3), atol=1e-5)  # antipodal pairs


def test_blinn_phong_peak_and_back_lights():
    light = torch.tensor([[[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]])  # in front of the face, behind it
    n = torch.tensor([0.0, 0.0, -1.0]).view(
        1, 3, 1, 1
    )  # facing the camera: h = n for the front light
    s = blinn_phong(n, light, torch.tensor([[0.4, 5.0]]), torch.tensor([[200.0, 200.0]]))
    assert float(s) == pytest.approx(0.4, abs=1e-5)
    away = torch.nn.functional.normalize(torch.tensor([1.0, 0.0, -0.2]), dim=0).view(1, 3, 1, 1)
    assert (
        float(blinn_phong(away, light[:, :1], torch.tensor([[1.0]]), torch.tensor([[200.0]])))
        < 1e-6
    )


def test_light_direction_fit_recovers_the_light():
    normals = fibonacci_sphere(3000)
    normals = normals[normals[:, 2] < -0.2]  # the normals a camera sees on a face
    for direction in ([0.4, 0.2, -0.9], [-0.6, 0.3, -0.7], [0.0, -0.5, -0.85]):
        d = torch.nn.functional.normalize(torch.tensor(direction), dim=0)
        coeffs = directional_sh(d, 0.8, 0.4, torch.ones(3))
        fitted, intensity, ambient = fit_directional_light(coeffs, normals)
        angle = math.degrees(math.acos(float((fitted * d).sum().clamp(-1, 1))))
        assert angle < 3.0 and intensity > 0
        assert (
            float((dominant_direction(coeffs[None])[0] * d).sum()) > 0.99
        )  # exact SH: band 1 is fine too


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        sh_shading(torch.zeros(3, 4, 4), sh_uniform())
    with pytest.raises(ValueError, match=r"\(B, 3, 9\)"):
        sh_shading(normal_map(), torch.zeros(1, 27))


def _blinn_phong_reference(normals, directions, intensities, shininess):
    """The Blinn-Phong sum written with autograd's operations (what blinn_phong computes)."""
    view = torch.tensor([0.0, 0.0, -1.0], dtype=normals.dtype)
    half = torch.nn.functional.normalize(directions + view, dim=-1)
    n_dot_h = torch.einsum("bchw,blc->blhw", normals, half).clamp(0.0, 1.0).clamp(min=1e-6)
    n_dot_l = torch.einsum("bchw,blc->blhw", normals, directions)
    lobe = torch.exp(shininess[..., None, None] * torch.log(n_dot_h)) * (n_dot_l > 0)
    return (intensities[..., None, None] * lobe).sum(1, keepdim=True)


def test_blinn_phong_matches_autograd_of_its_formula():
    """The fused function against the formula through autograd: values and every gradient, with
    shininess from 2 to 800 (most lobes far under e^-80), texels facing away from lights and
    normals exactly at the camera (n . h = 1, the clamp's edge)."""
    gen = torch.Generator().manual_seed(3)
    normals = torch.nn.functional.normalize(
        torch.randn(2, 3, 9, 11, generator=gen, dtype=torch.float64)
        + torch.tensor([0.0, 0.0, -1.5], dtype=torch.float64).view(1, 3, 1, 1),
        dim=1,
    )
    normals[:, :, 0, 0] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    directions = torch.nn.functional.normalize(
        torch.randn(2, 6, 3, generator=gen, dtype=torch.float64), dim=-1
    )
    directions[:, 0] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)  # h = n at (0, 0)
    intensities = torch.rand(2, 6, generator=gen, dtype=torch.float64)
    shininess = torch.tensor([[2.0, 20.0, 90.0, 200.0, 500.0, 800.0]] * 2, dtype=torch.float64)
    grad_out = torch.rand(2, 1, 9, 11, generator=gen, dtype=torch.float64)
    results = []
    for fn in (blinn_phong, _blinn_phong_reference):
        inputs = [
            t.clone().requires_grad_(True) for t in (normals, directions, intensities, shininess)
        ]
        out = fn(*inputs)
        out.backward(grad_out)
        results.append([out.detach()] + [t.grad for t in inputs])
    for fused, reference in zip(*results):
        torch.testing.assert_close(fused, reference, rtol=1e-9, atol=1e-30)
    assert float(results[0][0][:, :, 0, 0].min()) > 0  # the camera-facing texel's highlight


def test_blinn_phong_float32_sharp_lobes_are_the_formula():
    """float32 with rho in the hundreds (the coarse fit's case): the lobes dropped under e^-80
    change no value beyond float32 rounding."""
    gen = torch.Generator().manual_seed(4)
    normals = torch.nn.functional.normalize(
        torch.randn(1, 3, 32, 32, generator=gen) + torch.tensor([0.0, 0.0, -2.0]).view(1, 3, 1, 1),
        dim=1,
    )
    directions = icosahedron_directions()[None]
    intensities = torch.rand(1, 20, generator=gen)
    shininess = torch.full((1, 20), 400.0)
    torch.testing.assert_close(
        blinn_phong(normals, directions, intensities, shininess),
        _blinn_phong_reference(normals, directions, intensities, shininess),
        rtol=1e-6,
        atol=1e-30,
    )


def test_one_light_colour_keeps_the_dc_and_shades_in_one_chromaticity():
    from mkdata.shading.sh import one_light_colour

    torch.manual_seed(0)
    free = torch.randn(2, 3, 9) * 0.3
    free[..., 0] = torch.tensor([1.2, 1.0, 0.8])
    one = one_light_colour(free)
    assert one.shape == free.shape and torch.equal(one[..., 0], free[..., 0])
    torch.testing.assert_close(one_light_colour(one), one)  # idempotent
    # the channels' directional bands are one set scaled by the DC's share
    share = free[..., :1] / free[..., :1].mean(-2, keepdim=True)
    torch.testing.assert_close(one[..., 1:] / share, one[:, :1, 1:].expand(2, 3, 8) / share[:, :1])
    normals = torch.nn.functional.normalize(torch.randn(2, 3, 16, 16), dim=1)
    shading = sh_shading(normals, one)
    positive = (shading > 1e-3).all(1)
    ratio = shading[:, 0] / shading[:, 2]
    for b in range(2):
        values = ratio[b][positive[b]]
        assert float(values.std()) < 1e-4 * float(values.mean())
    # a free light's shading changes colour with the normal
    free_ratio = (sh_shading(normals, free)[:, 0] / sh_shading(normals, free)[:, 2])[positive]
    assert float(free_ratio.std()) > 0.05
    with pytest.raises(ValueError):
        one_light_colour(torch.zeros(3, 8))
