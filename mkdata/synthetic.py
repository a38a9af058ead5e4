"""Synthetic portraits with exact ground truth of every material (for tests, training and eval).

A scene takes a real detected geometry and its photo, builds a known albedo texture in our UV
space, known SH lighting and light-stage specular, renders R = D (.) D^S + S (.) S^S with the
geometry's normals, and draws it into the photo with render-back. Running the pipeline on the
result gives estimates to compare with :class:`SceneTruth`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.geometry.face import FaceGeometry
from mkdata.render.filters import gaussian_blur2d
from mkdata.render.mesh_view import FaceView, face_view
from mkdata.render.render_back import render_back
from mkdata.shading.light_stage import LightStage, blinn_phong, icosahedron_directions
from mkdata.shading.sh import DC, sh_basis, sh_shading
from mkdata.uv.layout import UVLayout, UVRaster, rasterize_layout

#: Lambertian attenuation per SH band, in the order of :func:`mkdata.shading.sh.sh_basis`.
_BAND_ATTENUATION = torch.tensor([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth of a synthetic scene; maps are (C, N, N) in UV space, linear.

    Attributes:
        albedo: D. specular_albedo: S (3 channels, grey). normal: N (image frame).
        diffuse_shading: D^S. specular_shading: S^S (1 channel). specular: R^s = S (.) S^S.
        texture: R = D (.) D^S + R^s, what the camera sees on the face.
        sh: (3, 9) SH lighting. light_stage: the specular lights.
    """

    albedo: torch.Tensor
    specular_albedo: torch.Tensor
    normal: torch.Tensor
    diffuse_shading: torch.Tensor
    specular_shading: torch.Tensor
    specular: torch.Tensor
    texture: torch.Tensor
    sh: torch.Tensor
    light_stage: LightStage

    @property
    def light_direction(self) -> torch.Tensor:
        from mkdata.shading.sh import dominant_direction

        return dominant_direction(self.sh[None])[0]


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """A rendered portrait: ``image`` (3, H, W) linear, its geometry, view and the truth."""

    image: torch.Tensor
    geometry: FaceGeometry
    view: FaceView
    raster: UVRaster
    truth: SceneTruth
    seed: int


def directional_sh(
    direction: torch.Tensor, intensity: float, ambient: float, tint: torch.Tensor
) -> torch.Tensor:
    """(3, 9) SH coefficients of a distant light (unit ``direction`` towards it) plus ambient.

    The clamped-cosine irradiance of the light is projected on the basis of
    :func:`~mkdata.shading.sh.sh_basis`: L_k = intensity * Y_k(d) / a_l (the basis already holds
    the attenuation a_l once).
    """
    basis = sh_basis(direction.to(torch.float32)) / _BAND_ATTENUATION
    coeffs = intensity * basis
    coeffs[0] += ambient / DC
    return tint[:, None] * coeffs[None, :]


def skin_albedo(raster: UVRaster, rng: np.random.Generator) -> torch.Tensor:
    """A random but plausible linear-RGB diffuse albedo on the face texels (3, N, N).

    Base tone between light and dark skin, redder lips, darker brows and lid creases, smooth
    low-frequency variation (+-6 %) and fine texture (+-3 %).
    """
    n = raster.size
    masks = raster.masks
    t = float(rng.uniform(0.0, 1.0))
    light, dark = torch.tensor([0.62, 0.44, 0.35]), torch.tensor([0.28, 0.16, 0.11])
    base = (1 - t) * light + t * dark
    albedo = base[:, None, None].expand(3, n, n).clone()
    lips = torch.tensor([1.0, 0.62, 0.68]) * float(rng.uniform(0.85, 1.05))
    albedo[:, masks["lips"]] *= lips[:, None]
    albedo[:, masks["brows"]] *= 0.4
    albedo[:, masks["eye_surrounds"]] *= 0.92
    albedo = gaussian_blur2d(albedo[None], n / 256)[0]
    g = torch.Generator().manual_seed(int(rng.integers(0, 2**31)))
    low = gaussian_blur2d(torch.randn(1, 3, n, n, generator=g), n / 16)[0]
    low = low / low.abs().amax().clamp(min=1e-6)
    fine = gaussian_blur2d(torch.randn(1, 1, n, n, generator=g), max(n / 512, 0.5))[0]
    fine = fine / fine.abs().amax().clamp(min=1e-6)
    albedo = albedo * (1 + 0.06 * low) * (1 + 0.03 * fine)
    return (albedo.clamp(0.01, 0.95) * raster.covered).to(torch.float32)


def random_lighting(rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(3, 9) SH of a light within 50 degrees of the camera direction, and that direction."""
    theta = math.radians(float(rng.uniform(5, 50)))
    phi = float(rng.uniform(0, 2 * math.pi))
    direction = torch.tensor(
        [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), -math.cos(theta)]
    )
    tint = torch.tensor([1.0, 1.0, 1.0]) + torch.tensor(
        rng.uniform(-0.06, 0.06, 3), dtype=torch.float32
    )
    sh = directional_sh(
        direction, float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.35, 0.6)), tint
    )
    return sh, direction


def random_light_stage(rng: np.random.Generator) -> LightStage:
    """Two to four of the front lights lit, shininess 40-300."""
    base = icosahedron_directions()
    intensities = torch.zeros(20)
    front = torch.nonzero(base[:, 2] < -0.3).flatten()
    chosen = front[
        torch.tensor(rng.choice(len(front), size=int(rng.integers(2, 5)), replace=False))
    ]
    intensities[chosen] = torch.tensor(rng.uniform(0.05, 0.25, len(chosen)), dtype=torch.float32)
    shininess = torch.tensor(rng.uniform(40, 300, 20), dtype=torch.float32)
    return LightStage(base.clone(), intensities, shininess, base)


def texel_normals(view: FaceView, raster: UVRaster) -> torch.Tensor:
    """(3, N, N) unit normals of the face at each texel (image frame), 0 off the face."""
    tris = torch.as_tensor(raster.layout.triangles, device=view.vertices.device)
    n = F.normalize(raster.fragments.interpolate(view.normals, tris), dim=-1)
    return n.permute(2, 0, 1) * raster.covered


def make_scene(
    photo: torch.Tensor,
    geometry: FaceGeometry,
    layout: UVLayout,
    *,
    uv_size: int = 256,
    seed: int = 0,
    sh: torch.Tensor | None = None,
    albedo: torch.Tensor | None = None,
    subdivision: int = 0,
) -> SyntheticScene:
    """Render a synthetic portrait over ``photo`` (3, H, W) with a known albedo and lighting.

    ``sh`` and ``albedo`` fix the lighting or the albedo (e.g. one face under several lights);
    otherwise they are drawn from ``seed``.
    """
    rng = np.random.default_rng(seed)
    view = face_view(geometry, layout, subdivision=subdivision)
    raster = rasterize_layout(view.layout, uv_size)
    normal = texel_normals(view, raster)
    d = skin_albedo(raster, rng) if albedo is None else albedo
    lighting = random_lighting(rng)[0] if sh is None else sh
    stage = random_light_stage(rng)
    specular_albedo = (
        torch.full((3, uv_size, uv_size), float(rng.uniform(0.3, 0.6))) * raster.covered
    )
    shading = sh_shading(normal[None], lighting[None])[0] * raster.covered
    spec_shading = blinn_phong(
        normal[None], stage.directions[None], stage.intensities[None], stage.shininess[None]
    )[0]
    specular = specular_albedo * spec_shading
    texture = (d * shading + specular).clamp(0, 1) * raster.covered
    image = render_back(texture, view, photo).image.clamp(0, 1)
    truth = SceneTruth(
        d, specular_albedo, normal, shading, spec_shading, specular, texture, lighting, stage
    )
    return SyntheticScene(
        image=image, geometry=geometry, view=view, raster=raster, truth=truth, seed=seed
    )
