"""Losses of the refinement and extraction steps, as pure tensor functions.

- :func:`masked_l1`, :func:`total_variation`: the L1 and TV terms.
- :func:`structural_loss`: the weight-free perceptual substitute (multi-scale SSIM + gradients).
- :class:`VGGPerceptual`: the paper's VGG perceptual loss, from a torchvision-format VGG16/VGG19
  state dict the user supplies (nothing is downloaded; torchvision is not needed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from mkdata.errors import ConfigError
from mkdata.metrics import ssim_statistics
from mkdata.render.filters import gaussian_blur2d


def masked_l1(a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum(w |a - b|) / (C sum(w)) for (B, C, H, W) tensors and a (B, 1, H, W) or (H, W) weight."""
    w = weight if weight.ndim == 4 else weight[None, None]
    return ((a - b).abs() * w).sum() / (w.sum() * a.shape[1]).clamp(min=1e-8)


class _DifferenceL1(torch.autograd.Function):
    """Per-channel sum_x w_x |x(p + e) - x(p) - t(p)| along the last two axes, with a hand-written
    backward pass: autograd's version of the same expression makes about twice as many passes
    over the maps, which is what a refinement iteration at 512x512 spends its time on."""

    @staticmethod
    def forward(ctx, x, wx, wy, tx, ty):
        dx = x[..., :, 1:] - x[..., :, :-1]
        dy = x[..., 1:, :] - x[..., :-1, :]
        if tx is not None:
            dx -= tx
            dy -= ty
        sx = torch.sign(dx).mul_(wx)
        sy = torch.sign(dy).mul_(wy)
        ctx.save_for_backward(sx, sy)
        ctx.shape = x.shape
        return dx.mul_(sx).sum((0, 2, 3)) + dy.mul_(sy).sum((0, 2, 3))

    @staticmethod
    def backward(ctx, grad):
        sx, sy = ctx.saved_tensors
        g = grad.view(1, -1, 1, 1)
        gx, gy = sx * g, sy * g
        out = sx.new_zeros(ctx.shape)
        out[..., :, 1:] += gx
        out[..., :, :-1] -= gx
        out[..., 1:, :] += gy
        out[..., :-1, :] -= gy
        return out, None, None, None, None


def difference_l1(
    x: torch.Tensor, wx: torch.Tensor, wy: torch.Tensor, targets: tuple | None = None
) -> torch.Tensor:
    """(C,) weighted L1 of the horizontal and vertical neighbour differences of (B, C, H, W) ``x``
    (minus ``targets`` = (t_x, t_y), the differences of a target image, when given):

        sum_p wx(p) |x(p + e_x) - x(p) - t_x(p)| + sum_p wy(p) |x(p + e_y) - x(p) - t_y(p)|

    ``wx`` (B, 1, H, W - 1) and ``wy`` (B, 1, H - 1, W) are the pair weights, normalisation
    included. Same value and gradient as the plain expression (the gradient of |0| is 0).
    """
    tx, ty = (None, None) if targets is None else targets
    return _DifferenceL1.apply(x, wx, wy, tx, ty)


def total_variation(
    x: torch.Tensor, weight: torch.Tensor | None = None, *, per_channel: bool = False
) -> torch.Tensor:
    """Anisotropic L1 total variation of (B, C, H, W) maps, averaged (optionally masked).

    With ``per_channel`` the result is (C,), the TV of each channel; else their mean.
    """
    if weight is None:
        dx = (x[..., :, 1:] - x[..., :, :-1]).abs()
        dy = (x[..., 1:, :] - x[..., :-1, :]).abs()
        tv = dx.mean((0, 2, 3)) + dy.mean((0, 2, 3))
    else:
        wx, wy = pair_weights(weight)
        tv = difference_l1(x, wx, wy)
    return tv if per_channel else tv.mean()


def pair_weights(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The normalised horizontal and vertical pair weights w(p) w(p + e) / sum of a (B, 1, H, W)
    or (H, W) texel weight, as :func:`difference_l1` takes them."""
    w = weight if weight.ndim == 4 else weight[None, None]
    wx = w[..., :, 1:] * w[..., :, :-1]
    wy = w[..., 1:, :] * w[..., :-1, :]
    return wx / wx.sum().clamp(min=1e-8), wy / wy.sum().clamp(min=1e-8)


class _BlurredL1(torch.autograd.Function):
    """sum over channels and texels of w |K * x - t| for a zero-padded separable Gaussian K, with
    a hand-written backward pass: zero-padded correlation with a symmetric kernel is self-adjoint,
    so the gradient is K * (w sign(K * x - t)), one more blur instead of autograd's convolution
    backward and its intermediate maps."""

    @staticmethod
    def forward(ctx, x, target, weight, sigma, kernel_size):
        residual = gaussian_blur2d(x, sigma, kernel_size=kernel_size, padding="zeros") - target
        signs = torch.sign(residual).mul_(weight)
        ctx.save_for_backward(signs)
        ctx.blur = (sigma, kernel_size)
        ctx.contiguous = x.is_contiguous()
        return residual.mul_(signs).sum()

    @staticmethod
    def backward(ctx, grad):
        (signs,) = ctx.saved_tensors
        sigma, kernel_size = ctx.blur
        out = gaussian_blur2d(signs, sigma, kernel_size=kernel_size, padding="zeros").mul_(grad)
        return (out.contiguous() if ctx.contiguous else out), None, None, None, None


def blurred_l1(
    x: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, sigma: float, kernel_size: int
) -> torch.Tensor:
    """sum_{c, p} weight_c(p) |(K * x)_c(p) - target_c(p)|, K the zero-padded Gaussian of
    :func:`~mkdata.render.filters.gaussian_blur2d` (``sigma`` in texels, odd ``kernel_size``).

    Args:
        x, target: (B, C, H, W); weight: broadcastable to them (per-channel weights and the
            normalisation included). Passing ``target`` and ``weight`` in channels-last layout
            saves a conversion per call for C > 1 (the blur runs in that layout).
    """
    return _BlurredL1.apply(x, target, weight, float(sigma), int(kernel_size))


def _gradients(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]


class _WeightedSSIM(torch.autograd.Function):
    """sum_{c, p} w(p) SSIM_c(p) from the local statistics of ``a`` (mu_a, E[a^2], E[ab]) and of
    the fixed ``b`` (mu_b, E[b^2]), with the gradient with respect to a's statistics written out:

        SSIM = A1 B1 / (A2 B2),  A1 = 2 mu_a mu_b + c1,  B1 = 2 (E[ab] - mu_a mu_b) + c2,
        A2 = mu_a^2 + mu_b^2 + c1,  B2 = E[a^2] - mu_a^2 + E[b^2] - mu_b^2 + c2,
        dS/dmu_a = 2 mu_b (B1 - A1) / (A2 B2) - 2 mu_a S (1 / A2 - 1 / B2),
        dS/dE[ab] = 2 A1 / (A2 B2),  dS/dE[a^2] = -S / B2.

    Autograd takes the statistics' gradient on through the window blur; this replaces its
    graph of some thirty elementwise maps."""

    @staticmethod
    def forward(ctx, mu_a, e_aa, e_ab, mu_b, e_bb, weight, c1, c2):
        mu_ab = mu_a * mu_b
        a1 = 2 * mu_ab + c1
        b1 = 2 * (e_ab - mu_ab) + c2
        a2 = mu_a * mu_a + mu_b * mu_b + c1
        b2 = e_aa - mu_a * mu_a + (e_bb - mu_b * mu_b) + c2
        inverse = (a2 * b2).reciprocal_()
        ssim = a1 * b1 * inverse
        ctx.save_for_backward(mu_a, mu_b, a1, b1, a2, b2, inverse, ssim, weight)
        return (ssim * weight).sum()

    @staticmethod
    def backward(ctx, grad):
        mu_a, mu_b, a1, b1, a2, b2, inverse, ssim, weight = ctx.saved_tensors
        g = weight * grad
        d_mu = (
            2 * mu_b * (b1 - a1) * inverse - 2 * mu_a * ssim * (a2.reciprocal() - b2.reciprocal())
        ) * g
        d_ab = 2 * a1 * inverse * g
        d_aa = -ssim / b2 * g
        return d_mu, d_aa, d_ab, None, None, None, None, None


def _weighted_ssim(
    a: torch.Tensor, b: torch.Tensor, b_stats: tuple, weight: torch.Tensor, sigma: float = 1.5
) -> torch.Tensor:
    """sum_{c, p} weight(p) SSIM_c(p) of (B, C, H, W) ``a`` against ``b`` (the Gaussian window and
    constants of :func:`mkdata.metrics.ssim_map`, data range 1)."""
    c = a.shape[1]
    mu_a, e_aa, e_ab = (
        gaussian_blur2d(torch.cat([a, a * a, a * b], 1), sigma, kernel_size=11)
        .contiguous()
        .split(c, dim=1)
    )
    return _WeightedSSIM.apply(mu_a, e_aa, e_ab, *b_stats, weight, 0.01**2, 0.03**2)


@dataclass(frozen=True)
class StructuralTarget:
    """What :func:`structural_loss` needs of a fixed target image, computed once
    (:func:`structural_target`): an optimisation compares many reconstructions with one target.

    Attributes:
        image: (B, C, H, W) the target.
        gradients: its horizontal and vertical differences.
        weights: the normalised horizontal and vertical pair weights (:func:`pair_weights`).
        scales: per SSIM downsampling factor, (factor, pooled target, its SSIM statistics, pooled
            weight); factors that leave fewer than 8 pixels are skipped.
        n_scales: the number of factors asked for (each scale's term is divided by it).
    """

    image: torch.Tensor
    gradients: tuple
    weights: tuple
    scales: tuple
    n_scales: int


def _average_pool(x: torch.Tensor, factor: int) -> torch.Tensor:
    """``F.avg_pool2d(x, factor)``; as block sums of a reshaped view when the size divides (its
    backward pass is a broadcast, several times cheaper than avg_pool2d's on the CPU)."""
    b, c, h, w = x.shape
    if h % factor or w % factor or not x.is_contiguous():
        return F.avg_pool2d(x, factor)
    rows = x.view(b, c, h // factor, factor, w).sum(3)
    return rows.view(b, c, h // factor, w // factor, factor).sum(-1).mul_(1.0 / (factor * factor))


def structural_target(
    b: torch.Tensor, weight: torch.Tensor, ssim_scales: tuple[int, ...] = (2, 4)
) -> StructuralTarget:
    """Prepare (B, C, H, W) target ``b`` and its (B, 1, H, W) or (H, W) ``weight`` for
    :func:`structural_loss`."""
    w = weight if weight.ndim == 4 else weight[None, None]
    scales = []
    for factor in ssim_scales:
        if min(b.shape[-2:]) // factor < 8:
            continue
        sb = F.avg_pool2d(b, factor)
        scales.append((factor, sb, ssim_statistics(sb), F.avg_pool2d(w, factor)))
    return StructuralTarget(
        image=b,
        gradients=_gradients(b),
        weights=pair_weights(w),
        scales=tuple(scales),
        n_scales=len(ssim_scales),
    )


def structural_loss(
    a: torch.Tensor,
    b: torch.Tensor | StructuralTarget,
    weight: torch.Tensor | None = None,
    ssim_scales: tuple[int, ...] = (2, 4),
) -> torch.Tensor:
    """Weight-free perceptual loss: L1 of image gradients at full resolution plus (1 - SSIM) at
    the downsampling factors ``ssim_scales`` (multi-scale structure at a quarter of the cost of
    full-resolution SSIM).

    Args:
        a, b: (B, C, H, W) images (the reconstruction and the target), or ``b`` prepared by
            :func:`structural_target` (then ``weight`` and ``ssim_scales`` are the prepared ones).
        weight: (B, 1, H, W) or (H, W) mask of the pixels that count.
    """
    if not isinstance(b, StructuralTarget):
        if weight is None:
            raise ValueError("structural_loss needs a weight unless b is a StructuralTarget")
        b = structural_target(b, weight, ssim_scales)
    total = difference_l1(a, *b.weights, b.gradients).sum()
    pooled, done = a, 1
    for factor, sb, stats, sw in b.scales:
        # a 4x4 average is the 2x2 average of the 2x2 averages: pool from the previous scale
        pooled, done = (
            (_average_pool(pooled, factor // done), factor)
            if factor % done == 0
            else (_average_pool(a, factor), 1)
        )
        # mean over pixels of w (1 - SSIM averaged over channels) = 1 - sum w SSIM / (C sum w)
        norm = sw.sum().clamp(min=1e-8)
        total = (
            total
            + (sw.sum() / norm - _weighted_ssim(pooled, sb, stats, sw / (norm * a.shape[1])))
            / b.n_scales
        )
    return total


_VGG_CONFIGS = {
    "vgg16": [
        64,
        64,
        "M",
        128,
        128,
        "M",
        256,
        256,
        256,
        "M",
        512,
        512,
        512,
        "M",
        512,
        512,
        512,
        "M",
    ],
    "vgg19": [
        64,
        64,
        "M",
        128,
        128,
        "M",
        256,
        256,
        256,
        256,
        "M",
        512,
        512,
        512,
        512,
        "M",
        512,
        512,
        512,
        512,
        "M",
    ],
}
#: Layers (indices in ``features``) whose activations are compared: relu1_2, relu2_2, relu3_3/4,
# relu4_3/4.
_VGG_TAPS = {"vgg16": (3, 8, 15, 22), "vgg19": (3, 8, 17, 26)}


def _vgg_features(config: list) -> nn.Sequential:
    layers: list[nn.Module] = []
    channels = 3
    for item in config:
        if item == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(channels, int(item), 3, padding=1), nn.ReLU(inplace=False)]
            channels = int(item)
    return nn.Sequential(*layers)


class VGGPerceptual(nn.Module):
    """VGG perceptual loss (Johnson et al. 2016) from a torchvision VGG16/VGG19 state dict.

    Inputs are linear RGB in [0, 1]; they are sRGB-encoded and ImageNet-normalised first, as the
    networks were trained on display images.
    """

    def __init__(self, state_dict: dict, arch: str) -> None:
        super().__init__()
        self.arch = arch
        self.features = _vgg_features(_VGG_CONFIGS[arch])[: _VGG_TAPS[arch][-1] + 1]
        own = {k[len("features.") :]: v for k, v in state_dict.items() if k.startswith("features.")}
        wanted = self.features.state_dict()
        missing = [k for k in wanted if k not in own]
        if missing:
            raise ConfigError(
                f"VGG weights lack {missing[:3]}... (not a torchvision {arch} state dict?)"
            )
        self.features.load_state_dict({k: own[k] for k in wanted})
        self.features.requires_grad_(False).eval()
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    @classmethod
    def from_file(cls, path: str | Path) -> VGGPerceptual:
        path = Path(path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's input error
            raise ConfigError(f"cannot load VGG weights ({exc})", path) from exc
        if "state_dict" in state:
            state = state["state_dict"]
        n_convs = sum(1 for k in state if k.startswith("features.") and k.endswith(".weight"))
        arch = {13: "vgg16", 16: "vgg19"}.get(n_convs)
        if arch is None:
            raise ConfigError(
                f"expected a torchvision VGG16 or VGG19 state dict, found {n_convs} conv layers",
                path,
            )
        return cls(state, arch)

    def forward(self, a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        from mkdata.color import linear_to_srgb

        w = weight if weight.ndim == 4 else weight[None, None]
        x = (linear_to_srgb(a * w) - self.mean) / self.std
        y = (linear_to_srgb(b * w) - self.mean) / self.std
        total = a.new_zeros(())
        taps = set(_VGG_TAPS[self.arch])
        for index, layer in enumerate(self.features):
            x, y = layer(x), layer(y)
            if index in taps:
                total = total + F.l1_loss(x, y)
        return total / len(taps)


#: LPIPS taps of VGG16 (relu1_2, relu2_2, relu3_3, relu4_3, relu5_3) and their channel counts.
_LPIPS_TAPS = (3, 8, 15, 22, 29)
_LPIPS_CHANNELS = (64, 128, 256, 512, 512)


class LPIPS(nn.Module):
    """LPIPS distance (Zhang et al. 2018), VGG16 variant, from user-supplied weights.

    Needs two files nobody can download here: a torchvision VGG16 state dict and the LPIPS linear
    layers (``lin0.model.1.weight`` ... ``lin4.model.1.weight``, shapes (1, C, 1, 1), as in the
    authors' ``vgg.pth``). Inputs are linear RGB in [0, 1]; they are sRGB-encoded and scaled to
    [-1, 1] as LPIPS expects.
    """

    def __init__(self, vgg_state: dict, lin_state: dict) -> None:
        super().__init__()
        self.features = _vgg_features(_VGG_CONFIGS["vgg16"])[: _LPIPS_TAPS[-1] + 1]
        own = {k[len("features.") :]: v for k, v in vgg_state.items() if k.startswith("features.")}
        try:
            self.features.load_state_dict({k: own[k] for k in self.features.state_dict()})
        except KeyError as exc:
            raise ConfigError(f"VGG16 weights lack {exc}") from exc
        lins = []
        for i, c in enumerate(_LPIPS_CHANNELS):
            key = next(
                (k for k in (f"lin{i}.model.1.weight", f"lin{i}.weight") if k in lin_state), None
            )
            if key is None or tuple(lin_state[key].shape) != (1, c, 1, 1):
                raise ConfigError(f"LPIPS weights lack lin{i} of shape (1, {c}, 1, 1)")
            lins.append(lin_state[key].clamp(min=0))
        self.register_buffer("lin", torch.cat([w.flatten() for w in lins]))
        self.register_buffer("shift", torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1))
        self.requires_grad_(False).eval()

    @classmethod
    def from_files(cls, vgg_path: str | Path, lin_path: str | Path) -> LPIPS:
        load = lambda p: torch.load(p, map_location="cpu", weights_only=True)  # noqa: E731
        try:
            return cls(load(vgg_path), load(lin_path))
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(f"cannot load LPIPS weights ({exc})", lin_path) from exc

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) linear RGB -> (B,) distances."""
        from mkdata.color import linear_to_srgb

        x = (linear_to_srgb(a) * 2 - 1 - self.shift) / self.scale
        y = (linear_to_srgb(b) * 2 - 1 - self.shift) / self.scale
        total = a.new_zeros(a.shape[0])
        offset, tap = 0, 0
        for index, layer in enumerate(self.features):
            x, y = layer(x), layer(y)
            if index == _LPIPS_TAPS[tap]:
                c = _LPIPS_CHANNELS[tap]
                nx = x / (x.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
                ny = y / (y.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
                w = self.lin[offset : offset + c].view(1, c, 1, 1)
                total = total + ((nx - ny).pow(2) * w).sum(1).mean((1, 2))
                offset += c
                tap += 1
                if tap == len(_LPIPS_TAPS):
                    break
        return total
