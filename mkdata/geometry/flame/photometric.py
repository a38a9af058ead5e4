"""Photometric refinement of a FLAME fit (paper Sec. 3.1, Eq. 6-7), in UV space.

After the landmark fit, the geometry, the albedo coefficients, the skin tone and the SH lighting
are optimised together so that the render R = D_c (.) D^S(N(theta), L^sh) matches the texture
T_u(theta) sampled from the photo where the *current* geometry projects each texel (a
differentiable unwrap: the texels keep their triangle and barycentrics, the photo is sampled
bilinearly at their moving image positions). Loss, with the paper's weights:

    19.2 L_photo + 5 L_lan + 3 L_skin + 3e-4 (1.0 |alpha|^2 + 0.8 |beta|^2 + 1.7e-2 |gamma|^2 + 1.0
    |L|^2)

Visibility weights come from the starting geometry and stay fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.geometry.flame.fit import FlameFit, posed
from mkdata.geometry.flame.layout import corner_vertices
from mkdata.geometry.flame.model import FlameLayer, FlameModel
from mkdata.geometry.mesh import vertex_normals
from mkdata.optim import adam
from mkdata.runtime import rebalance
from mkdata.shading.sh import DC, sh_shading


@dataclass(frozen=True)
class PhotometricSettings:
    uv_size: int = 256
    iterations: int = 80
    lr: float = 0.01
    w_photo: float = 19.2
    w_landmark: float = 5.0
    w_skin: float = 3.0
    w_reg: float = 3e-4
    alpha: float = 1.0
    beta: float = 0.8
    gamma: float = 1.7e-2
    light: float = 1.0


def refine_photometric(
    model: FlameModel,
    layout,
    fit: FlameFit,
    photo: torch.Tensor,
    landmarks: np.ndarray,
    prior=None,
    settings: PhotometricSettings = PhotometricSettings(),
    layer: FlameLayer | None = None,
) -> FlameFit:
    """Refine ``fit`` against the (3, H, W) linear ``photo``; ``landmarks`` as in the landmark fit
    (``layer``: a FlameLayer of ``model`` to reuse across images)."""
    from mkdata.priors import builtin_prior
    from mkdata.uv.layout import rasterize_layout

    raster = rasterize_layout(layout, settings.uv_size)
    prior = (prior or builtin_prior(raster)).resized(settings.uv_size)
    layer = layer or FlameLayer(model)
    tri = torch.as_tensor(layout.triangles)
    vt2v = torch.as_tensor(corner_vertices(model))
    h, w = photo.shape[-2:]
    target = torch.as_tensor(np.asarray(landmarks, np.float32)[:, :2])
    size = float(target.std(0).norm())
    shape = torch.as_tensor(fit.shape).clone()[None].requires_grad_(True)
    expression = torch.as_tensor(fit.expression).clone()[None].requires_grad_(True)
    pose = torch.as_tensor(fit.pose).clone()[None].requires_grad_(True)
    log_scale = torch.tensor(np.log(fit.scale), dtype=torch.float32, requires_grad=True)
    translation = torch.as_tensor(fit.translation, dtype=torch.float32).clone().requires_grad_(True)
    gamma = torch.zeros(prior.basis.shape[0], requires_grad=True)
    gain = torch.ones(3, requires_grad=True)
    bias = torch.zeros(3, requires_grad=True)
    sh = torch.zeros(3, 9)
    sh[:, 0] = 1.0 / DC
    sh.requires_grad_(True)
    face = raster.masks["skin"].float()
    skin = raster.masks["skin_only"].float()

    def geometry():
        image, lm = posed(layer, model, shape, expression, pose, log_scale, translation)
        return image[vt2v], lm

    def sample(split):
        pos = raster.fragments.interpolate(split[:, :2], tri)  # (N, N, 2) image pixels
        grid = torch.stack([pos[..., 0] / w * 2 - 1, pos[..., 1] / h * 2 - 1], -1)
        texture = F.grid_sample(
            photo[None], grid[None], mode="bilinear", padding_mode="border", align_corners=False
        )[0]
        normals = F.normalize(
            raster.fragments.interpolate(vertex_normals(split, tri), tri), dim=-1
        ).permute(2, 0, 1)
        return texture, normals

    with torch.no_grad():
        split0, _ = geometry()
        _, normals0 = sample(split0)
        visibility = ((-normals0[2] - 0.15) / 0.5).clamp(0, 1) * face

    params = [shape, expression, pose, log_scale, translation, gamma, gain, bias, sh]
    optimiser = adam(params, settings.lr)
    for _ in range(settings.iterations):
        rebalance()
        optimiser.zero_grad()
        split, lm = geometry()
        texture, normals = sample(split)
        albedo = (prior.mean + torch.einsum("k,kchw->chw", gamma, prior.basis)) * gain[
            :, None, None
        ] + bias[:, None, None]
        render = albedo * sh_shading(normals[None], sh[None])[0]
        photo_loss = ((render - texture).abs().mean(0) * visibility).sum() / visibility.sum().clamp(
            min=1
        )
        sw = skin * visibility
        skin_loss = (
            ((albedo * sw).sum((1, 2)) / sw.sum() - (texture * sw).sum((1, 2)) / sw.sum())
            .abs()
            .mean()
        )
        landmark = ((lm - target).norm(dim=-1) / size).mean()
        reg = (
            settings.alpha * shape.pow(2).sum()
            + settings.beta * expression.pow(2).sum()
            + settings.gamma * gamma.pow(2).sum()
            + settings.light * sh[:, 1:].pow(2).sum()
        )
        loss = (
            settings.w_photo * photo_loss
            + settings.w_landmark * landmark
            + settings.w_skin * skin_loss
            + settings.w_reg * reg
        )
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        image, lm = posed(layer, model, shape, expression, pose, log_scale, translation)
        error = float((lm - target).norm(dim=-1).mean())
    return FlameFit(
        shape.detach()[0].numpy(),
        expression.detach()[0].numpy(),
        pose.detach()[0].numpy(),
        float(log_scale.detach().exp()),
        translation.detach().numpy(),
        image.numpy(),
        error,
    )
