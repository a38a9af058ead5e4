"""normalize: the value and gradient of torch's F.normalize, along any axis, zero vectors
included."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from mkdata.geometry.vectors import normalize


def test_normalize_matches_torch_along_every_axis():
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(2, 3, 5, 4, generator=g, dtype=torch.float64)
    x0[0, :, 1, 2] = 0.0  # a zero normal: divided by eps, not by 0
    x0[1, :, 0, 0] = 1e-9  # shorter than eps
    upstream = torch.randn(2, 3, 5, 4, generator=g, dtype=torch.float64)
    for dim in (0, 1, 2, -1):
        x = x0.clone().requires_grad_(True)
        y = x0.clone().requires_grad_(True)
        ours, theirs = normalize(x, dim=dim, eps=1e-6), F.normalize(y, dim=dim, eps=1e-6)
        assert torch.allclose(ours, theirs, rtol=1e-12, atol=1e-15)
        (g_ours,), (g_theirs,) = (
            torch.autograd.grad(ours, x, upstream),
            torch.autograd.grad(theirs, y, upstream),
        )
        assert torch.isfinite(g_ours).all()
        assert torch.allclose(g_ours, g_theirs, rtol=1e-9, atol=1e-12)
    unit = normalize(torch.randn(3, 6, 6, generator=g), dim=0)
    assert torch.allclose(unit.norm(dim=0), torch.ones(6, 6), atol=1e-6)
