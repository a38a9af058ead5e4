"""Illumination-aware makeup transfer (paper Sec. 6.2): the reference's makeup (M_r, A_r) is blended
into the source's bare skin and rendered with the SOURCE's own shading and specular:

    D' = A_r (.) B_s + (1 - A_r) (.) M_r,    T' = D' (.) D_s^S + R_s^s,

then T' is rendered over the source photo. Because both live in the same UV space, the pose and
framing of the reference do not matter; texels the reference did not show were filled by its UV
completion, or, with an ``alpha`` makeup model, by projecting the observed part of its makeup onto
the model (weighted least squares over the texels the reference photo showed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mkdata.apps.portrait import DecomposedPortrait
from mkdata.errors import ConfigError, check_number
from mkdata.render.filters import gaussian_blur2d

#: Region names of ``--regions`` and the UV regions they cover.
TRANSFER_REGIONS = {
    "lips": ("lips",),
    "eyes": ("eye_surrounds", "brows"),
    "cheeks": ("cheeks",),
    "skin": ("forehead", "nose", "chin", "other_skin"),
}


@dataclass(frozen=True, eq=False)
class MakeupLayers:
    """A makeup in UV space: colour M (3, N, N) and alpha A (1, N, N), A = 1 where bare."""

    makeup: torch.Tensor
    alpha: torch.Tensor

    def blend(self, bare: torch.Tensor) -> torch.Tensor:
        return self.alpha * bare + (1 - self.alpha) * self.makeup

    def resized(self, size: int) -> MakeupLayers:
        """The layers area-resampled to (size, size) texels (another preset's texture size);
        itself at that size already."""
        if self.alpha.shape[-1] == size:
            return self
        from mkdata.model.makeup_model import resize_chw

        return MakeupLayers(
            torch.from_numpy(resize_chw(self.makeup.numpy(), size)),
            torch.from_numpy(resize_chw(self.alpha.numpy(), size)),
        )


def check_regions(regions: list[str] | None) -> None:
    """A one-line ``ConfigError`` for names that are not :data:`TRANSFER_REGIONS`."""
    unknown = [r for r in regions or () if r not in TRANSFER_REGIONS]
    if unknown:
        raise ConfigError(f"unknown regions {unknown}; use {', '.join(TRANSFER_REGIONS)}")


def region_weight(raster, regions: list[str] | None) -> torch.Tensor:
    """(1, N, N) soft weight in [0, 1] of the chosen transfer regions (all when None)."""
    if not regions:
        return torch.ones(1, raster.size, raster.size)
    check_regions(regions)
    masks = raster.masks
    weight = torch.zeros(raster.size, raster.size)
    for region in regions:
        for name in TRANSFER_REGIONS[region]:
            weight = torch.maximum(weight, masks[name].float().cpu())
    return gaussian_blur2d(weight[None, None], raster.size / 256 * 2.0)[0].clamp(0, 1)


def makeup_of(portrait: DecomposedPortrait, model=None) -> MakeupLayers:
    """The portrait's makeup; with an ``alpha`` model, its projection on the model fitted to the
    texels the photo showed (fills occluded and unseen texels from the model)."""
    makeup, alpha = portrait.layer("makeup"), portrait.layer("alpha")
    if model is None:
        return MakeupLayers(makeup, alpha)
    if model.kind != "alpha":
        raise ConfigError(f"transfer needs an 'alpha' makeup model, this one is {model.kind!r}")
    from mkdata.model.makeup_model import resize_chw

    size = alpha.shape[-1]
    feature = torch.cat([(1 - alpha) * makeup, 1 - alpha]).numpy()
    feature = resize_chw(feature, model.uv_size)
    seen = resize_chw(portrait.layer("visibility").numpy(), model.uv_size)[0] > 0.5
    pca = model.pca
    codes = pca.transform_observed(feature, seen)
    recon = resize_chw(pca.inverse_transform(codes[None])[0], size)
    a = torch.from_numpy(np.clip(recon[3:4], 0, 1))
    # keep the observed texels as extracted, the model fills the rest
    seen_t = torch.from_numpy(resize_chw(seen[None].astype(np.float32), size) > 0.5)
    one_minus_a = torch.where(seen_t, 1 - alpha, a)
    colour = torch.from_numpy(np.clip(recon[:3], 0, None)) / a.clamp(min=1e-3)
    makeup = torch.where(seen_t.expand(3, -1, -1), makeup, colour.clamp(0, 1))
    return MakeupLayers(makeup, (1 - one_minus_a).clamp(0, 1))


@dataclass(frozen=True, eq=False)
class TransferResult:
    """The source with the reference's makeup: the UV layers, T' and the photo with the change
    (``changed``: the pixels that differ from the photo; ``composite``: how it was put in)."""

    albedo: torch.Tensor
    alpha: torch.Tensor
    makeup: torch.Tensor
    texture: torch.Tensor
    image: np.ndarray
    changed: np.ndarray
    composite: str = "auto"


def transfer_makeup(
    source: DecomposedPortrait,
    reference: DecomposedPortrait,
    *,
    regions: list[str] | None = None,
    amount: float = 1.0,
    model=None,
    composite: str = "auto",
) -> TransferResult:
    """Put the reference's makeup on the source (see the module docstring); ``composite`` as in
    :func:`mkdata.apps.edit.edit_makeup`. ``amount`` (>= 0) scales the reference's opacity,
    1 - A' = amount (1 - A) clamped to [0, 1]."""
    check_number("--amount", amount, at_least=0)
    if source.attributes.get("mkdata:uv_layout") != reference.attributes.get("mkdata:uv_layout"):
        raise ConfigError("source and reference are in different UV spaces")
    ref = makeup_of(reference, model).resized(source.layer("bare").shape[-1])
    weight = region_weight(source.raster, regions) * float(amount)
    alpha = (1 - (1 - ref.alpha) * weight).clamp(0, 1)
    albedo = (
        alpha * source.layer("bare") + (1 - alpha) * ref.makeup
    ) * source.raster.covered.float()
    shading, specular = source.layer("diffuse_shading"), source.layer("specular")
    texture = albedo * shading + specular
    own_alpha = source.layer("alpha")
    own = (
        own_alpha * source.layer("bare") + (1 - own_alpha) * source.layer("makeup")
    ) * source.raster.covered.float()
    original = own * shading + specular
    image, changed = source.composite(texture, original, composite)
    return TransferResult(albedo, alpha, ref.makeup, texture, image, changed, composite)
