"""A parametric makeup generator in our UV space, with exact ground truth.

Layers (each a colour and an opacity map built from the layout's semantic regions): foundation,
blush, eyeshadow, eyeliner, brow tint, lipstick, composited in that order over a bare albedo.
Compositing ``k`` layers of colour c_k and opacity a_k gives

    D = A (.) B + (1 - A) (.) M,   A = prod_k (1 - a_k),   M = (D - A (.) B) / (1 - A)

exactly (M is set to 0 where A = 1). Specs are sampled from documented ranges
(:func:`sample_spec`) or read from TOML (:func:`spec_from_toml`).
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from mkdata.color import srgb_to_linear
from mkdata.errors import ConfigError
from mkdata.render.filters import dilate, gaussian_blur2d
from mkdata.uv.layout import UVRaster


@dataclass(frozen=True)
class Lipstick:
    """colour: sRGB in [0, 1]; opacity in [0, 1]; softness: edge blur, fraction of the texture
    size."""

    colour: tuple = (0.70, 0.10, 0.18)
    opacity: float = 0.8
    softness: float = 0.004


@dataclass(frozen=True)
class Eyeshadow:
    """extent: how far up towards the brow (0-1); gradient: opacity fall-off towards the brow
    (0-1)."""

    colour: tuple = (0.45, 0.25, 0.40)
    opacity: float = 0.6
    extent: float = 0.7
    gradient: float = 0.6


@dataclass(frozen=True)
class Eyeliner:
    """width: band width along the upper lid, fraction of the texture size."""

    colour: tuple = (0.05, 0.04, 0.04)
    opacity: float = 0.85
    width: float = 0.006


@dataclass(frozen=True)
class Blush:
    """position: (du, dv) offset of the blob from the cheek centre, fraction of the texture;
    spread: Gaussian sigma, fraction of the texture."""

    colour: tuple = (0.85, 0.40, 0.42)
    opacity: float = 0.35
    position: tuple = (0.0, 0.03)
    spread: float = 0.06


@dataclass(frozen=True)
class BrowTint:
    colour: tuple = (0.20, 0.13, 0.10)
    opacity: float = 0.5


@dataclass(frozen=True)
class Foundation:
    """A light, even tint over the whole face (opacity at most 0.3)."""

    colour: tuple = (0.80, 0.62, 0.52)
    opacity: float = 0.1


@dataclass(frozen=True)
class MakeupSpec:
    """A full look; a layer set to None is absent."""

    foundation: Foundation | None = None
    blush: Blush | None = None
    eyeshadow: Eyeshadow | None = None
    eyeliner: Eyeliner | None = None
    brow_tint: BrowTint | None = None
    lipstick: Lipstick | None = None

    def to_dict(self) -> dict:
        return {
            k: (None if v is None else asdict(v))
            for k, v in ((f.name, getattr(self, f.name)) for f in fields(self))
        }


_LAYERS = {
    "foundation": Foundation,
    "blush": Blush,
    "eyeshadow": Eyeshadow,
    "eyeliner": Eyeliner,
    "brow_tint": BrowTint,
    "lipstick": Lipstick,
}

#: Sampling ranges of :func:`sample_spec` (probability a layer is present, opacity range).
SAMPLING = {
    "foundation": (0.3, (0.05, 0.25)),
    "blush": (0.6, (0.15, 0.45)),
    "eyeshadow": (0.7, (0.3, 0.8)),
    "eyeliner": (0.5, (0.5, 0.95)),
    "brow_tint": (0.4, (0.2, 0.6)),
    "lipstick": (0.9, (0.4, 0.95)),
}


def sample_spec(rng: np.random.Generator) -> MakeupSpec:
    """A random look: each layer present with the probability and opacity range of :data:`SAMPLING`;
    colours from hue/saturation ranges typical of each product."""
    import colorsys

    def colour(hues, sat, val) -> tuple:
        return tuple(
            float(c)
            for c in colorsys.hsv_to_rgb(
                rng.uniform(*hues) % 1.0, rng.uniform(*sat), rng.uniform(*val)
            )
        )

    def present(name) -> float | None:
        p, (lo, hi) = SAMPLING[name]
        return float(rng.uniform(lo, hi)) if rng.random() < p else None

    layers = {}
    if (o := present("foundation")) is not None:
        layers["foundation"] = Foundation(colour((0.03, 0.08), (0.25, 0.45), (0.6, 0.9)), o)
    if (o := present("blush")) is not None:
        layers["blush"] = Blush(
            colour((-0.03, 0.03), (0.35, 0.6), (0.7, 0.95)),
            o,
            (float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-0.01, 0.05))),
            float(rng.uniform(0.04, 0.08)),
        )
    if (o := present("eyeshadow")) is not None:
        layers["eyeshadow"] = Eyeshadow(
            colour((0.0, 1.0), (0.2, 0.8), (0.2, 0.8)),
            o,
            float(rng.uniform(0.4, 1.0)),
            float(rng.uniform(0.2, 0.9)),
        )
    if (o := present("eyeliner")) is not None:
        layers["eyeliner"] = Eyeliner(
            colour((0.0, 1.0), (0.0, 0.4), (0.02, 0.15)), o, float(rng.uniform(0.003, 0.01))
        )
    if (o := present("brow_tint")) is not None:
        layers["brow_tint"] = BrowTint(colour((0.03, 0.1), (0.3, 0.6), (0.1, 0.35)), o)
    if (o := present("lipstick")) is not None:
        layers["lipstick"] = Lipstick(
            colour((-0.08, 0.05), (0.5, 0.95), (0.3, 0.9)), o, float(rng.uniform(0.002, 0.008))
        )
    return MakeupSpec(**layers)


def spec_from_toml(path: str | Path) -> MakeupSpec:
    """Read a look: one table per layer (``[lipstick] colour = [0.7, 0.1, 0.2]`` ...)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read makeup spec ({exc})", path) from exc
    unknown = set(data) - set(_LAYERS)
    if unknown:
        raise ConfigError(
            f"unknown makeup layers {sorted(unknown)} (known: {sorted(_LAYERS)})", path
        )
    layers = {}
    for name, table in data.items():
        cls = _LAYERS[name]
        known = {f.name for f in fields(cls)}
        bad = set(table) - known
        if bad:
            raise ConfigError(
                f"[{name}] has unknown keys {sorted(bad)} (known: {sorted(known)})", path
            )
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        layers[name] = cls(**values)
    return MakeupSpec(**layers)


@dataclass(frozen=True)
class MadeUp:
    """The ground truth of a made-up albedo; maps (C, N, N), linear.

    Attributes:
        albedo: D. bare: B. makeup: M (0 where A = 1). alpha: A (1, N, N), 1 = no makeup.
        layers: per-layer opacity maps (1, N, N), by name.
    """

    albedo: torch.Tensor
    bare: torch.Tensor
    makeup: torch.Tensor
    alpha: torch.Tensor
    spec: MakeupSpec
    layers: dict = field(default_factory=dict)

    @property
    def makeup_blend(self) -> torch.Tensor:
        """The visible makeup layer (1 - A) (.) M."""
        return (1 - self.alpha) * self.makeup


def _soft(mask: torch.Tensor, sigma_px: float) -> torch.Tensor:
    m = mask.float()[None, None]
    return gaussian_blur2d(m, max(sigma_px, 0.3))[0] if sigma_px > 0 else m[0]


def _opacity_maps(spec: MakeupSpec, raster: UVRaster) -> dict[str, torch.Tensor]:
    n = raster.size
    masks = raster.masks
    face = raster.covered.float()[None]
    rows = torch.arange(n, dtype=torch.float32, device=raster.device)[:, None].expand(n, n)
    cols = torch.arange(n, dtype=torch.float32, device=raster.device)[None, :].expand(n, n)
    maps = {}
    if spec.foundation is not None:
        maps["foundation"] = (
            min(spec.foundation.opacity, 0.3) * _soft(masks["skin"], n / 128) * face
        )
    if spec.blush is not None:
        blob = torch.zeros(n, n, device=raster.device)
        for side in ("left_cheek", "right_cheek"):
            ys, xs = torch.nonzero(masks[side], as_tuple=True)
            sign = 1.0 if float(xs.float().mean()) > n / 2 else -1.0
            cy = float(ys.float().mean()) - spec.blush.position[1] * n
            cx = float(xs.float().mean()) + sign * spec.blush.position[0] * n
            sigma = spec.blush.spread * n
            blob = torch.maximum(
                blob, torch.exp(-((rows - cy) ** 2 + (cols - cx) ** 2) / (2 * sigma**2))
            )
        maps["blush"] = (
            spec.blush.opacity
            * blob[None]
            * _soft(masks["skin_only"] | masks["eye_surrounds"], n / 256)
            * face
        )
    eye_holes = masks["left_eye"] | masks["right_eye"]
    if spec.eyeshadow is not None:
        region = masks["eye_surrounds"]
        shadow = torch.zeros(n, n, device=raster.device)
        for side in ("left", "right"):
            hole = masks[f"{side}_eye"]
            ys = torch.nonzero(hole, as_tuple=True)[0].float()
            lid, top = (
                float(ys.min()),
                float(torch.nonzero(masks[f"{side}_eye_surround"], as_tuple=True)[0].float().min()),
            )
            reach = lid - spec.eyeshadow.extent * (lid - top)
            height = ((lid - rows) / max(lid - reach, 1.0)).clamp(
                0, 1
            )  # 0 at the lid, 1 at the extent
            fade = 1 - spec.eyeshadow.gradient * height
            upper = (rows <= lid + 0.25 * (float(ys.max()) - lid)) & (rows >= reach)
            shadow = torch.where(masks[f"{side}_eye_surround"] & upper, fade, shadow)
        maps["eyeshadow"] = (
            spec.eyeshadow.opacity * _soft(region & (shadow > 0), n / 256) * shadow[None] * face
        )
    if spec.eyeliner is not None:
        radius = max(1, round(spec.eyeliner.width * n))
        band = dilate(eye_holes, radius) & ~eye_holes & raster.covered
        upper = torch.zeros_like(band)
        for side in ("left", "right"):
            ys = torch.nonzero(masks[f"{side}_eye"], as_tuple=True)[0].float()
            centre = float(ys.mean())
            upper |= band & (rows < centre) & dilate(masks[f"{side}_eye"], radius * 3)
        maps["eyeliner"] = spec.eyeliner.opacity * _soft(upper, 0.5) * face
    if spec.brow_tint is not None:
        maps["brow_tint"] = spec.brow_tint.opacity * _soft(masks["brows"], n / 512) * face
    if spec.lipstick is not None:
        maps["lipstick"] = (
            spec.lipstick.opacity
            * _soft(masks["lips"], spec.lipstick.softness * n)
            * _soft(masks["lips"], 0.0).clamp(0, 1)
            * face
        )
    return maps


def apply_makeup(bare: torch.Tensor, spec: MakeupSpec, raster: UVRaster) -> MadeUp:
    """Composite the look over a bare albedo (3, N, N) -> exact (D, B, M, A)."""
    albedo = bare.clone()
    alpha = torch.ones_like(bare[:1])
    maps = _opacity_maps(spec, raster)
    for name in ("foundation", "blush", "eyeshadow", "eyeliner", "brow_tint", "lipstick"):
        if name not in maps:
            continue
        layer = getattr(spec, name)
        colour = srgb_to_linear(torch.tensor(layer.colour, dtype=bare.dtype, device=bare.device))[
            :, None, None
        ]
        a = maps[name].clamp(0, 1)
        albedo = (1 - a) * albedo + a * colour
        alpha = alpha * (1 - a)
    covered = 1 - alpha
    makeup = torch.where(
        covered > 1e-6, (albedo - alpha * bare) / covered.clamp(min=1e-6), torch.zeros_like(albedo)
    )
    return MadeUp(albedo=albedo, bare=bare, makeup=makeup, alpha=alpha, spec=spec, layers=maps)
