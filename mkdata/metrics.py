"""Image metrics over a mask: RMSE, PSNR, SSIM (LPIPS lives in :mod:`mkdata.losses` and needs
weights).

All functions take (C, H, W) or (B, C, H, W) tensors and an optional (H, W) / (B, H, W) mask, and
return Python floats averaged over the masked pixels.
"""

from __future__ import annotations

import math

import torch

from mkdata.render.filters import gaussian_blur2d


def _batched(x: torch.Tensor) -> torch.Tensor:
    return x[None] if x.ndim == 3 else x


def _mask(mask: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    if mask is None:
        return torch.ones(
            like.shape[0], like.shape[2], like.shape[3], dtype=torch.bool, device=like.device
        )
    m = mask.bool()
    return m[None] if m.ndim == 2 else m


def rmse(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Root-mean-square error over masked pixels and all channels."""
    a, b = _batched(a), _batched(b)
    m = _mask(mask, a)
    diff = (a - b).permute(0, 2, 3, 1)[m]
    return float(diff.pow(2).mean().sqrt()) if diff.numel() else float("nan")


def psnr(
    a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, peak: float = 1.0
) -> float:
    """Peak signal-to-noise ratio in dB over masked pixels."""
    e = rmse(a, b, mask)
    return float("inf") if e == 0 else 20 * math.log10(peak / e)


def ssim_statistics(b: torch.Tensor, *, sigma: float = 1.5) -> tuple[torch.Tensor, torch.Tensor]:
    """The local mean and second moment of (B, C, H, W) ``b`` under the SSIM window: pass them
    to :func:`ssim_map` as ``b_stats`` when ``b`` is compared with many images (an optimisation
    target), so they are computed once."""
    # the blur returns channels-last maps; each statistic is made one dense block again, so the
    # elementwise SSIM arithmetic runs on contiguous tensors
    return (
        gaussian_blur2d(torch.cat([b, b * b], 1), sigma, kernel_size=11)
        .contiguous()
        .split(b.shape[1], dim=1)
    )


def ssim_map(
    a: torch.Tensor,
    b: torch.Tensor,
    *,
    sigma: float = 1.5,
    data_range: float = 1.0,
    b_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """Per-pixel SSIM (Wang et al. 2004, Gaussian window sigma 1.5), averaged over channels.

    Args:
        a, b: (B, C, H, W).
        b_stats: ``ssim_statistics(b, sigma=sigma)``, when already computed.

    Returns:
        (B, H, W) SSIM map.
    """
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    c = a.shape[1]
    mu_b, e_bb = ssim_statistics(b, sigma=sigma) if b_stats is None else b_stats
    mu_a, e_aa, e_ab = (
        gaussian_blur2d(torch.cat([a, a * a, a * b], 1), sigma, kernel_size=11)
        .contiguous()
        .split(c, dim=1)
    )
    var_a = e_aa - mu_a**2
    var_b = e_bb - mu_b**2
    cov = e_ab - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / (
        (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    )
    return s.mean(1)


def ssim(
    a: torch.Tensor,
    b: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    b_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> float:
    """Mean SSIM over masked pixels (``b_stats``: :func:`ssim_statistics` of ``b``, when ``b``
    is compared with several images)."""
    a, b = _batched(a), _batched(b)
    s = ssim_map(a, b, b_stats=b_stats)
    m = _mask(mask, a)
    return float(s[m].mean()) if bool(m.any()) else float("nan")


def rmse_after_gain(estimate: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor) -> float:
    """RMSE of (C, H, W) ``estimate`` after one least-squares gain per channel (the albedo /
    light-colour ambiguity of intrinsic decomposition), over (H, W) ``mask``."""
    m = mask.bool()
    gain = (estimate * truth)[:, m].sum(1) / (estimate * estimate)[:, m].sum(1).clamp(min=1e-12)
    return rmse(estimate * gain[:, None, None], truth, m)
