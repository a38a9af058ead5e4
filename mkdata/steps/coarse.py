"""Step 1, coarse facial materials (paper Sec. 3.1): analysis by synthesis in UV space.

With the geometry fixed, fit the skin-tone adjustment (C_gain, C_bias), the albedo and specular
prior coefficients (gamma, delta), the SH lighting L_c^sh and the virtual light stage
(intensities L_i, direction offsets L_d, shininess rho) so that

    R_c = D_c (.) D_c^S + S_c (.) S_c^S

matches the observed texture T_u on visible texels. Loss (paper Eq. 6-7):

    19.2 L_photo + 3 L_skin + 3e-4 (1.0 |alpha|^2 + 0.8 |beta|^2 + 1.7e-2 |gamma|^2 + 1.0 |delta|^2
                                    + 1.0 |L_i|^2 + 1.0 |L_d|^2)

L_photo is the visibility-weighted L1 over the face; L_skin the L1 between the mean colour of the
observed skin and of D_c over the same texels. The geometry terms (alpha, beta, L_lan) belong to the
3DMM backends (issue G); MediaPipe's geometry is held fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from mkdata.geometry.vectors import normalize
from mkdata.losses import masked_l1
from mkdata.optim import adam
from mkdata.priors import AlbedoPrior
from mkdata.render.unwrap import UVTexture
from mkdata.runtime import rebalance
from mkdata.settings import CoarseSettings
from mkdata.shading.light_stage import LightStage, blinn_phong, icosahedron_directions
from mkdata.shading.sh import DC, one_light_colour, sh_shading
from mkdata.uv.layout import UVRaster


@dataclass(frozen=True)
class CoarseMaterials:
    """What step 1 returns (all maps (C, N, N) in UV space, linear).

    Attributes:
        albedo: D_c, diffuse albedo.
        specular_albedo: S_c (3 channels, grey).
        normal: N_c, unit normals in the image frame.
        diffuse_shading: D_c^S.
        specular_shading: S_c^S (1 channel).
        specular: R_c^s = S_c (.) S_c^S.
        sh: (3, 9) SH lighting L_c^sh.
        light_stage: fitted light stage.
        skin_gain, skin_bias: (3,) C_gain, C_bias.
        albedo_coefficients, specular_coefficients: gamma, delta.
        loss: final loss; history: loss per iteration.
    """

    albedo: torch.Tensor
    specular_albedo: torch.Tensor
    normal: torch.Tensor
    diffuse_shading: torch.Tensor
    specular_shading: torch.Tensor
    specular: torch.Tensor
    sh: torch.Tensor
    light_stage: LightStage
    skin_gain: torch.Tensor
    skin_bias: torch.Tensor
    albedo_coefficients: torch.Tensor
    specular_coefficients: torch.Tensor
    loss: float
    history: list = field(default_factory=list)

    @property
    def diffuse(self) -> torch.Tensor:
        """R_c^d = D_c (.) D_c^S."""
        return self.albedo * self.diffuse_shading

    @property
    def reconstruction(self) -> torch.Tensor:
        """R_c = R_c^d + R_c^s."""
        return self.diffuse + self.specular


def downsample(x: torch.Tensor, size: int) -> torch.Tensor:
    """Area-average (C, N, N) -> (C, size, size)."""
    if x.shape[-1] == size:
        return x
    return F.interpolate(x[None], size=(size, size), mode="area")[0]


class _CoarseModel(torch.nn.Module):
    def __init__(self, prior: AlbedoPrior, settings: CoarseSettings, sh_init: torch.Tensor):
        super().__init__()
        device = prior.mean.device
        self.settings = settings
        self.sh = torch.nn.Parameter(sh_init.clone())
        self.gain = torch.nn.Parameter(torch.ones(3, device=device))
        self.bias = torch.nn.Parameter(torch.zeros(3, device=device))
        self.gamma = torch.nn.Parameter(torch.zeros(prior.basis.shape[0], device=device))
        self.delta = torch.nn.Parameter(torch.zeros(prior.specular_basis.shape[0], device=device))
        self.intensity_raw = torch.nn.Parameter(torch.full((20,), -4.0, device=device))
        self.offset = torch.nn.Parameter(torch.zeros(20, 3, device=device))
        self.log_shininess = torch.nn.Parameter(
            torch.full((20,), math.log(settings.shininess_init), device=device)
        )
        self.register_buffer("base", icosahedron_directions(device=device))

    def light_stage(self) -> LightStage:
        offset = self.settings.max_direction_offset * torch.tanh(self.offset)
        directions = F.normalize(self.base + offset, dim=-1)
        return LightStage(
            directions,
            F.softplus(self.intensity_raw),
            self.log_shininess.exp().clamp(self.settings.min_shininess, 2000),
            self.base,
        )

    def materials(self, prior: AlbedoPrior) -> tuple[torch.Tensor, torch.Tensor]:
        albedo = prior.mean + torch.einsum("k,kchw->chw", self.gamma, prior.basis)
        albedo = albedo * self.gain[:, None, None] + self.bias[:, None, None]
        specular = prior.specular_mean + torch.einsum(
            "k,kchw->chw", self.delta, prior.specular_basis
        )
        return albedo, specular.clamp(min=0)

    def lighting(self) -> torch.Tensor:
        """(3, 9) L_c^sh (of one colour with ``one_light_colour``)."""
        return one_light_colour(self.sh) if self.settings.one_light_colour else self.sh

    def forward(self, prior: AlbedoPrior, normal: torch.Tensor):
        albedo, spec_albedo = self.materials(prior)
        stage = self.light_stage()
        shading = sh_shading(normal[None], self.lighting()[None])[0]
        spec_shading = blinn_phong(
            normal[None], stage.directions[None], stage.intensities[None], stage.shininess[None]
        )[0]
        return albedo, spec_albedo, shading, spec_shading, stage

    def regulariser(self) -> torch.Tensor:
        s = self.settings
        stage = self.light_stage()
        return (
            s.w_gamma * self.gamma.pow(2).sum()
            + s.w_delta * self.delta.pow(2).sum()
            + s.w_light * stage.intensities.pow(2).sum()
            + s.w_light * (s.max_direction_offset * torch.tanh(self.offset)).pow(2).sum()
        )


def fit_targets(texture: UVTexture, raster: UVRaster, fit: int):
    """T_u at the fit size, normalised by its visibility, with its weights, the skin weights and
    the texel normals: (target (3, n, n), weight (1, n, n), skin weight (1, n, n), normal (3, n,
    n))."""
    masks = raster.masks
    vis = texture.visibility * masks["skin"].float()
    target = downsample(texture.observed * vis, fit) / downsample(vis[None], fit).clamp(min=1e-6)
    weight = downsample(vis[None], fit)
    skin_w = downsample((texture.visibility * masks["skin_only"].float())[None], fit)
    normal = normalize(downsample(texture.normal, fit), dim=0, eps=1e-6)
    return target, weight, skin_w, normal


def seen_texels(weight: torch.Tensor, skin_weight: torch.Tensor) -> torch.Tensor:
    """(M,) flat indices of the (1, n, n) fit-size texels that a term of the coarse loss sees
    (``weight`` or ``skin_weight`` > 0); every other texel adds exactly zero to it."""
    return ((weight[0] > 0) | (skin_weight[0] > 0)).flatten().nonzero()[:, 0]


def gather_texels(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(..., n, n) maps -> (..., M, 1): the texels of ``index`` (:func:`seen_texels`) as a column
    that the per-texel shading, the priors' einsums and the masked losses take as a map."""
    return x.flatten(-2)[..., index][..., None]


def optimise(
    model: _CoarseModel,
    prior: AlbedoPrior,
    target,
    weight,
    skin_w,
    normal,
    settings: CoarseSettings,
    *,
    made_up=None,
    progress=None,
) -> list[float]:
    """The coarse step's optimisation (Eq. 6-7) of ``model`` against the fit-size ``target``.

    The skin-tone gain starts at the observed skin tone over the prior's. ``made_up`` maps the
    model's albedo to the one that is rendered (the makeup model of
    :mod:`mkdata.model.reconstruct`);
    the skin-tone term compares the rendered albedo. Returns the loss per iteration.
    """
    observed_mean = (target * skin_w).sum((1, 2)) / skin_w.sum().clamp(min=1e-6)
    prior_mean = (prior.mean * skin_w).sum((1, 2)) / skin_w.sum().clamp(min=1e-6)
    with torch.no_grad():  # start with the albedo at the observed skin tone
        model.gain.copy_((observed_mean / prior_mean.clamp(min=1e-4)).clamp(0.2, 5.0))
    optimiser = adam(model.parameters(), settings.lr)
    history = []
    for step in range(settings.iterations):
        rebalance()
        optimiser.zero_grad()
        albedo, spec_albedo, shading, spec_shading, _ = model(prior, normal)
        if made_up is not None:
            albedo = made_up(albedo)
        recon = albedo * shading + spec_albedo * spec_shading
        photo = masked_l1(recon[None], target[None], weight[None])
        albedo_mean = (albedo * skin_w).sum((1, 2)) / skin_w.sum().clamp(min=1e-6)
        skin = (albedo_mean - observed_mean).abs().mean()
        loss = (
            settings.w_photo * photo + settings.w_skin * skin + settings.w_reg * model.regulariser()
        )
        loss.backward()
        optimiser.step()
        history.append(float(loss.detach()))
        if progress is not None:
            progress(step, history[-1])
    return history


def fit_coarse(
    texture: UVTexture,
    raster: UVRaster,
    prior: AlbedoPrior,
    settings: CoarseSettings = CoarseSettings(),
    *,
    progress=None,
) -> CoarseMaterials:
    """Fit the coarse materials to an unwrapped texture.

    Args:
        texture: T_u with visibility and texel normals (from :func:`~mkdata.render.unwrap.unwrap`).
        raster: the UV raster T_u lives in (its region masks select the skin).
        prior: albedo/specular prior at the raster's size.
        settings: fit settings.
        progress: optional callable(iteration, loss) for progress display.
    """
    size = raster.size
    fit = min(settings.fit_size, size)
    target, weight, skin_w, normal = fit_targets(texture, raster, fit)
    small = prior.resized(fit)
    # the loss is per texel plus sums over weighted texels: fit on the texels it sees only (about
    # half of the square), as (C, M, 1) maps
    index = seen_texels(weight, skin_w)
    target, weight, skin_w, normal = (
        gather_texels(x, index) for x in (target, weight, skin_w, normal)
    )
    small = AlbedoPrior(
        small.name,
        *(
            gather_texels(x, index)
            for x in (small.mean, small.basis, small.specular_mean, small.specular_basis)
        ),
    )

    sh_init = torch.zeros(3, 9, device=target.device)
    sh_init[:, 0] = 1.0 / DC
    model = _CoarseModel(small, settings, sh_init)
    history = optimise(model, small, target, weight, skin_w, normal, settings, progress=progress)

    with torch.no_grad():
        full_normal = normalize(texture.normal, dim=0, eps=1e-6) * raster.covered
        albedo, spec_albedo, shading, spec_shading, stage = model(prior, full_normal)
        cover = raster.covered.float()
        albedo = albedo.clamp(0, 1) * cover
        return CoarseMaterials(
            albedo=albedo,
            specular_albedo=spec_albedo * cover,
            normal=full_normal,
            diffuse_shading=shading * cover,
            specular_shading=spec_shading * cover,
            specular=spec_albedo * spec_shading * cover,
            sh=model.lighting().detach().clone(),
            light_stage=LightStage(
                *(
                    t.detach().clone()
                    for t in (
                        stage.directions,
                        stage.intensities,
                        stage.shininess,
                        stage.base_directions,
                    )
                )
            ),
            skin_gain=model.gain.detach().clone(),
            skin_bias=model.bias.detach().clone(),
            albedo_coefficients=model.gamma.detach().clone(),
            specular_coefficients=model.delta.detach().clone(),
            loss=history[-1] if history else float("nan"),
            history=history,
        )
