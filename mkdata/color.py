"""sRGB <-> linear RGB transfer functions (IEC 61966-2-1), for numpy arrays and torch tensors.

Inside mkdata all colour is linear Rec.709/sRGB primaries; sRGB encoding is applied only when
reading 8/16-bit images and when writing PNG previews.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

ArrayLike = TypeVar("ArrayLike", np.ndarray, torch.Tensor)

#: Name of the colour space stored in EXR headers, catalogs and JSON files.
LINEAR_COLORSPACE = "lin_srgb"
#: Name of the colour space of PNG previews.
DISPLAY_COLORSPACE = "srgb"


def srgb_to_linear(x: ArrayLike) -> ArrayLike:
    """Decode sRGB values in [0, 1] to linear RGB in [0, 1]. Works elementwise on any shape."""
    if isinstance(x, torch.Tensor):
        return torch.where(x <= 0.04045, x / 12.92, ((x.clamp(min=0) + 0.055) / 1.055) ** 2.4)
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((np.maximum(x, 0) + 0.055) / 1.055) ** 2.4).astype(
        np.float32
    )


def linear_to_srgb(x: ArrayLike) -> ArrayLike:
    """Encode linear RGB to sRGB; values are clipped to [0, 1] first. Works elementwise."""
    if isinstance(x, torch.Tensor):
        x = x.clamp(0.0, 1.0)
        return torch.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055)
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


def to_uint8_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear float image -> sRGB uint8 (rounded), for previews."""
    return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)
