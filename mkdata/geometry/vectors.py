"""Unit vectors, as a pure tensor function."""

from __future__ import annotations

import torch


def normalize(x: torch.Tensor, dim: int = -1, eps: float = 1e-12) -> torch.Tensor:
    """``x / max(||x||_2, eps)`` along ``dim``: the value and gradient of
    ``torch.nn.functional.normalize``.

    Written as a sum of squares because torch's CPU vector norm is slow when ``dim`` is not the
    innermost one: on a (1, 3, 512, 512) normal map normalised along the channels it takes about
    a hundred times as long as the sum of squares (tens of milliseconds, more than the rest of a
    refinement iteration's elementwise work). Normal maps here are channel-first.

    Args:
        x: any shape; dim: the vector axis; eps: the smallest norm divided by (no division by 0).
    """
    squared = (x * x).sum(dim, keepdim=True)
    return x / squared.clamp(min=eps * eps).sqrt()
