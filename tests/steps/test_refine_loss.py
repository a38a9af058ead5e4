"""The refinement's per-stage shortcuts (T_f prepared once for the structural loss, the map priors
fused into one zero-padded blurred L1 with a hand-written gradient away from the border) change
neither its loss nor its gradients."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from mkdata.config import load_pipeline
from mkdata.losses import masked_l1, structural_loss
from mkdata.render.filters import gaussian_blur2d
from mkdata.shading.sh import sh_shading
from mkdata.steps.refine import _margin, _targets, refine_loss


def _scene(n: int, face: torch.Tensor, settings=None):
    g = torch.Generator().manual_seed(5)
    target = torch.rand(3, n, n, generator=g) * 0.8
    normal = F.normalize(
        torch.randn(3, n, n, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 1.0])[:, None, None],
        dim=0,
    )
    coarse = SimpleNamespace(
        albedo=torch.rand(3, n, n, generator=g),
        normal=normal,
        specular=torch.rand(3, n, n, generator=g) * 0.1,
        sh=torch.randn(3, 9, generator=g) * 0.2,
    )
    return _targets(target, face, coarse, n, settings=settings)


def _reference_terms(albedo, normal, specular, sh, t, settings):
    """The prior and structural terms written out plainly: reflect-padded blur, T_f unprepared."""
    recon = albedo * sh_shading(normal, sh) + specular
    blurred = gaussian_blur2d(
        torch.cat([albedo, normal, specular], 1),
        settings.blur_sigma,
        kernel_size=settings.blur_kernel,
    )
    b_albedo, b_normal, b_specular = blurred.split([3, 3, 1], dim=1)
    prior = (
        settings.w_albedo * masked_l1(b_albedo, t.albedo, t.weight)
        + settings.w_normal * masked_l1(b_normal, t.normal, t.weight)
        + settings.w_specular * masked_l1(b_specular, t.specular, t.weight)
        + settings.w_sh * (sh - t.sh).pow(2).mean()
    )
    return {"prior": prior, "perceptual": structural_loss(recon, t.target, t.weight)}


@pytest.mark.parametrize("start", [6, 2])
def test_prepared_stage_targets_leave_loss_and_gradients_unchanged(start):
    # 6 texels from the border the prior blur (radius 5) may pad with zeros; 2 texels from it,
    # it must not
    settings = load_pipeline("eg2023").refine
    n = 48
    face = torch.zeros(n, n, dtype=torch.bool)
    face[start + 1 : 41, start:40] = True
    t = _scene(n, face, settings)
    assert t.margin == start and t.structural is not None and t.prior_weight is not None
    maps = torch.cat([t.target * 0.9, t.normal, t.specular + 0.01], 1).requires_grad_(True)
    sh = t.sh.clone().requires_grad_(True)
    _, terms = refine_loss(maps, sh, t, settings, settings.blur_sigma)
    separate = [p.detach().clone().requires_grad_(True) for p in (*maps.split([3, 3, 1], 1), sh)]
    reference = _reference_terms(*separate, t, settings)
    for name in ("prior", "perceptual"):
        assert float(terms[name].detach()) == pytest.approx(
            float(reference[name].detach()), rel=1e-6
        )
        grads = torch.autograd.grad(terms[name], (maps, sh), retain_graph=True)
        expected = torch.autograd.grad(reference[name], separate, retain_graph=True)
        assert torch.allclose(grads[0], torch.cat(expected[:3], 1), atol=1e-8, rtol=1e-5)
        assert torch.allclose(grads[1], expected[3], atol=1e-8, rtol=1e-5)


def test_margin_is_the_face_distance_to_the_border():
    face = torch.zeros(20, 20, dtype=torch.bool)
    assert _margin(face) == 0
    face[3:15, 5:18] = True
    assert _margin(face) == 2  # 17 -> 19 - 17
    face[0, 10] = True
    assert _margin(face) == 0
