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
from mkdata.metrics import ssim_map, ssim_statistics


def masked_l1(a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum(w |a - b|) / (C sum(w)) for (B, C, H, W) tensors and a (B, 1, H, W) or (H, W) weight."""
    w = weight if weight.ndim == 4 else weight[None, None]
    return ((a - b).abs() * w).sum() / (w.sum() * a.shape[1]).clamp(min=1e-8)


def total_variation(x: torch.Tensor, weight: torch.Tensor | None = None, *, per_channel: bool = False) -> torch.Tensor:
    """Anisotropic L1 total variation of (B, C, H, W) maps, averaged (optionally masked).

    With ``per_channel`` the result is (C,), the TV of each channel; else their mean.
    """
    dx = (x[..., :, 1:] - x[..., :, :-1]).abs()
    dy = (x[..., 1:, :] - x[..., :-1, :]).abs()
    if weight is None:
        tv = dx.mean((0, 2, 3)) + dy.mean((0, 2, 3))
    else:
        w = weight if weight.ndim == 4 else weight[None, None]
        wx = w[..., :, 1:] * w[..., :, :-1]
        wy = w[..., 1:, :] * w[..., :-1, :]
        tv = (dx * wx).sum((0, 2, 3)) / wx.sum().clamp(min=1e-8) + (dy * wy).sum((0, 2, 3)) / wy.sum().clamp(min=1e-8)
    return tv if per_channel else tv.mean()


def _gradients(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]


@dataclass(frozen=True)
class StructuralTarget:
    """What :func:`structural_loss` needs of a fixed target image, computed once
    (:func:`structural_target`): an optimisation compares many reconstructions with one target.

    Attributes:
        image: (B, C, H, W) the target.
        gradients: its horizontal and vertical differences.
        weights: the horizontal and vertical pair weights w(x) w(x + 1).
        scales: per SSIM downsampling factor, (factor, pooled target, its SSIM statistics, pooled
            weight); factors that leave fewer than 8 pixels are skipped.
        n_scales: the number of factors asked for (each scale's term is divided by it).
    """

    image: torch.Tensor
    gradients: tuple
    weights: tuple
    scales: tuple
    n_scales: int


def structural_target(b: torch.Tensor, weight: torch.Tensor, ssim_scales: tuple[int, ...] = (2, 4)) -> StructuralTarget:
    """Prepare (B, C, H, W) target ``b`` and its (B, 1, H, W) or (H, W) ``weight`` for
    :func:`structural_loss`."""
    w = weight if weight.ndim == 4 else weight[None, None]
    scales = []
    for factor in ssim_scales:
        if min(b.shape[-2:]) // factor < 8:
            continue
        sb = F.avg_pool2d(b, factor)
        scales.append((factor, sb, ssim_statistics(sb), F.avg_pool2d(w, factor)))
    return StructuralTarget(image=b, gradients=_gradients(b), weights=(w[..., :, 1:] * w[..., :, :-1], w[..., 1:, :] * w[..., :-1, :]),
                            scales=tuple(scales), n_scales=len(ssim_scales))


def structural_loss(
    a: torch.Tensor, b: torch.Tensor | StructuralTarget, weight: torch.Tensor | None = None, ssim_scales: tuple[int, ...] = (2, 4)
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
    (ax, ay), (bx, by) = _gradients(a), b.gradients
    wx, wy = b.weights
    total = ((ax - bx).abs() * wx).sum() / wx.sum().clamp(min=1e-8) + ((ay - by).abs() * wy).sum() / wy.sum().clamp(min=1e-8)
    for factor, sb, stats, sw in b.scales:
        s = ssim_map(F.avg_pool2d(a, factor), sb, b_stats=stats)[:, None]
        total = total + ((1 - s) * sw).sum() / sw.sum().clamp(min=1e-8) / b.n_scales
    return total


_VGG_CONFIGS = {
    "vgg16": [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"],
    "vgg19": [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M"],
}
#: Layers (indices in ``features``) whose activations are compared: relu1_2, relu2_2, relu3_3/4, relu4_3/4.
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
        own = {k[len("features."):]: v for k, v in state_dict.items() if k.startswith("features.")}
        wanted = self.features.state_dict()
        missing = [k for k in wanted if k not in own]
        if missing:
            raise ConfigError(f"VGG weights lack {missing[:3]}... (not a torchvision {arch} state dict?)")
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
            raise ConfigError(f"expected a torchvision VGG16 or VGG19 state dict, found {n_convs} conv layers", path)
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
        own = {k[len("features."):]: v for k, v in vgg_state.items() if k.startswith("features.")}
        try:
            self.features.load_state_dict({k: own[k] for k in self.features.state_dict()})
        except KeyError as exc:
            raise ConfigError(f"VGG16 weights lack {exc}") from exc
        lins = []
        for i, c in enumerate(_LPIPS_CHANNELS):
            key = next((k for k in (f"lin{i}.model.1.weight", f"lin{i}.weight") if k in lin_state), None)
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
