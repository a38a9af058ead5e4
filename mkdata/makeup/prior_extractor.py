"""The default makeup extractor: an optimisation-free decomposition with priors (no checkpoint).

Given a refined albedo D, find bare skin B, makeup colour M and alpha A with
D = A (.) B + (1 - A) (.) M:

1. **Bare-skin prior** B_p: a smooth skin-tone field fitted robustly to the face's bare-skin
   regions (normalised Gaussian convolution with Cauchy re-weighting, so blush and foundation
   patches do not pull it), extended over the whole face; over the lips and the eye sockets their
   natural colour over the skin tone (:class:`~mkdata.makeup.natural_colours.NaturalColours`,
   measured on bare faces by ``mkdata train prior``). When a bare-skin subspace is given (PCA of
   non-makeup albedos,
   :class:`~mkdata.makeup.bare_subspace.BareSubspace`), B_p is the robust MAP projection of D onto
   it instead, which knows the natural colour of lips and eye sockets.
2. **Where makeup is**: the residual D - B_p against the natural variation of bare skin
   (robust scale over the bare regions, in colour and in chromaticity alone); the lips as one
   region, by the Mahalanobis distance of their median colour (over the texels the photo showed)
   from that of bare lips under B_p, the nearer of their two halves';
   around the eyes against the natural chromaticity of eye sockets (both measured on real
   non-makeup faces); times a region prior (lips, eye surrounds, cheeks, brows likely; forehead,
   nose, chin unlikely).
3. **Makeup colour** M: one colour per region, from the strongest residuals assuming the densest
   texels of a region have the typical opacity of the product worn there (the alpha / colour
   ambiguity of a single image: only (1 - A)(M - B) is observed).
4. **Alpha**: over the lips one opacity (a lipstick covers them whole), elsewhere the projection
   of the residual on M - B_p, smoothed, zero where the evidence is
   below the noise; then B = (D - (1 - A) M) / A so that the blend holds exactly and B keeps the
   skin texture of D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from mkdata.errors import ConfigError
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.blend import exact_blend
from mkdata.makeup.natural_colours import (
    NaturalColours,
    default_natural_colours,
    mahalanobis,
    region_log_ratio,
)
from mkdata.makeup.synthetic import MadeUp, MakeupSpec
from mkdata.render.filters import gaussian_blur2d, normalised_blur, smoothstep
from mkdata.uv.layout import UVRaster

#: The lip test with a dataset's bare-skin subspace (``prior:dataset`` of ``mkdata build``): mean
# and
#: covariance across bare faces of the lips' median log(albedo / B_p) over all lip texels (the
#: extractor takes those the photo showed), B_p the subspace's projection held out of the face;
#: the 66 non-makeup faces of the MT and LADN samples, preview (``python
#: benchmarks/measure_natural_colours.py MT_DATASET LADN_DATASET``, its "subspace" part).
SUBSPACE_LIP_TEST_STATS = (
    (-0.0078, -0.0254, -0.0063),
    ((0.00489, 0.00283, 0.00275), (0.00283, 0.04162, 0.02677), (0.00275, 0.02677, 0.02499)),
)
#: Prior probability of makeup per region.
REGION_PRIOR = {
    "lips": 1.0,
    "eye_surrounds": 1.0,
    "cheeks": 0.8,
    "brows": 0.5,
    "forehead": 0.25,
    "nose": 0.25,
    "chin": 0.25,
    "other_skin": 0.25,
}
#: Typical opacity of the product worn on each colour region (the middle of the documented
#: opacity ranges of mkdata.makeup.synthetic.SAMPLING): lipstick on the lips, eyeshadow around the
#: eyes, blush on the cheeks, brow tint, a light foundation elsewhere.
REGION_COVERAGE = {
    "lips": 0.675,
    "left_eye_surround": 0.55,
    "right_eye_surround": 0.55,
    "left_cheek": 0.30,
    "right_cheek": 0.30,
    "brows": 0.40,
    "forehead": 0.15,
    "nose": 0.15,
    "chin": 0.15,
    "other_skin": 0.15,
}
#: Regions that get one makeup colour each.
COLOUR_REGIONS = (
    "lips",
    "left_eye_surround",
    "right_eye_surround",
    "left_cheek",
    "right_cheek",
    "brows",
    "forehead",
    "nose",
    "chin",
    "other_skin",
)


@dataclass(frozen=True)
class PriorExtractorSettings:
    """Settings of :class:`PriorExtractor`.

    Attributes:
        skin_sigma: width of the skin-tone field, fraction of the texture size.
        noise_low, noise_high: residuals below ``noise_low`` robust sigmas are no makeup, above
            ``noise_high`` certainly makeup (8 and 16: measured on the shared non-makeup faces,
            lower thresholds report false makeup on bare skin; benchmarks/eval_false_makeup.py).
        chroma_low, chroma_high: the same for the chromaticity of the residual (luminance removed).
        lip_low, lip_high: lips, in standard deviations of natural lip colour
            (:attr:`NaturalColours.lip_log_sd`).
        eye_low, eye_high: eye surrounds, in standard deviations of their natural chromaticity.
        peak_coverage: assumed coverage 1 - A of the densest texels of a region when
            ``product_coverage`` is off.
        product_coverage: take the densest coverage of each region from the typical opacity of
            the product worn there (:data:`REGION_COVERAGE`), raised where the colour would leave
            [0, 1].
        alpha_blur: smoothing of the alpha matte, fraction of the texture size.
        lip_test: decide lipstick for the lips as one region: the Mahalanobis distance of their
            median log(D / B_p) over the lip texels the photo showed from that of bare lips
            (:attr:`NaturalColours.lip_test_mean` / ``lip_test_cov``), between ``lip_test_low``
            and ``lip_test_high``, instead of texel by texel (``lip_low``, ``lip_high``). A
            lipstick covers the whole lips, so their mean colour is a far less noisy witness
            than any texel, and the test keeps the lips' coverage whole instead of scaling it by
            a per-texel doubt. The lips count as made up where the smoothstep passes one half,
            at the midpoint, 4.0: fitted on ladn-sample's bare and painted faces (the most
            painted lipsticks found with none of its 35 bare faces called made up;
            ``benchmarks/lip_test.py``), a collection the statistics were not measured on.
        lip_halves: the lip test's distance is the smaller of the left and the right half's: a
            lipstick covers both halves, while a half seen at a grazing angle (a three-quarter
            or profile view) or an open mouth's corner moves only its own.
        lip_uniform: a lipstick found on the lips covers them with one opacity (the product's
            typical one, :data:`REGION_COVERAGE`), its colour from the lips' mean residual;
            otherwise each texel's coverage is its residual's projection on the colour.
        eye_ratio: B_p over the eye surrounds is the skin tone times the natural colour of eye
            sockets (darker, :attr:`NaturalColours.eye_log_mean`), not the skin tone itself, so
            that removing eyeshadow brings back a socket, not a patch of cheek.
        cheek_test: judge each cheek as one region, like the lips: the skin field is fitted
            without the cheeks (a blush is smooth and wide, and a field fitted over it absorbs
            it), times the natural cheek colour, and the Mahalanobis distance of the cheek's
            mean log(D / B_p) from that of bare cheeks decides, between ``cheek_test_low`` and
            ``cheek_test_high``; the coverage inside follows the residual's projection on the
            blush colour. Off by default: measured on collections it was not fitted on, bare
            cheeks of in-the-wild photos lie as far from those of MT as painted blush does
            (docs/extraction.md).
    """

    skin_sigma: float = 1 / 14
    noise_low: float = 8.0
    noise_high: float = 16.0
    chroma_low: float = 5.0
    chroma_high: float = 10.0
    lip_low: float = 3.0
    lip_high: float = 5.0
    eye_low: float = 3.0
    eye_high: float = 5.0
    peak_coverage: float = 0.85
    product_coverage: bool = True
    alpha_blur: float = 1 / 256
    iterations: int = 4
    lip_test: bool = True
    lip_test_low: float = 3.5
    lip_test_high: float = 4.5
    lip_halves: bool = True
    lip_uniform: bool = True
    eye_ratio: bool = True
    cheek_test: bool = False
    cheek_test_low: float = 2.5
    cheek_test_high: float = 4.0


def lip_log_ratio(albedo: torch.Tensor, prior: torch.Tensor, raster: UVRaster) -> torch.Tensor:
    """Mean over the lip texels of log(D / B_p) per channel (3,): how far the lips are from
    the colour the bare-skin prior expects of them."""
    return region_log_ratio(albedo, prior, raster.masks["lips"])


#: fewest texels a region (or a half of the lips) needs for its median colour to count
MIN_SEEN_TEXELS = 16


def seen_part(
    mask: torch.Tensor, visibility: torch.Tensor | None, min_texels: int = MIN_SEEN_TEXELS
) -> torch.Tensor:
    """The texels of ``mask`` the photo showed (visibility > 0.5); all of ``mask`` when the
    visibility is unknown or shows fewer than ``min_texels`` of them."""
    if visibility is None:
        return mask
    seen = mask & (visibility.to(mask.device) > 0.5)
    return seen if int(seen.sum()) >= min_texels else mask


def _excluded(coverage: torch.Tensor) -> torch.Tensor:
    """How much a texel of known makeup coverage is left out of the skin-tone fit, in [0, 1]."""
    return smoothstep(0.01, 0.08, coverage)


class PriorExtractor:
    """Default extractor (no training). ``extract(albedo, raster)`` -> :class:`MadeUp`."""

    name = "prior"

    def __init__(
        self,
        settings: PriorExtractorSettings = PriorExtractorSettings(),
        bare_subspace: BareSubspace | None = None,
        natural: NaturalColours | None | str = "default",
        subspace_regions: tuple[str, ...] | None = None,
    ) -> None:
        self.settings = settings
        self.bare_subspace = bare_subspace
        #: the UV regions where :meth:`bare_prior` takes the subspace's projection (None: all of
        #: the face); elsewhere the skin-tone field times the natural colours, as with no subspace
        self.subspace_regions = subspace_regions
        self._subspaces: dict = {}  # (size, device) -> the subspace resampled there, made once
        if bare_subspace is not None:
            self.name = f"prior:{bare_subspace.name}"
        #: the statistics of bare faces it compares against (None: only :meth:`skin_field` works)
        self.natural = default_natural_colours() if natural == "default" else natural
        if self.natural is not None:
            #: (mean, covariance) of the lip test for bare lips under this prior
            self.lip_stats = (
                (self.natural.lip_test_mean, self.natural.lip_test_cov)
                if bare_subspace is None
                else SUBSPACE_LIP_TEST_STATS
            )

    def _bare_regions(self, raster: UVRaster, exclude: torch.Tensor | None = None) -> torch.Tensor:
        masks = raster.masks
        regions = masks["skin_only"]
        if self.settings.cheek_test and (
            self.bare_subspace is None or self.subspace_regions is not None
        ):  # a subspace over the whole face knows natural cheeks
            regions = regions & ~masks["cheeks"]
        regions = regions.float()[None]
        if exclude is not None:  # texels known to wear makeup do not count
            regions = regions * (1 - _excluded(exclude.to(regions)))
        return regions

    def _field(
        self, albedo: torch.Tensor, raster: UVRaster, exclude: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = self.settings
        bare_regions = self._bare_regions(raster, exclude)
        weight = bare_regions.clone()
        sigma = s.skin_sigma * raster.size
        field = normalised_blur(albedo, weight, sigma)
        scale = torch.tensor(1e-3)
        for _ in range(s.iterations):
            resid = (albedo - field).abs().mean(0, keepdim=True)
            scale = resid[bare_regions > 0].median().clamp(min=1e-3) * 1.4826
            weight = bare_regions / (
                1 + (resid / (2.5 * scale)) ** 2
            )  # Cauchy: blush, foundation edges count little
            field = normalised_blur(albedo, weight, sigma)
        return field, weight, scale

    def skin_field(self, albedo: torch.Tensor, raster: UVRaster) -> torch.Tensor:
        """The smooth skin tone F (3, N, N) fitted robustly to the bare-skin regions (the cheeks
        left out under ``cheek_test``) and extended over the whole face."""
        return self._field(albedo, raster)[0]

    def bare_prior(
        self, albedo: torch.Tensor, raster: UVRaster, exclude: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Smooth bare-skin estimate B_p (3, N, N) and the robust skin noise scale (3,).

        ``exclude`` (N, N) in [0, 1], where known: the makeup coverage found by other means; the
        skin tone is then fitted without the texels it covers (coverage above 0.01 counts less,
        above 0.08 not at all), so that a wide product such as blush does not pass into B_p, and
        over the cheeks it leaves out B_p is the field times the natural cheek colour."""
        masks = raster.masks
        n = raster.size
        field, weight, scale = self._field(albedo, raster, exclude)
        lips = masks["lips"]
        projected = None
        if self.bare_subspace is not None:
            if self.bare_subspace.uv_layout != raster.layout.name:
                raise ConfigError(
                    f"bare-skin model {self.bare_subspace.name} is in UV layout "
                    f"{self.bare_subspace.uv_layout!r}, the albedo in {raster.layout.name!r}"
                )
            # the subspace knows the natural colour of lips and eye sockets
            key = (n, str(albedo.device))
            if key not in self._subspaces:
                space = self.bare_subspace.resized(n)
                self._subspaces[key] = replace(
                    space, mean=space.mean.to(albedo.device), basis=space.basis.to(albedo.device)
                )
            projected = self._subspaces[key].project(albedo, weight, float(scale))
        everywhere = projected is not None and self.subspace_regions is None
        if everywhere:
            field = projected
        else:
            ratio = torch.tensor(self.natural.lip_ratio, device=albedo.device, dtype=albedo.dtype)[
                :, None
            ]
            field[:, lips] = field[:, lips] * ratio
            if self.settings.eye_ratio:
                eyes = masks["eye_surrounds"]
                ratio = torch.tensor(
                    self.natural.eye_ratio, device=albedo.device, dtype=albedo.dtype
                )[:, None]
                field[:, eyes] = field[:, eyes] * ratio
            if self.settings.cheek_test:
                cheeks = masks["cheeks"]
                ratio = torch.tensor(
                    self.natural.cheek_ratio, device=albedo.device, dtype=albedo.dtype
                )[:, None]
                field[:, cheeks] = field[:, cheeks] * ratio
        if exclude is not None and not everywhere and not self.settings.cheek_test:
            cheeks = masks["cheeks"]
            ratio = torch.tensor(self.natural.cheek_log_mean, device=albedo.device)[:, None]
            left_out = _excluded(exclude.to(albedo.device))[cheeks]
            field[:, cheeks] = field[:, cheeks] * torch.exp(ratio * left_out)
        if projected is not None and not everywhere:
            over = torch.zeros_like(raster.covered)
            for name in self.subspace_regions:
                over |= masks[name]
            field = torch.where(over, projected, field)
        brows = masks["brows"]
        field[:, brows] = albedo[:, brows]  # brow hair is bare; brow tint is not separated
        detail = albedo - gaussian_blur2d(albedo[None], max(n / 256, 0.5))[0]
        noise = (albedo - field)[:, masks["skin_only"]].abs().median(1).values * 1.4826
        return (field + detail * weight.clamp(0, 1)) * raster.covered, noise.clamp(min=2e-3)

    def lip_distance(
        self,
        albedo: torch.Tensor,
        prior: torch.Tensor,
        raster: UVRaster,
        visibility: torch.Tensor | None = None,
        halves: bool | None = None,
    ) -> torch.Tensor:
        """Mahalanobis distance (scalar tensor) of the lips' :func:`lip_log_ratio` from that of
        bare lips under this prior (:attr:`lip_stats`), over the lip texels the photo showed.

        With ``halves`` (default: the settings' ``lip_halves``) it is the smaller of the left and
        the right half's distances (a half with fewer than :data:`MIN_SEEN_TEXELS` seen texels
        does not count; the UV layout is its own mirror image about its middle column)."""
        lips = seen_part(raster.masks["lips"], visibility)
        halves = self.settings.lip_halves if halves is None else halves
        parts = [lips]
        if halves:
            middle = lips.shape[-1] // 2
            left, right = lips.clone(), lips.clone()
            left[..., middle:] = False
            right[..., :middle] = False
            parts = [p for p in (left, right) if int(p.sum()) >= MIN_SEEN_TEXELS] or [lips]
        return torch.tensor(
            min(
                mahalanobis(region_log_ratio(albedo, prior, part), *self.lip_stats)
                for part in parts
            ),
            dtype=torch.float64,
        )

    def cheek_distances(
        self,
        albedo: torch.Tensor,
        prior: torch.Tensor,
        raster: UVRaster,
        visibility: torch.Tensor | None = None,
    ) -> dict[str, float]:
        """Mahalanobis distance of each cheek's median log(D / B_p) from that of bare cheeks."""
        stats = (self.natural.cheek_test_mean, self.natural.cheek_test_cov)
        return {
            side: mahalanobis(
                region_log_ratio(albedo, prior, seen_part(raster.masks[side], visibility)), *stats
            )
            for side in ("left_cheek", "right_cheek")
        }

    def evidence(
        self,
        albedo: torch.Tensor,
        prior: torch.Tensor,
        noise: torch.Tensor,
        raster: UVRaster,
        visibility: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-texel makeup evidence in [0, 1] and the residual strength (robust sigmas).

        Two cues: the residual D - B_p against the bare-skin noise (luminance and colour alike),
        and its chromaticity alone (log-ratio with the luminance removed), whose bare-skin noise is
        much lower: shading left in the albedo and dark circles change luminance, while lipstick,
        eyeshadow and blush change the colour.
        """
        s = self.settings
        masks = raster.masks
        resid = albedo - prior
        strength = (resid.abs() / noise[:, None, None]).amax(0)
        log_ratio = torch.log(albedo.clamp(min=0) + 0.02) - torch.log(prior.clamp(min=0) + 0.02)
        chroma = (log_ratio - log_ratio.mean(0, keepdim=True)).norm(dim=0)
        chroma_noise = chroma[masks["skin_only"]].median().clamp(min=1e-3) * 1.4826
        chroma_strength = chroma / chroma_noise
        region_prior = torch.zeros_like(strength)
        for region, p in REGION_PRIOR.items():
            region_prior[masks[region]] = p
        cue = torch.maximum(
            smoothstep(s.noise_low, s.noise_high, strength),
            smoothstep(s.chroma_low, s.chroma_high, chroma_strength),
        )
        # lips: against the natural spread of lip colours, not the skin's
        lips = masks["lips"]
        mean = torch.tensor(self.natural.lip_log_mean, device=albedo.device)[:, None]
        sd = torch.tensor(self.natural.lip_log_sd, device=albedo.device)[:, None]
        smooth = gaussian_blur2d(albedo[None], max(raster.size / 256, 0.5))[0]
        lip_log = torch.log(smooth[:, lips].clamp(min=1e-3)) - torch.log(
            (prior[:, lips] / torch.exp(mean)).clamp(min=1e-3)
        )
        lip_z = ((lip_log - mean) / sd).abs().amax(0)
        if s.lip_test:
            distance = self.lip_distance(albedo, prior, raster, visibility)
            cue[lips] = float(smoothstep(s.lip_test_low, s.lip_test_high, distance))
        else:
            cue[lips] = smoothstep(s.lip_low, s.lip_high, lip_z)
        # eye surrounds: against the natural colour of eye sockets
        eyes = masks["eye_surrounds"]
        eye_log = torch.log(smooth[:, eyes].clamp(min=1e-3)) - torch.log(
            prior[:, eyes].clamp(min=1e-3)
        )
        if s.eye_ratio and self.bare_subspace is None:  # judged against the skin tone, as measured
            eye_log = (
                eye_log + torch.tensor(self.natural.eye_log_mean, device=albedo.device)[:, None]
            )
        eye_chroma = eye_log - eye_log.mean(0, keepdim=True)
        eye_z = (
            (
                (
                    eye_chroma
                    - torch.tensor(self.natural.eye_chroma_mean, device=albedo.device)[:, None]
                )
                / torch.tensor(self.natural.eye_chroma_sd, device=albedo.device)[:, None]
            )
            .abs()
            .amax(0)
        )
        eye_lum = (eye_log.mean(0) - math.log(0.7)).abs() / 0.6
        cue[eyes] = torch.maximum(
            smoothstep(s.eye_low, s.eye_high, eye_z), smoothstep(s.eye_low, s.eye_high, eye_lum)
        )
        if s.cheek_test and self.bare_subspace is None:
            for side, distance in self.cheek_distances(albedo, prior, raster, visibility).items():
                cue[masks[side]] = float(
                    smoothstep(s.cheek_test_low, s.cheek_test_high, torch.tensor(distance))
                )
                region_prior[masks[side]] = 1.0  # the test is the judge
        strength = strength.clone()
        strength[lips] = lip_z * s.noise_low / s.lip_low
        strength[eyes] = torch.maximum(eye_z, eye_lum) * s.noise_low / s.eye_low
        chroma_strength = chroma_strength.clone()
        chroma_strength[lips] = 0
        chroma_strength[eyes] = 0
        return cue * region_prior, torch.maximum(
            strength, chroma_strength * s.noise_low / s.chroma_low
        )

    def extract(
        self, albedo: torch.Tensor, raster: UVRaster, visibility: torch.Tensor | None = None
    ) -> MadeUp:
        """Decompose a refined albedo (3, N, N) into bare skin, makeup colour and alpha.

        ``visibility`` (N, N) in [0, 1], where known: the region tests judge the texels the photo
        showed (visibility > 0.5), not the ones the UV completion filled in.
        """
        s = self.settings
        masks = raster.masks
        face = raster.covered
        prior, noise = self.bare_prior(albedo, raster)
        resid = (albedo - prior) * face
        evidence, strength = self.evidence(albedo, prior, noise, raster, visibility)
        makeup = torch.zeros_like(albedo)
        coverage = torch.zeros_like(strength)
        for region in COLOUR_REGIONS:
            sel = masks[region] & (evidence > 0.5)
            if int(sel.sum()) < 8:
                continue
            peak = strength[sel].quantile(0.9)
            dense = sel & (strength >= peak)
            r = resid[:, dense].mean(1)
            b = prior[:, dense].mean(1)
            if s.product_coverage:
                # the opacity of the densest texels: the product's typical opacity, at least what
                # keeps the makeup colour B + r / a inside [0, 1]
                gamut = torch.where(
                    r < 0, -r / b.clamp(min=1e-3), r / (1 - b).clamp(min=1e-3)
                ).max()
                cover = torch.clamp(
                    torch.maximum(torch.tensor(REGION_COVERAGE[region]), gamut), 0.05, 1.0
                )
            else:
                cover = torch.tensor(s.peak_coverage)
            region_cov = torch.zeros_like(strength)
            if region == "lips" and s.lip_uniform:
                # one product over the whole lips: one opacity, the colour of their mean residual
                colour = (prior[:, sel] + resid[:, sel] / cover).mean(1).clamp(0, 1)
                region_cov[masks[region]] = cover
            else:
                colour = (prior[:, dense] + resid[:, dense] / cover).mean(1).clamp(0, 1)
                direction = colour[:, None] - prior[:, masks[region]]
                along = (resid[:, masks[region]] * direction).sum(0) / (direction * direction).sum(
                    0
                ).clamp(min=1e-6)
                region_cov[masks[region]] = along.clamp(0, 1)
            coverage = torch.where(masks[region], region_cov * evidence, coverage)
            makeup[:, masks[region]] = colour[:, None]
        coverage = (
            gaussian_blur2d(coverage[None, None], max(s.alpha_blur * raster.size, 0.5))[0, 0] * face
        )
        alpha = (1 - coverage).clamp(0, 1)[None]
        bare, makeup = exact_blend(albedo, alpha, makeup, prior, face)
        return MadeUp(
            albedo=albedo, bare=bare, makeup=makeup, alpha=alpha, spec=MakeupSpec(), layers={}
        )
