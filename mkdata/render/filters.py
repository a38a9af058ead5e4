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


#: largest side of an image blurred as two matrix products, K_h^T X K_w, instead of two depthwise
#: convolutions: below it the convolutions' fixed cost per call dominates (one 64 x 64 blur of 7
#: channels with its gradient: 0.3 ms as products, 0.8 ms as convolutions, on one CPU thread;
#: at 256 the convolutions are faster)
MATMUL_MAX_SIDE = 128

#: larger images are blurred as products too when the kernel spans at least this fraction of
#: their longer side, up to :data:`MATMUL_WIDE_MAX_SIDE`: a product costs the same for every
#: kernel, a convolution grows with its taps (one 3-channel blur at 256 with sigma 18, the prior
#: extractor's skin field: 9.6 ms as convolutions, 1.4 ms as products; at 512 with sigma 37:
#: 76 and 11 ms; with 11 taps the convolutions stay faster: 0.9 and 1.4 ms at 256; one thread,
#: ``python benchmarks/bench_kernels.py --only blur``)
MATMUL_WIDE_KERNEL = 1 / 12

#: the largest side blurred as products with a wide kernel (each cached matrix is side^2 floats)
MATMUL_WIDE_MAX_SIDE = 1024


def _blur_matrix(
    n: int, sigma: float, radius: int, padding: str, device: str, dtype: torch.dtype
) -> torch.Tensor:
    """(n, n) M such that ``x @ M`` blurs the last axis of x (length n) with the Gaussian of
    :func:`gaussian_kernel1d`, the padding folded in: M[j, i] is the sum of the kernel taps t
    whose source pixel i + t - r pads to j ("reflect", "replicate"; "zeros" drops it)."""
    k = gaussian_kernel1d(sigma, radius, dtype=torch.float64)
    i = torch.arange(n)[:, None]
    t = torch.arange(2 * radius + 1)[None, :]
    j = i + t - radius
    weights = k[None, :].expand(n, -1)
    if padding == "reflect":
        j = torch.where(j < 0, -j, j)
        j = torch.where(j >= n, 2 * (n - 1) - j, j)
    elif padding == "replicate":
        j = j.clamp(0, n - 1)
    else:  # zeros
        inside = (j >= 0) & (j < n)
        j, weights = torch.where(inside, j, 0), torch.where(inside, weights, 0.0)
    matrix = torch.zeros(n, n, dtype=torch.float64)
    matrix.index_put_(
        (j.reshape(-1), i.expand(-1, t.shape[1]).reshape(-1)), weights.reshape(-1), accumulate=True
    )
    return matrix.to(device=device, dtype=dtype)


#: the small matrices (sides up to MATMUL_MAX_SIDE: the refinement's pyramid, the SSIM windows)
_small_blur_matrix = functools.lru_cache(maxsize=128)(_blur_matrix)
#: the wide kernels' matrices: a few, each up to MATMUL_WIDE_MAX_SIDE^2 floats (4 MiB at 1024)
_wide_blur_matrix = functools.lru_cache(maxsize=8)(_blur_matrix)


def gaussian_blur2d(
    image: torch.Tensor, sigma: float, kernel_size: int | None = None, padding: str = "reflect"
) -> torch.Tensor:
    """Separable Gaussian blur.

    Images whose sides are at most :data:`MATMUL_MAX_SIDE`, and those up to
    :data:`MATMUL_WIDE_MAX_SIDE` whose kernel spans :data:`MATMUL_WIDE_KERNEL` of their longer
    side, are blurred as two matrix products with the padding folded into the matrices (the same
    blur to float rounding); the others as two depthwise convolutions.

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
    if padding not in ("reflect", "zeros"):
        raise ValueError(f"padding must be 'reflect' or 'zeros', got {padding!r}")
    radius = None if kernel_size is None else kernel_size // 2
    k = gaussian_kernel1d(sigma, radius, device=image.device, dtype=image.dtype)
    r = len(k) // 2
    c = image.shape[1]
    height, width = image.shape[-2:]
    side = max(height, width)
    if side <= MATMUL_MAX_SIDE or (
        side <= MATMUL_WIDE_MAX_SIDE and 2 * r + 1 >= MATMUL_WIDE_KERNEL * side
    ):
        mode = padding if padding == "zeros" or min(height, width) > r else "replicate"
        device = str(image.device)
        matrix = _small_blur_matrix if side <= MATMUL_MAX_SIDE else _wide_blur_matrix
        rows = matrix(height, float(sigma), r, mode, device, image.dtype)
        cols = matrix(width, float(sigma), r, mode, device, image.dtype)
        return torch.matmul(torch.matmul(rows.T, image), cols)
    if c > 1:
        # oneDNN's depthwise convolution is several times faster in channels-last layout
        image = image.contiguous(memory_format=torch.channels_last)
    if padding == "zeros":
        x = F.conv2d(image, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, r), groups=c)
        return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(r, 0), groups=c)
    mode = "reflect" if min(image.shape[-2:]) > r else "replicate"
    # one 2D pad: padding the rows after the horizontal pass only copies rows of its result
    x = F.pad(image, (r, r, r, r), mode=mode)
    x = F.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def normalised_blur(
    values: torch.Tensor, weight: torch.Tensor, sigma: float, floor: float = 1e-6
) -> torch.Tensor:
    """Normalised convolution: the Gaussian average of ``values`` over the pixels ``weight``
    holds, (K * (values w)) / max(K * w, floor), so that pixels outside the weight add nothing
    to those beside them.

    Args:
        values: (C, H, W); weight: (C, H, W) or (1, H, W).
        sigma: the Gaussian's standard deviation in pixels (reflect padding).
        floor: the smallest denominator (where the weight's blur is about zero).

    Returns:
        (C, H, W).
    """
    num = gaussian_blur2d((values * weight)[None], sigma)[0]
    den = gaussian_blur2d(weight[None], sigma)[0]
    return num / den.clamp(min=floor)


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
