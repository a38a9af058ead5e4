"""Small image filters as pure tensor functions."""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F


@functools.lru_cache(maxsize=64)
def _kernel_cached(sigma: float, radius: int, device: str, dtype: torch.dtype) -> torch.Tensor:
    x = torch.arange(-radius, radius + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).to(device=device, dtype=dtype)


def gaussian_kernel1d(
    sigma: float, radius: int | None = None, *, device=None, dtype=torch.float32
) -> torch.Tensor:
    """Normalised 1D Gaussian of standard deviation ``sigma`` (pixels), length 2 * radius + 1.

    Kernels are cached (they are immutable: never modify the returned tensor in place).
    """
    if sigma <= 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    radius = int(max(1, round(3 * sigma))) if radius is None else radius
    return _kernel_cached(float(sigma), int(radius), str(torch.device(device or "cpu")), dtype)


def gaussian_blur2d(
    image: torch.Tensor, sigma: float, kernel_size: int | None = None, padding: str = "reflect"
) -> torch.Tensor:
    """Separable Gaussian blur.

    Args:
        image: (B, C, H, W) tensor.
        sigma: standard deviation in pixels.
        kernel_size: odd size; 2 * round(3 sigma) + 1 when None.
        padding: "reflect" (replicate on images smaller than the kernel's radius) or "zeros".
            The two differ only within the kernel's radius of the border; "zeros" is padded by
            the convolution itself and is about twice as fast with gradients (reflect padding's
            backward pass is a separate, slow kernel).

    Returns:
        (B, C, H, W) blurred tensor, same dtype and device.
    """
    if image.ndim != 4:
        raise ValueError(f"expected (B, C, H, W), got {tuple(image.shape)}")
    radius = None if kernel_size is None else kernel_size // 2
    k = gaussian_kernel1d(sigma, radius, device=image.device, dtype=image.dtype)
    r = len(k) // 2
    c = image.shape[1]
    if c > 1:
        # oneDNN's depthwise convolution is several times faster in channels-last layout
        image = image.contiguous(memory_format=torch.channels_last)
    if padding == "zeros":
        x = F.conv2d(image, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, r), groups=c)
        return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(r, 0), groups=c)
    if padding != "reflect":
        raise ValueError(f"padding must be 'reflect' or 'zeros', got {padding!r}")
    mode = "reflect" if min(image.shape[-2:]) > r else "replicate"
    # one 2D pad: padding the rows after the horizontal pass only copies rows of its result
    x = F.pad(image, (r, r, r, r), mode=mode)
    x = F.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def _square_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Max of (1, 1, H, W) ``x`` over the (2r+1)^2 square around each pixel (zero outside), as a
    row pass then a column pass: the same values as one square max-pool, in 2 (2r + 1) instead of
    (2r + 1)^2 comparisons per pixel."""
    x = F.max_pool2d(x, (1, 2 * radius + 1), stride=1, padding=(0, radius))
    return F.max_pool2d(x, (2 * radius + 1, 1), stride=1, padding=(radius, 0))


def erode(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Binary erosion of an (H, W) bool mask with a (2r+1)^2 square."""
    if radius <= 0:
        return mask
    return _square_max((~mask).float()[None, None], radius)[0, 0] < 0.5


def dilate(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Binary dilation of an (H, W) bool mask with a (2r+1)^2 square."""
    if radius <= 0:
        return mask
    return _square_max(mask.float()[None, None], radius)[0, 0] > 0.5


def smoothstep(edge0: float, edge1: float, x: torch.Tensor) -> torch.Tensor:
    """Hermite step: 0 below ``edge0``, 1 above ``edge1``."""
    t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)
