"""Making an extractor's output satisfy D = A (.) B + (1 - A) (.) M exactly."""

from __future__ import annotations

import torch

from mkdata.render.filters import smoothstep


def exact_blend(
    albedo: torch.Tensor,
    alpha: torch.Tensor,
    makeup: torch.Tensor,
    bare_guess: torch.Tensor,
    face: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Adjust B and M so that the blend reproduces ``albedo`` exactly on the face.

    Where the makeup is thin (A large) B takes what A and M do not explain (the skin texture);
    where it is dense, dividing by a small A would amplify noise, so B follows ``bare_guess`` and M
    takes up the rest.

    Args:
        albedo: (3, N, N) D. alpha: (1, N, N) A. makeup: (3, N, N) M estimate.
        bare_guess: (3, N, N) smooth B estimate. face: (N, N) face texels (bool or 0/1).

    Returns:
        (bare, makeup), with M = 0 where A = 1.
    """
    face = face.to(albedo.dtype)
    solved = (albedo - (1 - alpha) * makeup) / alpha.clamp(min=0.05)
    trust = smoothstep(0.35, 0.75, alpha)
    bare = (trust * solved + (1 - trust) * bare_guess).clamp(0, 1) * face
    covered = (1 - alpha).clamp(min=1e-6)
    makeup = torch.where(
        alpha < 1, ((albedo - alpha * bare) / covered).clamp(0, 1), torch.zeros_like(makeup)
    )
    bare = (
        torch.where(alpha > 1e-3, (albedo - (1 - alpha) * makeup) / alpha.clamp(min=1e-3), bare)
        * face
    )
    return bare, makeup
