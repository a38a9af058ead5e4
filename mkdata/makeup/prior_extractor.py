"""The default makeup extractor: an optimisation-free decomposition with priors (no checkpoint).

Given a refined albedo D, find bare skin B, makeup colour M and alpha A with
D = A (.) B + (1 - A) (.) M:

1. **Bare-skin prior** B_p: a smooth skin-tone field fitted robustly to the face's bare-skin
   regions (normalised Gaussian convolution with Cauchy re-weighting, so blush and foundation
   patches do not pull it), extended over the whole face; over the lips a natural lip/skin colour
   ratio. When a bare-skin subspace is given (PCA of non-makeup albedos), B_p is the robust
   projection of D onto it instead.
2. **Where makeup is**: the residual D - B_p against the natural variation of bare skin
   (robust scale over the bare regions) and a region prior (lips, eye surrounds, cheeks, brows
   likely; forehead, nose, chin unlikely).
3. **Makeup colour** M: one colour per region, from the strongest residuals assuming the densest
   texels of a region have coverage ``peak_coverage`` (the alpha / colour ambiguity of a single
   image: only (1 - A)(M - B) is observed).
4. **Alpha**: the projection of the residual on M - B_p, smoothed, zero where the evidence is
   below the noise; then B = (D - (1 - A) M) / A so that the blend holds exactly and B keeps the
   skin texture of D.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mkdata.makeup.blend import exact_blend
from mkdata.makeup.synthetic import MadeUp, MakeupSpec
from mkdata.render.filters import gaussian_blur2d, smoothstep
from mkdata.uv.layout import UVRaster

#: Natural lip colour over the surrounding skin tone (linear RGB), from the built-in prior.
LIP_RATIO = (0.86, 0.58, 0.70)
#: Prior probability of makeup per region.
REGION_PRIOR = {
    "lips": 1.0, "eye_surrounds": 1.0, "cheeks": 0.8, "brows": 0.5,
    "forehead": 0.25, "nose": 0.25, "chin": 0.25, "other_skin": 0.25,
}
#: Regions that get one makeup colour each.
COLOUR_REGIONS = ("lips", "left_eye_surround", "right_eye_surround", "left_cheek", "right_cheek",
                  "brows", "forehead", "nose", "chin", "other_skin")


@dataclass(frozen=True)
class PriorExtractorSettings:
    """Settings of :class:`PriorExtractor`.

    Attributes:
        skin_sigma: width of the skin-tone field, fraction of the texture size.
        noise_low, noise_high: residuals below ``noise_low`` robust sigmas are no makeup, above
            ``noise_high`` certainly makeup (8 and 16: measured on the shared non-makeup faces,
            lower thresholds report false makeup on bare skin; benchmarks/eval_false_makeup.py).
        peak_coverage: assumed coverage 1 - A of the densest texels of a region.
        alpha_blur: smoothing of the alpha matte, fraction of the texture size.
    """

    skin_sigma: float = 1 / 14
    noise_low: float = 8.0
    noise_high: float = 16.0
    peak_coverage: float = 0.85
    alpha_blur: float = 1 / 256
    iterations: int = 4


def _normalised_blur(values: torch.Tensor, weight: torch.Tensor, sigma: float) -> torch.Tensor:
    num = gaussian_blur2d((values * weight)[None], sigma)[0]
    den = gaussian_blur2d(weight[None], sigma)[0]
    return num / den.clamp(min=1e-6)


class PriorExtractor:
    """Default extractor (no training). ``extract(albedo, raster)`` -> :class:`MadeUp`."""

    name = "prior"

    def __init__(self, settings: PriorExtractorSettings = PriorExtractorSettings(), bare_basis: torch.Tensor | None = None,
                 bare_mean: torch.Tensor | None = None) -> None:
        self.settings = settings
        self.bare_basis = bare_basis
        self.bare_mean = bare_mean

    def bare_prior(self, albedo: torch.Tensor, raster: UVRaster) -> tuple[torch.Tensor, torch.Tensor]:
        """Smooth bare-skin estimate B_p (3, N, N) and the robust skin noise scale (3,)."""
        s = self.settings
        masks = raster.masks
        n = raster.size
        bare_regions = masks["skin_only"].float()[None]
        weight = bare_regions.clone()
        sigma = s.skin_sigma * n
        field = _normalised_blur(albedo, weight, sigma)
        for _ in range(s.iterations):
            resid = (albedo - field).abs().mean(0, keepdim=True)
            scale = resid[bare_regions > 0].median().clamp(min=1e-3) * 1.4826
            weight = bare_regions / (1 + (resid / (2.5 * scale)) ** 2)  # Cauchy: blush, foundation edges count little
            field = _normalised_blur(albedo, weight, sigma)
        if self.bare_basis is not None and self.bare_mean is not None:
            field = self._project(albedo, weight, raster)
        lips = masks["lips"]
        ratio = torch.tensor(LIP_RATIO, device=albedo.device, dtype=albedo.dtype)[:, None]
        field[:, lips] = field[:, lips] * ratio
        brows = masks["brows"]
        field[:, brows] = albedo[:, brows]  # brow hair is bare; brow tint is not separated
        detail = albedo - gaussian_blur2d(albedo[None], max(n / 256, 0.5))[0]
        noise = (albedo - field)[:, masks["skin_only"]].abs().median(1).values * 1.4826
        return (field + detail * weight.clamp(0, 1)) * raster.covered, noise.clamp(min=2e-3)

    def _project(self, albedo: torch.Tensor, weight: torch.Tensor, raster: UVRaster) -> torch.Tensor:
        """Weighted least-squares projection of D onto mean + basis (the bare-skin subspace)."""
        basis = self.bare_basis.flatten(1)  # (K, 3N^2)
        w = weight.expand_as(albedo).flatten()
        target = (albedo - self.bare_mean).flatten()
        gram = (basis * w) @ basis.T + 1e-3 * torch.eye(len(basis), device=basis.device)
        coeff = torch.linalg.solve(gram, (basis * w) @ target)
        return (self.bare_mean.flatten() + coeff @ basis).view_as(albedo)

    def extract(self, albedo: torch.Tensor, raster: UVRaster) -> MadeUp:
        """Decompose a refined albedo (3, N, N) into bare skin, makeup colour and alpha."""
        s = self.settings
        masks = raster.masks
        face = raster.covered
        prior, noise = self.bare_prior(albedo, raster)
        resid = (albedo - prior) * face
        strength = (resid.abs() / noise[:, None, None]).amax(0)
        region_prior = torch.zeros_like(strength)
        for region, p in REGION_PRIOR.items():
            region_prior[masks[region]] = p
        evidence = smoothstep(s.noise_low, s.noise_high, strength) * region_prior
        makeup = torch.zeros_like(albedo)
        coverage = torch.zeros_like(strength)
        for region in COLOUR_REGIONS:
            sel = masks[region] & (evidence > 0.5)
            if int(sel.sum()) < 8:
                continue
            peak = strength[sel].quantile(0.9)
            dense = sel & (strength >= peak)
            colour = (prior[:, dense] + resid[:, dense] / s.peak_coverage).mean(1).clamp(0, 1)
            direction = colour[:, None] - prior[:, masks[region]]
            along = (resid[:, masks[region]] * direction).sum(0) / (direction * direction).sum(0).clamp(min=1e-6)
            region_cov = torch.zeros_like(strength)
            region_cov[masks[region]] = along.clamp(0, 1)
            coverage = torch.where(masks[region], region_cov * evidence, coverage)
            makeup[:, masks[region]] = colour[:, None]
        coverage = gaussian_blur2d(coverage[None, None], max(s.alpha_blur * raster.size, 0.5))[0, 0] * face
        alpha = (1 - coverage).clamp(0, 1)[None]
        bare, makeup = exact_blend(albedo, alpha, makeup, prior, face)
        return MadeUp(albedo=albedo, bare=bare, makeup=makeup, alpha=alpha, spec=MakeupSpec(), layers={})
