"""Makeup editing with the illumination kept (paper Sec. 6.2): interpolation and removal
A_sigma = clamp(A + sigma, 0, 1), scaling of the makeup opacity, blending between two makeups,
and relighting by replacing the SH lighting of the diffuse shading."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mkdata.apps.portrait import DecomposedPortrait, sample_version_folder
from mkdata.errors import ConfigError, check_number
from mkdata.shading.sh import sh_shading


def light_presets() -> dict[str, torch.Tensor]:
    """Named SH lightings: a key light from one side plus ambient, white (see
    :func:`load_lighting` for the colour and level they take on a portrait)."""
    from mkdata.synthetic import directional_sh

    white = torch.ones(3)

    def light(x, y, z, intensity=0.8, ambient=0.35):
        d = torch.tensor([x, y, z], dtype=torch.float32)
        return directional_sh(d / d.norm(), intensity, ambient, white)

    return {
        "front": light(0.0, 0.0, -1.0),
        "left": light(-0.8, -0.1, -0.6),
        "right": light(0.8, -0.1, -0.6),
        "top": light(0.0, -0.85, -0.5),
        "ambient": light(0.0, 0.0, -1.0, intensity=0.0, ambient=0.95),
    }


def relit_shading(portrait: DecomposedPortrait, sh: torch.Tensor) -> torch.Tensor:
    """(3, N, N) diffuse shading of the portrait's refined normals under the (3, 9) SH ``sh``,
    0 off the face."""
    normal = portrait.layer("normal")
    return sh_shading(normal[None], sh[None])[0].clamp(min=0) * portrait.raster.covered.float()


def matched_lighting(portrait: DecomposedPortrait, sh: torch.Tensor) -> torch.Tensor:
    """(3, 9) ``sh`` scaled per colour channel so that the mean diffuse shading it gives over the
    face equals the portrait's own: the light's shape and direction change, the photo's white
    balance and exposure stay (the hair, neck and background, which a relight leaves alone,
    keep matching the face)."""
    face = portrait.raster.covered
    own = portrait.layer("diffuse_shading")[:, face].mean(1)
    new = relit_shading(portrait, sh)[:, face].mean(1)
    if not bool((new > 1e-6).all()) or not bool((own > 0).all()):
        return sh
    return sh * (own / new)[:, None]


#: largest |value| of an SH lighting file (a refined lighting.json's are about 0.1-3)
MAX_SH_VALUE = 1000.0


def load_lighting(spec: str, like: DecomposedPortrait | None = None) -> torch.Tensor:
    """(3, 9) SH from a preset name, a JSON file (a lighting.json's ``sh_refined``, or a bare
    3x9 list) or the folder of a run (its lighting.json). With ``like``, a preset takes that
    portrait's light colour and level (:func:`matched_lighting`); a file is always used as it
    is."""
    presets = light_presets()
    if spec in presets:
        return presets[spec] if like is None else matched_lighting(like, presets[spec])
    path = sample_version_folder(Path(spec))  # a dataset's sample: its build's folder
    if path.is_dir() and (path / "lighting.json").is_file():
        path = path / "lighting.json"  # a run's folder: the lighting it recovered
    if not path.is_file():
        raise ConfigError(
            f"no lighting {spec!r}: use a preset ({', '.join(presets)}), a JSON file or the "
            "folder of a run"
        )
    try:
        data = json.loads(path.read_text())
        values = data.get("sh_refined", data.get("sh")) if isinstance(data, dict) else data
        sh = torch.tensor(values, dtype=torch.float32).reshape(3, 9)
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ConfigError(f"not an SH lighting (3 x 9 values) ({exc})", path) from exc
    # NaN, infinity or a value float32 shading overflows on would write NaN or infinite pixels
    if not bool(torch.isfinite(sh).all()) or float(sh.abs().max()) > MAX_SH_VALUE:
        raise ConfigError(
            f"an SH lighting's 27 values must be finite and within ±{MAX_SH_VALUE:g}", path
        )
    return sh


@dataclass(frozen=True, eq=False)
class EditResult:
    """An edited portrait: the edited UV layers and the photo with the edit.

    Attributes:
        albedo, alpha, makeup, diffuse_shading: the edited layers (C, N, N).
        texture: the edited reconstruction T' = D' (.) S' + R^s.
        image: (H, W, 3) linear photo with the edit (see ``composite``).
        changed: (H, W) bool, the pixels that differ from the photo.
        composite: how the edit was put into the photo (:mod:`mkdata.render.composite`).
    """

    albedo: torch.Tensor
    alpha: torch.Tensor
    makeup: torch.Tensor
    diffuse_shading: torch.Tensor
    texture: torch.Tensor
    image: np.ndarray
    changed: np.ndarray
    composite: str = "auto"


#: most frames of a removal sequence (one strip of the face at each sigma)
MAX_SEQUENCE_STEPS = 64


def check_edit(
    *, sigma: float = 0.0, scale: float = 1.0, t: float = 0.5, sequence: int = 0
) -> None:
    """A one-line ``ConfigError`` for edit amounts out of range (before any work): ``sigma`` any
    finite number, ``scale`` finite and >= 0, ``t`` in [0, 1], ``sequence`` 0 (none) or 2 to
    :data:`MAX_SEQUENCE_STEPS` frames."""
    check_number("--sigma", sigma)
    check_number("--scale", scale, at_least=0)
    check_number("--t", t, at_least=0, at_most=1)
    if sequence:
        check_number("--sequence", sequence, at_least=2, at_most=MAX_SEQUENCE_STEPS)


def _layers(
    portrait: DecomposedPortrait,
    *,
    sigma: float = 0.0,
    scale: float = 1.0,
    lerp: DecomposedPortrait | None = None,
    t: float = 0.5,
    relight: torch.Tensor | None = None,
):
    """(albedo, alpha, makeup, shading, texture) of an edit; the neutral arguments give the
    unedited reconstruction through the same arithmetic, bit for bit."""
    check_edit(sigma=sigma, scale=scale, t=t)
    bare, makeup, alpha = portrait.layer("bare"), portrait.layer("makeup"), portrait.layer("alpha")
    if lerp is not None:
        if portrait.attributes.get("mkdata:uv_layout") != lerp.attributes.get("mkdata:uv_layout"):
            raise ConfigError("the two portraits are in different UV spaces")
        from mkdata.apps.transfer import makeup_of

        # another preset's texture size: resampled, as transfer does
        other = makeup_of(lerp).resized(alpha.shape[-1])
        other_m, other_a = other.makeup, other.alpha
        cover = (1 - t) * (1 - alpha) + t * (1 - other_a)
        premult = (1 - t) * (1 - alpha) * makeup + t * (1 - other_a) * other_m
        makeup = torch.where(cover > 1e-4, premult / cover.clamp(min=1e-4), makeup)
        alpha = 1 - cover
    alpha = (1 - (1 - alpha) * scale).clamp(0, 1)
    alpha = (alpha + sigma).clamp(0, 1)
    albedo = alpha * bare + (1 - alpha) * makeup
    shading = portrait.layer("diffuse_shading")
    if relight is not None:
        shading = relit_shading(portrait, relight)
    texture = albedo * shading + portrait.layer("specular")
    return albedo, alpha, makeup, shading, texture


def edit_makeup(
    portrait: DecomposedPortrait,
    *,
    sigma: float = 0.0,
    scale: float = 1.0,
    lerp: DecomposedPortrait | None = None,
    t: float = 0.5,
    relight: torch.Tensor | None = None,
    composite: str = "auto",
) -> EditResult:
    """Edit a decomposed portrait; every other layer (bare skin, normals, specular) is kept.

    Args:
        sigma: A_sigma = clamp(A + sigma, 0, 1): 1 removes the makeup, negative values
            strengthen it.
        scale: makeup opacity scale, 1 - A' = scale (1 - A).
        lerp: another portrait whose makeup to blend towards, by ``t`` in [0, 1] (premultiplied).
        relight: (3, 9) SH lighting that replaces the portrait's in the diffuse shading.
        composite: ``auto`` (the makeup's change added to the photo, the light's change
            multiplied into it: the difference and the ratio of two renders), ``delta`` (every
            change as a difference), ``ratio`` (every change as a ratio) or ``render`` (the full
            re-render pasted over the photo); :mod:`mkdata.render.composite`.
    """
    albedo, alpha, makeup, shading, texture = _layers(
        portrait, sigma=sigma, scale=scale, lerp=lerp, t=t, relight=relight
    )
    original = _layers(portrait)[-1]
    if composite == "auto" and relight is not None:
        # the makeup's change under the photo's own light, then the light's change over it
        unlit = albedo * portrait.layer("diffuse_shading") + portrait.layer("specular")
        steps = [(unlit, original, "delta"), (texture, unlit, "ratio")]
    else:
        steps = [(texture, original, composite)]
    image, changed = portrait.composite_steps(steps)
    return EditResult(albedo, alpha, makeup, shading, texture, image, changed, composite)


def removal_sequence(
    portrait: DecomposedPortrait, steps: int = 5, composite: str = "auto"
) -> list[tuple[float, np.ndarray]]:
    """The portrait at sigma = 0, 1/(steps-1), ..., 1 (the paper's removal figure); ``steps``
    from 2 to :data:`MAX_SEQUENCE_STEPS`."""
    check_number("--sequence", steps, at_least=2, at_most=MAX_SEQUENCE_STEPS)
    out = []
    for i in range(steps):
        sigma = i / (steps - 1)
        out.append((sigma, edit_makeup(portrait, sigma=sigma, composite=composite).image))
    return out
