"""3D face reconstruction with makeup (paper Sec. 6.1, Fig. 11): with the geometry fixed, fit the
albedo prior's coefficients, the skin tone (C_gain, C_bias), the makeup model's coefficients, the
SH lighting and the light stage so that the render matches the portrait:

    D'_c = D_c + D_c^m                    (residual model)
    D'_c = D_c (.) (1 - a) + c            (alpha model)
    R = D'_c (.) D^S + S_c (.) S^S

Loss: the coarse step's (photometric L1 over the visible face 19.2, skin tone 3, regularisation
3e-4) plus a Gaussian prior on the makeup code, w_code sum_k z_k^2 / lambda_k.

:func:`fit_with_makeup` runs it; ``makeup_model=None`` gives the same fit without the makeup model,
the baseline of the paper's comparison (its lips and eye regions are where it fails).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import check_number
from mkdata.geometry.vectors import normalize
from mkdata.priors import AlbedoPrior
from mkdata.shading.sh import DC
from mkdata.steps.coarse import CoarseSettings, _CoarseModel, fit_targets, optimise
from mkdata.uv.layout import UVRaster

#: UV regions whose photometric error the comparison reports.
REPORT_REGIONS = ("lips", "eye_surrounds", "brows", "cheeks", "skin")


@dataclass(frozen=True)
class ReconstructSettings:
    fit_size: int = 128
    iterations: int = 300
    lr: float = 0.03
    w_code: float = 1e-3

    def __post_init__(self) -> None:
        check_number("--iterations", self.iterations, at_least=1)
        check_number("fit_size", self.fit_size, at_least=16)
        check_number("lr", self.lr, above=0)
        check_number("w_code", self.w_code, at_least=0)


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Attributes (maps (C, N, N) at the raster's size):
    albedo: D'_c, bare: D_c, makeup_texture: the model's texture (residual or c, a),
    diffuse_shading, specular, reconstruction: R; sh: (3, 9); codes: makeup code (K,);
    albedo_coefficients; region_errors: mean |R - T_u| over the visible texels per region;
    loss; history.
    """

    albedo: torch.Tensor
    bare: torch.Tensor
    makeup_texture: torch.Tensor | None
    diffuse_shading: torch.Tensor
    specular: torch.Tensor
    reconstruction: torch.Tensor
    sh: torch.Tensor
    codes: torch.Tensor | None
    albedo_coefficients: torch.Tensor
    region_errors: dict
    loss: float
    history: list = field(default_factory=list)


class _MakeupFit(_CoarseModel):
    def __init__(self, prior, settings, sh_init, mean, components, variance, kind, w_code):
        super().__init__(prior, settings, sh_init)
        self.kind = kind
        self.w_code = w_code
        self.register_buffer("m_mean", mean)
        self.register_buffer("m_components", components)
        self.register_buffer("m_sd", variance.clamp(min=1e-12).sqrt())
        self.codes = torch.nn.Parameter(torch.zeros(len(components), device=mean.device))

    def makeup_texture(self) -> torch.Tensor:
        return self.m_mean + torch.einsum("k,kchw->chw", self.codes * self.m_sd, self.m_components)

    def made_up(self, bare: torch.Tensor) -> torch.Tensor:
        texture = self.makeup_texture()
        if self.kind == "residual":
            return bare + texture
        a = texture[3:4].clamp(0, 1)
        return bare * (1 - a) + texture[:3].clamp(min=0)

    def regulariser(self) -> torch.Tensor:
        return super().regulariser() + self.w_code / self.settings.w_reg * self.codes.pow(2).sum()


def _model_tensors(model, size: int, device):
    pca = model.pca
    mean = torch.from_numpy(pca.mean_).to(device)
    comps = torch.from_numpy(pca.components_).to(device)
    if mean.shape[-1] != size:
        mean = F.interpolate(mean[None], size=(size, size), mode="area")[0]
        comps = F.interpolate(comps, size=(size, size), mode="area")
    variance = torch.from_numpy(pca.explained_variance_.astype(np.float32)).to(device)
    return mean, comps, variance


def fit_with_makeup(
    texture,
    raster: UVRaster,
    prior: AlbedoPrior,
    makeup_model=None,
    settings: ReconstructSettings = ReconstructSettings(),
    progress=None,
) -> Reconstruction:
    """Fit the portrait's unwrapped ``texture`` (T_u) with or without a makeup model."""
    device = texture.observed.device
    size = raster.size
    fit = min(settings.fit_size, size)
    coarse_settings = CoarseSettings(fit_size=fit, iterations=settings.iterations, lr=settings.lr)
    masks = raster.masks
    target, weight, skin_w, normal = fit_targets(texture, raster, fit)
    small = prior.resized(fit)
    sh_init = torch.zeros(3, 9, device=device)
    sh_init[:, 0] = 1.0 / DC
    if makeup_model is not None:
        if makeup_model.kind not in ("residual", "alpha"):
            raise ValueError(f"a makeup model must be residual or alpha, not {makeup_model.kind!r}")
        model_layout = makeup_model.meta.get("uv_layout") or raster.layout.name
        if not raster.layout.name.startswith(model_layout):
            from mkdata.errors import ConfigError

            raise ConfigError(
                f"the makeup model is in UV space {model_layout}, the portrait in "
                f"{raster.layout.name}"
            )
        mean, comps, variance = _model_tensors(makeup_model, fit, device)
        model = _MakeupFit(
            small,
            coarse_settings,
            sh_init,
            mean,
            comps,
            variance,
            makeup_model.kind,
            settings.w_code,
        )
    else:
        model = _CoarseModel(small, coarse_settings, sh_init)
    history = optimise(
        model,
        small,
        target,
        weight,
        skin_w,
        normal,
        coarse_settings,
        made_up=model.made_up if makeup_model is not None else None,
        progress=progress,
    )

    with torch.no_grad():
        cover = raster.covered.float()
        full_normal = normalize(texture.normal, dim=0, eps=1e-6) * raster.covered
        if makeup_model is not None:
            mean, comps, variance = _model_tensors(makeup_model, size, device)
            model.m_mean, model.m_components = mean, comps
        bare, spec_albedo, shading, spec_shading, _ = model(prior, full_normal)
        albedo = (model.made_up(bare) if makeup_model is not None else bare).clamp(0, 1) * cover
        specular = spec_albedo * spec_shading * cover
        recon = albedo * shading * cover + specular
        errors = {}
        seen = texture.visibility > 0.5
        for region in REPORT_REGIONS:
            sel = seen & masks[region]
            errors[region] = (
                float((recon - texture.observed).abs().mean(0)[sel].mean())
                if sel.any()
                else float("nan")
            )
        return Reconstruction(
            albedo=albedo,
            bare=bare.clamp(0, 1) * cover,
            makeup_texture=model.makeup_texture() * cover if makeup_model is not None else None,
            diffuse_shading=shading * cover,
            specular=specular,
            reconstruction=recon,
            sh=model.lighting().detach().clone(),
            codes=model.codes.detach().clone() if makeup_model is not None else None,
            albedo_coefficients=model.gamma.detach().clone(),
            region_errors=errors,
            loss=history[-1] if history else float("nan"),
            history=history,
        )


def reconstruct_portrait(
    image, makeup_model, *, setup=None, albedo_model=None, iterations: int = 300, device="cpu"
):
    """``mkdata reconstruct``: unwrap ``image`` with ``setup`` (default: the preview preset's) and
    fit it twice, with ``makeup_model`` (D' = D + D^m) and without it (the paper's Fig. 11).

    ``albedo_model``: a bare-skin ``albedo`` model file for the prior (default: the built-in
    regional prior). Returns ``(unwrapped, with_model, without)``.
    """
    from mkdata.priors import builtin_prior, load_albedo_prior
    from mkdata.steps.unwrap import unwrap_portrait

    settings = ReconstructSettings(iterations=iterations)  # checked before any work
    if setup is None:
        from mkdata.face_setup import resolve_face_setup

        setup = resolve_face_setup("preview")
    unwrapped = unwrap_portrait(image, setup=setup, device=device)
    raster = unwrapped.raster
    prior = load_albedo_prior(albedo_model, raster) if albedo_model else builtin_prior(raster)
    with_model = fit_with_makeup(unwrapped.texture, raster, prior, makeup_model, settings)
    without = fit_with_makeup(unwrapped.texture, raster, prior, None, settings)
    return unwrapped, with_model, without
