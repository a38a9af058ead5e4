"""Step 2b, material refinement (paper Sec. 3.2, Eq. 8-9).

Optimise the refined albedo D_f, normal N_f (renormalised after every step), one-channel specular
reconstruction R_f^s and SH lighting L_f^sh so that

    R_f = D_f (.) D^S(N_f, L_f^sh) + R_f^s

matches the completed texture T_f, with

    40 L1(R_f, T_f) + 5 L_perceptual(R_f, T_f) + 10 TV(D_f, N_f, R_f^s)
    + 1.0 [4 L1(K*D_f, D_c) + 1 L1(K*N_f, N_c) + 1 L1(K*R_f^s, R_c^s) + 1 |L_f^sh - L_c^sh|^2]

where K is a Gaussian blur of kernel size 11 applied to the refined maps (not to the coarse ones).
The normal prior compares with the coarse *normal* (the authors' public code compares it with the
coarse albedo, a bug). Everything is masked to the face texels.

The paper's schedule is Adam, learning rate 1e-2 decaying by 0.1 over 500 iterations at 512x512.
The schedule here may run coarse to fine (``stages``): the same loss at lower resolutions first,
the maps carried up by bilinear interpolation, the learning-rate decay spread over all stages.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from mkdata.geometry.vectors import normalize
from mkdata.losses import (
    StructuralTarget,
    VGGPerceptual,
    blurred_l1,
    masked_l1,
    structural_loss,
    structural_target,
    total_variation,
)
from mkdata.optim import adam
from mkdata.render.filters import gaussian_blur2d
from mkdata.runtime import rebalance
from mkdata.settings import RefineSettings
from mkdata.shading.sh import one_light_colour, sh_shading
from mkdata.steps.coarse import CoarseMaterials


@dataclass(frozen=True)
class RefinedMaterials:
    """What step 2b returns (maps (C, N, N), linear).

    Attributes:
        albedo: D_f.
        normal: N_f (unit, image frame).
        specular: R_f^s, one channel.
        sh: (3, 9) L_f^sh.
        diffuse_shading: D^S(N_f, L_f^sh).
        reconstruction: R_f.
        loss: final total loss at the output size; terms: its parts.
        perceptual: which perceptual loss ran ("structural" or "vgg16"/"vgg19").
        seconds: wall time of the optimisation.
    """

    albedo: torch.Tensor
    normal: torch.Tensor
    specular: torch.Tensor
    sh: torch.Tensor
    diffuse_shading: torch.Tensor
    reconstruction: torch.Tensor
    loss: float
    terms: dict
    perceptual: str
    seconds: float
    history: list = field(default_factory=list)


def _resize(x: torch.Tensor, size: int) -> torch.Tensor:
    if x.shape[-1] == size:
        return x
    mode = "area" if x.shape[-1] > size else "bilinear"
    kwargs = {} if mode == "area" else {"align_corners": False}
    return F.interpolate(x[None], size=(size, size), mode=mode, **kwargs)[0]


@dataclass
class _Targets:
    """One resolution's targets. ``structural``: T_f prepared for the structural loss once per
    stage; ``margin``: texels between the face and the map's border (when it is at least the
    prior blur's radius, zero padding gives the blur of every face texel exactly).
    ``prior_target``, ``prior_weight``: (1, 7, n, n) [D_c, N_c, R_c^s] and the prior's per-texel
    weights of each channel (its weight, the channel mean and the mask's normalisation folded
    in), channels-last for :func:`~mkdata.losses.blurred_l1`; set when settings are given."""

    target: torch.Tensor
    weight: torch.Tensor
    albedo: torch.Tensor
    normal: torch.Tensor
    specular: torch.Tensor
    sh: torch.Tensor
    structural: StructuralTarget | None = None
    margin: int = 0
    prior_target: torch.Tensor | None = None
    prior_weight: torch.Tensor | None = None


def _margin(weight: torch.Tensor) -> int:
    """Smallest distance in texels from a texel with weight > 0 to the border of (n, n)
    ``weight``."""
    ys, xs = torch.nonzero(weight > 0, as_tuple=True)
    if len(ys) == 0:
        return 0
    n_rows, n_cols = weight.shape
    return int(min(ys.min(), xs.min(), n_rows - 1 - ys.max(), n_cols - 1 - xs.max()))


def _masked_resize(
    x: torch.Tensor, weight: torch.Tensor, size: int, where: torch.Tensor | None = None
) -> torch.Tensor:
    """Resize (C, n, n) maps using only the texels with weight (1, n, n) > 0: the resampled value
    of a texel near the mask's edge is the average of the face texels it covers, not a mix with
    the background. Texels with no face texel nearby, and those outside ``where`` (a (1, size,
    size) mask) when given, get the plain resize."""
    num, den = _resize(x * weight, size), _resize(weight, size)
    use = den > 1e-6 if where is None else (den > 1e-6) & where
    return torch.where(use, num / den.clamp(min=1e-6), _resize(x, size))


def _targets(
    target,
    face,
    coarse: CoarseMaterials,
    size: int,
    masked: bool = False,
    settings: RefineSettings | None = None,
) -> _Targets:
    full = face.float()[None]
    if masked and size < face.shape[-1]:
        # a coarser level weights each texel by the face area it covers and averages only face
        # texels, so the level's objective is the full-size one seen at that resolution
        w = _resize(full, size)
        w = torch.where(w > 1e-3, w, torch.zeros_like(w))

        def down(x):
            return _masked_resize(x, full, size)
    else:
        w = (_resize(full, size) > 0.5).float()

        def down(x):
            return _resize(x, size)

    small_target = down(target)[None]
    albedo = down(coarse.albedo)[None]
    normal = normalize(down(coarse.normal), dim=0, eps=1e-6)[None]
    specular = down(coarse.specular.mean(0, keepdim=True))[None]
    prior_target = prior_weight = None
    if settings is not None:
        per_channel = torch.tensor(
            [settings.w_albedo / 3] * 3 + [settings.w_normal / 3] * 3 + [settings.w_specular],
            dtype=w.dtype,
            device=w.device,
        ).view(1, 7, 1, 1)
        channels_last = torch.channels_last
        prior_target = torch.cat([albedo, normal, specular], 1).contiguous(
            memory_format=channels_last
        )
        prior_weight = (w[None] * per_channel / w.sum().clamp(min=1e-8)).contiguous(
            memory_format=channels_last
        )
    return _Targets(
        target=small_target,
        weight=w[None],
        albedo=albedo,
        normal=normal,
        specular=specular,
        sh=coarse.sh[None],
        structural=structural_target(small_target, w[None]),
        margin=_margin(w[0]),
        prior_target=prior_target,
        prior_weight=prior_weight,
    )


def _adam(params: list, lr: float):
    """Adam with torch's fused single-kernel step (CPU and CUDA): the same update, about a quarter
    of the time of the multi-tensor one on a 512 texture's maps (:func:`mkdata.optim.adam`, which
    does not import ``torch._dynamo`` as ``torch.optim`` does at its first step)."""
    return adam(params, lr, fused=params[0].device.type in ("cpu", "cuda"))


def refine_loss(
    maps, sh, t: _Targets, settings: RefineSettings, sigma: float, perceptual=None
) -> tuple[torch.Tensor, dict]:
    """The refinement objective at one resolution; returns (total, terms).

    Args:
        maps: (1, 7, n, n) the refined maps stacked, [D_f (3), N_f (3), R_f^s (1)] (one tensor, so
            that TV, the prior's blur and Adam each make one pass over all of them).
        sh: (1, 3, 9) L_f^sh (made of one colour here with ``settings.one_light_colour``).
    """
    albedo, normal, specular = maps.split([3, 3, 1], dim=1)
    if settings.one_light_colour:
        sh = one_light_colour(sh)
    shading = sh_shading(normal, sh)
    recon = albedo * shading + specular
    w = t.weight
    recons = masked_l1(recon, t.target, w)
    if perceptual is not None:
        perc = perceptual(recon, t.target, w)
    else:
        perc = structural_loss(recon, t.structural if t.structural is not None else t.target, w)
    # TV of D_f, N_f and R_f^s (each averaged over its channels), in one pass
    tv_channels = total_variation(maps, w, per_channel=True)
    normal_scale = sigma / settings.blur_sigma if settings.scale_tv_normal else 1.0
    tv = tv_channels[:3].mean() + normal_scale * tv_channels[3:6].mean() + tv_channels[6]
    k = settings.blur_kernel if sigma >= settings.blur_sigma else max(3, 2 * round(3 * sigma) + 1)
    # one call; zero padding (the fast one) is exact when no face texel is within the radius of the
    # border
    if t.margin >= k // 2 and t.prior_weight is not None:
        # the three map priors in one fused pass (same value and gradient)
        prior = blurred_l1(maps, t.prior_target, t.prior_weight, sigma, k)
    else:
        padding = "zeros" if t.margin >= k // 2 else "reflect"
        blurred = gaussian_blur2d(maps, sigma, kernel_size=k, padding=padding)
        b_albedo, b_normal, b_specular = blurred.split([3, 3, 1], dim=1)
        prior = (
            settings.w_albedo * masked_l1(b_albedo, t.albedo, w)
            + settings.w_normal * masked_l1(b_normal, t.normal, w)
            + settings.w_specular * masked_l1(b_specular, t.specular, w)
        )
    prior = prior + settings.w_sh * (sh - t.sh).pow(2).mean()
    # TV is a mean of neighbour differences: on a smooth map it grows as 1 / texel size, so at a
    # coarser stage it is scaled by size / output size to keep the objective the same
    tv_scale = sigma / settings.blur_sigma if settings.scale_tv else 1.0
    total = (
        settings.w_recons * recons
        + settings.w_perceptual * perc
        + settings.w_tv * tv_scale * tv
        + settings.w_prior * prior
    )
    terms = {"recons": recons, "perceptual": perc, "tv": tv, "prior": prior}
    return total, terms


def refine(
    target: torch.Tensor,
    face: torch.Tensor,
    coarse: CoarseMaterials,
    settings: RefineSettings = RefineSettings(),
    *,
    perceptual: VGGPerceptual | None = None,
    progress=None,
) -> RefinedMaterials:
    """Refine the coarse materials against the completed texture.

    Args:
        target: (3, N, N) T_f.
        face: (N, N) bool face texels.
        coarse: step 1 materials at size N.
        settings: schedule and weights.
        perceptual: a VGG perceptual loss; the weight-free structural loss when None.
        progress: optional callable(done, total, loss).
    """
    start = time.perf_counter()
    total_its = settings.iterations
    full = settings.size
    gamma = settings.lr_decay ** (1.0 / max(total_its, 1))
    params = None
    previous, previous_weight = 0, None
    history: list[float] = []
    done = 0
    for stage, (size, its) in enumerate(settings.stages):
        t = _targets(target, face, coarse, size, settings.masked_pyramid, settings)
        sigma = settings.blur_sigma * size / full
        if params is None:
            if settings.init == "shading":
                shading = sh_shading(t.normal, t.sh).clamp(min=0.05)
                albedo0 = ((t.target - t.specular) / shading).clamp(0, 1)
                albedo0 = torch.where(t.weight > 0, albedo0, t.albedo)
            elif settings.init == "coarse":
                albedo0 = t.albedo
            else:
                raise ValueError(f"init must be 'shading' or 'coarse', got {settings.init!r}")
            params = [albedo0.clone(), t.normal.clone(), t.specular.clone(), t.sh.clone()]
        else:
            # carry the solution up (with reinit_albedo, the albedo's high band is re-derived
            # from T_f under the carried shading)
            if settings.masked_pyramid:
                # face texels from face texels only; the background as before (the structural
                # loss's SSIM windows see it at the edge)
                inside = t.weight[0] > 0
                carried = [
                    _masked_resize(p[0], previous_weight[0], size, where=inside)[None]
                    for p in params[:3]
                ]
            else:
                carried = [_resize(p[0], size)[None] for p in params[:3]]
            params = carried + [params[3]]
            params[1] = normalize(params[1], dim=1, eps=1e-6)
            if settings.init == "shading" and settings.reinit_albedo:
                # detail transfer: the low band of the carried albedo plus the high band of the
                # albedo that reproduces T_f under the carried shading
                shading = sh_shading(params[1], params[3]).clamp(min=0.05)
                fresh = ((t.target - params[2]) / shading).clamp(0, 1)
                fresh = torch.where(t.weight > 0, fresh, params[0])
                low = _resize(_resize(fresh[0], previous)[None][0], size)[None]
                params[0] = (params[0] + fresh - low).clamp(0, 1)
        # the optimised variables: [D_f, N_f, R_f^s] stacked in one (1, 7, n, n) tensor, and L_f^sh
        maps = torch.cat(params[:3], 1).detach().requires_grad_(True)
        sh = params[3].detach().requires_grad_(True)
        if settings.decay_per_stage:
            gamma = settings.lr_decay ** (1.0 / max(its, 1))
            start_lr = settings.stage_lr[stage] if settings.stage_lr else settings.lr
            optimiser = _adam([maps, sh], start_lr)
        else:
            optimiser = _adam([maps, sh], settings.lr * gamma**done)
        for _ in range(its):
            rebalance()
            optimiser.zero_grad(set_to_none=True)
            loss, _ = refine_loss(maps, sh, t, settings, sigma, perceptual)
            loss.backward()
            optimiser.step()
            with torch.no_grad():
                maps[:, 3:6] = normalize(maps[:, 3:6], dim=1, eps=1e-6)
                maps[:, 6:].clamp_(min=0)
                for group in optimiser.param_groups:
                    group["lr"] *= gamma
            done += 1
            history.append(float(loss.detach()))
            if progress is not None:
                progress(done, total_its, history[-1])
        light = one_light_colour(sh) if settings.one_light_colour else sh
        params = [*maps.detach().split([3, 3, 1], dim=1), light.detach()]
        previous, previous_weight = size, t.weight
    assert params is not None
    t = _targets(target, face, coarse, full, settings=settings)
    with torch.no_grad():
        albedo, normal, specular, sh = params
        loss, terms = refine_loss(
            torch.cat([albedo, normal, specular], 1),
            sh,
            t,
            settings,
            settings.blur_sigma,
            perceptual,
        )
        shading = sh_shading(normal, sh)
        recon = albedo * shading + specular
        cover = t.weight[0]
        return RefinedMaterials(
            albedo=(albedo[0].clamp(0, 1)) * cover,
            normal=normal[0] * cover,
            specular=specular[0] * cover,
            sh=sh[0].detach().clone(),
            diffuse_shading=shading[0] * cover,
            reconstruction=recon[0] * cover,
            loss=float(loss),
            terms={k: float(v) for k, v in terms.items()},
            perceptual=perceptual.arch if perceptual is not None else "structural",
            seconds=time.perf_counter() - start,
            history=history,
        )
