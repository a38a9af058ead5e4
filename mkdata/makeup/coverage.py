"""A learned makeup coverage: where lipstick, eyeshadow and blush lie on a refined albedo.

The default extractor (:mod:`mkdata.makeup.prior_extractor`) decides from statistics of bare faces
alone; it misses most eyeshadow and all blush on faces it was not fitted on. This module learns
the decision instead, from what the decomposition does to makeup: looks painted *in image space*
on bare portraits (:mod:`mkdata.evaluation.painted_looks`), run through ``mkdata run``, give pairs
of a refined albedo D and the painted opacity o mapped into UV space (one map per product). A small
U-Net, :class:`CoverageNet`, maps D (as log(D / F), F the extractor's smooth skin tone, so that the
skin tone drops out), the visibility and the UV region layout to the three coverages 1 - A.

Training (:func:`~mkdata.makeup.coverage_training.train_coverage`) mixes three kinds of
examples: the bare faces themselves (target 0: no makeup on a bare face), the painted ones, and
the painted change of one face moved onto another bare face of the collection, in log space and
for a random subset of the products (D_j exp(log D'_i - log D_i)), so that the products are
learned apart and the few faces of a collection give many examples.

The same network has a second head, the removal: the log change log(B + eps) - log(D + eps)
from the made-up albedo to the bare one. On a painted face its target is, by default
(``CoverageSettings.removal_target = "photo"``), B*: the albedo that under the painted run's own
shading and specular gives back the unpainted photo, D + map(I - I') / S over the texels the
photo shows (the bare run's albedo over the rest); a moved example takes the change off again,
with its source's B* / bare-run ratio. So the head learns what removal needs where the run put
part of the makeup into its shading or specular, and it is taught exactly no change where nothing
was painted (two runs of one face differ there by their noise). The prior extractor can only guess
the skin beneath from the skin around it.

:class:`CoverageExtractor` uses the network for the coverage over the eye surrounds and cheeks
(over the eye surrounds, by default, ``CoverageSettings.eyes = "union"``, the larger of it and
the default extractor's eye test) and the default extractor elsewhere (brows, foundation). Over
the lips it takes, by default (``CoverageSettings.lips = "agree"``), the network's lipstick
and, where that reaches :data:`LIP_AGREEMENT` over the lips, the larger of it and the default
extractor's lip test (the lips judged as one region):
the network finds light and nude lipsticks, the lip test the full coverage of dense real ones, and
neither alone calls natural lips made up. The bare skin under the products has two estimates.
The prior's: the makeup colour of each region is the least-squares colour of its residual
D - B_p given that coverage, and B follows from the exact blend D = A (.) B + (1 - A) (.) M. The
head's: D times its change. By default (``CoverageSettings.bare = "mean"``) B over the products'
regions is the mean of the two, and M follows texel by texel from the blend. A checkpoint
carries the default extractor's natural colours measured on its own bare training faces, and a
bare-skin subspace of them (their albedos' PCA), which gives the prior's bare lips under a
lipstick (:data:`SUBSPACE_REGIONS`): all of its statistics come from one collection.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from mkdata.errors import ConfigError
from mkdata.io.checkpoints import read_checkpoint
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.blend import exact_blend
from mkdata.makeup.natural_colours import NaturalColours
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.synthetic import MadeUp, MakeupSpec
from mkdata.uv.layout import UVRaster

CHECKPOINT_FORMAT = "mkdata-coverage-v1"
#: the products the network finds, and the UV region each lies in
PRODUCTS = ("lipstick", "eyeshadow", "blush")
PRODUCT_REGION = {"lipstick": "lips", "eyeshadow": "eye_surrounds", "blush": "cheeks"}
#: UV regions given to the network as input channels (with the UV coordinates)
LAYOUT_CHANNELS = (
    "lips",
    "eye_surrounds",
    "cheeks",
    "brows",
    "skin_only",
    "mouth",
    "left_eye",
    "right_eye",
)
#: where :class:`CoverageExtractor` takes the lips' coverage from
LIP_SOURCES = ("agree", "prior", "network")
#: where :class:`CoverageExtractor` takes the eye surrounds' coverage from
EYE_SOURCES = ("network", "union")
#: with lips "agree": the network's mean lipstick coverage over the lips from which the whole-lip
#: test of the prior extractor may add to it. It lies in the gap the training collections show:
#: the mt-trained network gives mt-sample's 31 bare lips under 0.005 and their first painted looks
#: 0.13-0.79; the ladn-trained one, ladn-sample's 35 under 0.005 and 0.29-0.82 (docs/extraction.md)
LIP_AGREEMENT = 0.1
#: where a checkpoint's bare-skin subspace (of its own bare training faces) gives the bare skin
#: under the products, in place of the skin-tone field times a population ratio: the lips, whose
#: natural colour the field cannot know (chosen by two-fold cross-validation on mt-sample's bare
#: faces, docs/extraction.md)
SUBSPACE_REGIONS = ("lips",)
#: most components of that subspace (and at most half as many as it has faces)
SUBSPACE_COMPONENTS = 15
#: where :class:`CoverageExtractor` takes the bare skin under the products from
BARE_SOURCES = ("mean", "network", "prior")
#: what the removal head learns to reach on a painted face (:attr:`CoverageSettings.removal_target`)
REMOVAL_TARGETS = ("photo", "bare_run")
#: offset of the log albedos the removal head works on, log(D + REMOVAL_EPS): keeps dark texels
#: (nostrils, lash lines) from dominating the log change
REMOVAL_EPS = 0.02
#: colour regions whose coverage comes from the network
LEARNED_COLOUR_REGIONS = (
    "lips",
    "left_eye_surround",
    "right_eye_surround",
    "left_cheek",
    "right_cheek",
)


@dataclass(frozen=True)
class CoverageSettings:
    """Settings of :func:`~mkdata.makeup.coverage_training.train_coverage` (stored in every
    checkpoint).

    Attributes:
        uv_size: texture size the network works at (albedos are area-resampled to it).
        width: channels of the first U-Net level (doubled twice below it).
        steps, batch_size, lr: Adam optimisation of the L1 loss over the face texels.
        bare_share, painted_share: share of each batch drawn from the bare faces (target 0) and
            from the painted ones as decomposed; the rest moves one face's painted change onto
            another bare face.
        keep_product: probability that a product is kept in a moved example.
        seed: torch and numpy seed of the training.
        flip: probability that an example of a batch is mirrored left to right (its albedo,
            visibility, targets and removal change; the UV layout is its own mirror image, so
            the layout channels stay): a face lit from the other side. 0 draws no mirror and
            trains as before.
        mix_bare: probability that a bare example of a batch is another person's natural colours
            on this face: over each product's region (the lips, the eye surrounds, the cheeks;
            each with probability 1/2, at least one), its albedo relative to its skin field,
            log(D / F), is replaced by that of another bare face of the training, texel by texel
            (its own skin tone stays), and the target stays bare. The faces' natural lips,
            sockets and cheeks are then seen on every face rather than each on its own, so the
            network cannot call a colour makeup because it never saw it on that face. 0 draws
            no mix and trains as before.
        lips: where :class:`CoverageExtractor` takes the lips' coverage from: ``"agree"`` (the
            network's lipstick channel, and where its mean over the lips reaches
            :data:`LIP_AGREEMENT` the larger of it and the prior extractor's lip test),
            ``"prior"`` (the lip test alone, with the prior's lipstick colour) or
            ``"network"`` (the lipstick channel alone). The channel is trained either way.
        eyes: where it takes the eye surrounds' coverage from: ``"union"`` (texel by texel the
            larger of the eyeshadow channel and the prior extractor's eye test: steadier recall
            across trainings, more real eyeshadow, a little more false makeup) or ``"network"``
            (the channel alone; checkpoints from before the setting). docs/extraction.md.
        bare: where the bare skin B under the products comes from: ``"prior"`` (the skin tone
            and natural colours, or the subspace over :data:`SUBSPACE_REGIONS`, with each
            region's least-squares makeup colour and the exact blend), ``"network"`` (the removal
            head: the log change from the made-up albedo to the bare one, learned as
            ``removal_target`` says) or ``"mean"`` (the mean of the two). Checkpoints without
            the head keep ``"prior"``. The head is trained either way.
        removal_weight: weight of the removal head's L1 loss beside the coverage's.
        removal_target: what the head learns to reach on a painted face: ``"photo"`` (B*, the
            albedo that under the painted run's own shading and specular gives back the unpainted
            photo, over the texels the photo shows, weighted by the visibility; the bare run's
            albedo over the rest) or ``"bare_run"`` (the albedo of the unpainted photo's own run
            everywhere; checkpoints before the setting). The first is what removal needs: it
            takes off the makeup the run put into its shading and specular too, and it is exactly
            no change where nothing was painted, where two runs differ by their noise.
    """

    uv_size: int = 128
    width: int = 16
    steps: int = 3000
    batch_size: int = 8
    lr: float = 2e-3
    bare_share: float = 0.25
    painted_share: float = 0.15
    keep_product: float = 0.6
    seed: int = 0
    lips: str = "agree"
    eyes: str = "union"
    bare: str = "mean"
    removal_weight: float = 1.0
    removal_target: str = "photo"
    flip: float = 0.0
    mix_bare: float = 0.0

    def __post_init__(self) -> None:  # also on dataclasses.replace
        for name in ("flip", "mix_bare"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must be a probability in [0, 1], got {value!r}")
        if self.lips not in LIP_SOURCES:
            raise ConfigError(f"lips must be one of {', '.join(LIP_SOURCES)}, got {self.lips!r}")
        if self.eyes not in EYE_SOURCES:
            raise ConfigError(f"eyes must be one of {', '.join(EYE_SOURCES)}, got {self.eyes!r}")
        if self.bare not in BARE_SOURCES:
            raise ConfigError(f"bare must be one of {', '.join(BARE_SOURCES)}, got {self.bare!r}")
        if self.removal_target not in REMOVAL_TARGETS:
            raise ConfigError(
                f"removal_target must be one of {', '.join(REMOVAL_TARGETS)}, "
                f"got {self.removal_target!r}"
            )


class _Block(nn.Sequential):
    def __init__(self, cin: int, cout: int) -> None:
        groups = 4 if cout % 4 == 0 else 1
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=1),
            nn.GroupNorm(groups, cout),
            nn.SiLU(),
            nn.Conv2d(cout, cout, 3, padding=1),
            nn.GroupNorm(groups, cout),
            nn.SiLU(),
        )


class CoverageNet(nn.Module):
    """U-Net, four levels: (B, C_in, S, S) -> (B, 3, S, S) coverages in (0, 1), one per product,
    and with ``removal`` a second head, (B, 3, S, S) the log change
    log(B + eps) - log(D + eps) that takes the made-up albedo D to the bare skin B (RGB,
    eps = :data:`REMOVAL_EPS`).

    Its input is :func:`coverage_inputs` (4 channels) and the layout channels of
    :func:`layout_channels`; S must be divisible by 8.
    """

    def __init__(self, in_channels: int, width: int = 16, removal: bool = True) -> None:
        super().__init__()
        w = width
        self.enc1, self.enc2 = _Block(in_channels, w), _Block(w, 2 * w)
        self.enc3, self.enc4 = _Block(2 * w, 4 * w), _Block(4 * w, 4 * w)
        self.dec3, self.dec2, self.dec1 = _Block(8 * w, 2 * w), _Block(4 * w, w), _Block(2 * w, w)
        self.out = nn.Conv2d(w, len(PRODUCTS), 1)
        self.removal_out = nn.Conv2d(w, 3, 1) if removal else None
        if self.removal_out is not None:
            nn.init.zeros_(self.removal_out.weight)  # starts at no change
            nn.init.zeros_(self.removal_out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, S, S) -> (B, 3, S, S) coverages."""
        return self.predict(x)[0]

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(coverages, log change to the bare skin or None without the removal head)."""
        d1 = self._features(x)
        coverage = torch.sigmoid(self.out(d1) - 2.0)  # starts near 0.12: most texels are bare
        change = self.removal_out(d1) if self.removal_out is not None else None
        return coverage, change

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x)
        e2 = self.enc2(F.avg_pool2d(e1, 2))
        e3 = self.enc3(F.avg_pool2d(e2, 2))
        e4 = self.enc4(F.avg_pool2d(e3, 2))

        def up(t):
            return F.interpolate(t, scale_factor=2, mode="bilinear", align_corners=False)

        d3 = self.dec3(torch.cat([up(e4), e3], 1))
        d2 = self.dec2(torch.cat([up(d3), e2], 1))
        return self.dec1(torch.cat([up(d2), e1], 1))


def _area(x: torch.Tensor, size: int) -> torch.Tensor:
    """(C, N, N) -> (C, size, size), area-resampled (identity when N == size)."""
    if x.shape[-1] == size:
        return x
    return F.interpolate(x[None].float(), size=(size, size), mode="area")[0]


def layout_channels(raster: UVRaster, size: int) -> torch.Tensor:
    """(len(LAYOUT_CHANNELS) + 2, size, size): the region masks and the UV coordinates in
    [-1, 1] (row, column)."""
    masks = torch.stack([raster.masks[name].float() for name in LAYOUT_CHANNELS])
    grid = torch.linspace(-1, 1, size, device=masks.device)
    rows, cols = torch.meshgrid(grid, grid, indexing="ij")
    return torch.cat([_area(masks, size), rows[None], cols[None]])


def allowed_regions(raster: UVRaster, size: int) -> torch.Tensor:
    """(3, size, size) 0/1: where each product may be found (its UV region, grown by two texels
    at ``size``, so that a product painted past the layout's region edge is still found)."""
    regions = torch.stack([raster.masks[PRODUCT_REGION[p]].float() for p in PRODUCTS])
    inside = _area(regions, size)
    return (F.max_pool2d(inside[None], 5, 1, 2)[0] > 0).float()


def coverage_inputs(
    albedo: torch.Tensor, field: torch.Tensor, visibility: torch.Tensor, face: torch.Tensor
) -> torch.Tensor:
    """(4, S, S): log((D + 0.02) / (F + 0.02)) on the face and the visibility.

    Args:
        albedo: (3, S, S) D, linear. field: (3, S, S) the skin tone F of
            :meth:`PriorExtractor.skin_field`. visibility: (S, S). face: (S, S) 0/1 texels.
    """
    ratio = torch.log(albedo.clamp(min=0) + 0.02) - torch.log(field.clamp(min=0) + 0.02)
    return torch.cat([ratio * face, visibility[None]])


class _Prepared:
    """An albedo at the network's size: D, its skin field F and the visibility (all (C, S, S))."""

    def __init__(self, prior: PriorExtractor, albedo, raster: UVRaster, visibility, size: int):
        self.albedo = _area(albedo, size)
        self.field = _area(prior.skin_field(albedo, raster), size)
        vis = torch.ones(albedo.shape[-2:]) if visibility is None else visibility
        self.visibility = _area(vis.to(albedo.device).float()[None], size)[0]


class CoverageExtractor:
    """The extractor of a :func:`~mkdata.makeup.coverage_training.train_coverage` checkpoint:
    ``extract(albedo, raster, visibility)`` -> :class:`MadeUp` (see the module docstring)."""

    def __init__(
        self,
        checkpoint: str | Path | dict,
        device: str = "cpu",
        name: str | None = None,
        lips: str | None = None,
        bare: str | None = None,
        eyes: str | None = None,
    ) -> None:
        state = (
            checkpoint
            if isinstance(checkpoint, dict)
            else read_checkpoint(checkpoint, what="coverage checkpoint")
        )
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ConfigError("not an mkdata coverage checkpoint", str(checkpoint)[:200])
        try:
            known = {f.name for f in fields(CoverageSettings)}
            self.settings = CoverageSettings(
                **{k: v for k, v in state["settings"].items() if k in known}
            )
            if "lips" not in state["settings"]:  # checkpoints before the setting
                self.settings = replace(self.settings, lips="network")
            if "eyes" not in state["settings"]:  # checkpoints before the setting
                self.settings = replace(self.settings, eyes="network")
            if "removal_target" not in state["settings"]:  # trained before the setting
                self.settings = replace(self.settings, removal_target="bare_run")
            has_head = "removal_out.weight" in state["net"]
            if not has_head:  # checkpoints before the removal head
                self.settings = replace(self.settings, bare="prior")
            self.uv_layout = str(state["uv_layout"])
            self.about = dict(state.get("about", {}))
            self.device = torch.device(device)
            in_channels = 4 + len(LAYOUT_CHANNELS) + 2
            self.net = CoverageNet(in_channels, self.settings.width, removal=has_head)
            self.net.load_state_dict(state["net"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ConfigError(
                f"bad coverage checkpoint ({str(exc).splitlines()[0][:200]})",
                str(checkpoint)[:200] if not isinstance(checkpoint, dict) else None,
            ) from None
        if lips is not None:
            self.settings = replace(self.settings, lips=lips)
        if eyes is not None:
            self.settings = replace(self.settings, eyes=eyes)
        if bare is not None:
            if bare != "prior" and not has_head:
                raise ConfigError(
                    f"this coverage checkpoint has no removal head (train it again for bare "
                    f"{bare!r})",
                    str(checkpoint)[:200] if not isinstance(checkpoint, dict) else None,
                )
            self.settings = replace(self.settings, bare=bare)
        self.net.to(self.device).eval()
        natural = state.get("natural")
        where = "coverage checkpoint" if isinstance(checkpoint, dict) else str(checkpoint)[:200]
        #: the prior extractor of the lips (by default), brows and foundation, and of the skin
        #: tone: with the natural colours of the checkpoint's own bare faces where it has them
        self.prior = PriorExtractor(
            **({"natural": NaturalColours.from_dict(natural, where)} if natural else {})
        )
        subspace = state.get("bare_subspace")
        #: the bare skin under the products over :data:`SUBSPACE_REGIONS`: the projection onto
        #: the subspace of the checkpoint's own bare faces (checkpoints without one: None)
        self.subspace_prior = (
            PriorExtractor(
                bare_subspace=BareSubspace.from_dict(subspace, where),
                natural=self.prior.natural,
                subspace_regions=SUBSPACE_REGIONS,
            )
            if subspace is not None
            else None
        )
        if self.subspace_prior is not None and self.subspace_prior.bare_subspace.uv_layout != (
            self.uv_layout
        ):
            raise ConfigError("the bare-skin subspace is in another UV layout", where)
        self.name = name or (
            f"coverage:{Path(checkpoint).name}" if not isinstance(checkpoint, dict) else "coverage"
        )
        self._static: dict = {}  # (layout, size) -> the network's constant inputs, made once
        self._grown: dict = {}  # (layout, N, device) -> the grown product regions at N

    def coverage(
        self, albedo: torch.Tensor, raster: UVRaster, visibility: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(3, N, N) coverage 1 - A per product (:data:`PRODUCTS`) at the albedo's size."""
        return self.predict(albedo, raster, visibility)[0]

    def predict(
        self, albedo: torch.Tensor, raster: UVRaster, visibility: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(3, N, N) coverage 1 - A per product, and (3, N, N) the removal head's log change
        log(B + eps) - log(D + eps) over the grown product regions (zero elsewhere; None without
        the head), both at the albedo's size."""
        if raster.layout.name != self.uv_layout:
            raise ConfigError(
                f"coverage model was trained in UV layout {self.uv_layout!r}, the albedo is in "
                f"{raster.layout.name!r}"
            )
        size = self.settings.uv_size
        key = (raster.layout.name, raster.size)
        if key not in self._static:
            face = _area(raster.covered.float()[None], size)[0]
            self._static[key] = (
                face.to(self.device),
                layout_channels(raster, size).to(self.device),
                allowed_regions(raster, size).to(self.device),
            )
        face, static, allowed = self._static[key]
        p = _Prepared(self.prior, albedo.cpu(), raster, visibility, size)
        x = coverage_inputs(
            p.albedo.to(self.device), p.field.to(self.device), p.visibility.to(self.device), face
        )
        with torch.no_grad():
            found, change = self.net.predict(torch.cat([x, static])[None])
        found = found[0] * allowed
        if change is not None:
            change = change[0].clamp(-3, 3) * allowed.amax(0)
        n = albedo.shape[-1]

        def resized(t):
            if n != size:
                t = F.interpolate(t[None], size=(n, n), mode="bilinear", align_corners=False)[0]
            return t.to(albedo.device)

        return resized(found).clamp(0, 1), (resized(change) if change is not None else None)

    def extract(
        self, albedo: torch.Tensor, raster: UVRaster, visibility: torch.Tensor | None = None
    ) -> MadeUp:
        """Decompose a refined albedo (3, N, N) into bare skin, makeup colour and alpha."""
        masks = raster.masks
        face = raster.covered
        base = self.prior.extract(albedo, raster, visibility)  # brows and foundation elsewhere
        learned, change = self.predict(albedo, raster, visibility)
        n = albedo.shape[-1]
        key = (raster.layout.name, n, str(albedo.device))
        if key not in self._grown:
            self._grown[key] = allowed_regions(raster, n).to(albedo.device) > 0
        grown = self._grown[key]
        lips_from_prior = self.settings.lips == "prior"
        if lips_from_prior:
            # the whole-lip test, fitted on bare lips, over the lips; the network elsewhere
            learned = learned.clone()
            learned[0] = (1 - base.alpha[0]) * masks["lips"]
        elif self.settings.lips == "agree":
            # the whole-lip test counts where the network sees some lipstick too
            lips = masks["lips"]
            if float(learned[0][lips].mean()) >= LIP_AGREEMENT:
                learned = learned.clone()
                learned[0] = torch.maximum(learned[0], (1 - base.alpha[0]) * lips)
        if self.settings.eyes == "union":
            # the prior's eye test, texel by texel, where it finds more than the network
            learned = learned.clone()
            eyes = masks["eye_surrounds"]
            k = PRODUCTS.index("eyeshadow")
            learned[k] = torch.maximum(learned[k], (1 - base.alpha[0]) * eyes)
        # B_p: the skin tone times the natural colours, over SUBSPACE_REGIONS the projection
        colour_prior = self.subspace_prior or self.prior
        prior, _ = colour_prior.bare_prior(albedo, raster, exclude=learned.amax(0))
        region = grown.any(0)
        coverage = torch.where(region, learned.amax(0), 1 - base.alpha[0]) * face
        makeup = base.makeup.clone()
        resid = albedo - prior
        inside = torch.zeros_like(region)
        for k, product in enumerate(PRODUCTS):
            if k == 0 and lips_from_prior:
                inside |= masks["lips"]  # the prior's lipstick colour stays
                continue
            colours = []
            for name in LEARNED_COLOUR_REGIONS:
                sel = masks[name]
                if not bool((sel & masks[PRODUCT_REGION[product]]).any()):
                    continue
                inside |= sel
                c = coverage[sel]
                weight = float((c * c).sum())
                if weight < 1e-3 * max(int(sel.sum()), 1):
                    continue
                # least squares over the region: r = c (M - B_p)
                colour = (((resid[:, sel] + c * prior[:, sel]) * c).sum(1) / weight).clamp(0, 1)
                makeup[:, sel] = colour[:, None]
                colours.append((weight, colour))
            # the grown region's texels outside the layout's regions: the product's mean colour
            rim = grown[k] & ~inside
            if colours and bool(rim.any()):
                total = sum(w for w, _ in colours)
                makeup[:, rim] = (sum(w * c for w, c in colours) / total)[:, None]
        alpha = (1 - coverage).clamp(0, 1)[None]
        bare, makeup = exact_blend(albedo, alpha, makeup, prior, face)
        if self.settings.bare != "prior" and change is not None:
            # the removal head's bare skin over the products' regions, or its mean with the prior's
            removed = ((albedo + REMOVAL_EPS) * torch.exp(change) - REMOVAL_EPS).clamp(0, 1)
            if self.settings.bare == "mean":
                removed = 0.5 * (removed + bare)
            # each covered texel's makeup colour from that bare skin, D = A B + (1 - A) M
            dense = region & (coverage > 0.05)
            per_texel = (albedo - alpha * removed) / coverage.clamp(min=0.05)
            makeup = torch.where(dense, per_texel.clamp(0, 1), makeup)
            guess = torch.where(region, removed, prior)
            bare, makeup = exact_blend(albedo, alpha, makeup, guess, face)
        return MadeUp(
            albedo=albedo, bare=bare, makeup=makeup, alpha=alpha, spec=MakeupSpec(), layers={}
        )


__all__ = [
    "BARE_SOURCES",
    "CoverageExtractor",
    "CoverageNet",
    "CoverageSettings",
    "PRODUCTS",
]
