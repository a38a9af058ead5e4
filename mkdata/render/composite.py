"""Compositing an edit of a face texture into its photo.

An edit changes the texture T (the reconstruction D (.) S + R^s of the decomposition) into T'.
Pasting a render of T' over the photo would also paste the render's own error (nostrils,
hairline, glasses, texels seen at a slant) onto every pixel of the face, edited or not. The modes
of :func:`composite_edit` apply only the change the edit makes:

- ``"delta"``: I' = I + a (render(T') - render(T)), linear RGB. A texel the edit leaves alone adds
  exactly zero, so its pixels keep the photo's values to the last bit. It is the right model of a
  layer painted over the skin: I = (1 - o) I_bare + o S M is linear in the layer.
- ``"ratio"``: I' = I (.) render(T') / render(T), clamped to [0, 4]. The right model of a change
  of the light: the photo's pixel is its reflectance times its shading, so a new shading scales
  it, whatever the texture missed of the reflectance (pores, wrinkles, brow and lash hair, a
  glasses frame). It is exact where T is right up to such a factor; delta there adds the skin's
  change onto a dark frame or brow and tints it. It divides by the render, so it amplifies
  noise in dark pixels (nostrils, shadows) and would scale a highlight with a makeup's albedo:
  not for makeup.
- ``"render"``: I' = a render(T') + (1 - a) I, the full re-render.
- ``"auto"`` (the default of the commands): an edit of the makeup by ``delta``, a change of the
  light by ``ratio``; an edit that does both applies the makeup's change under the photo's light
  first, then the light's (:func:`composite_steps`, :func:`mkdata.apps.edit.edit_makeup`). For a
  single change :func:`composite_edit` takes ``"auto"`` as ``"delta"``.

``a`` is the soft face mask of :func:`~mkdata.render.render_back.soft_face_alpha`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mkdata.errors import ConfigError
from mkdata.render.mesh_view import FaceView
from mkdata.render.render_back import bleed, render_back, soft_face_alpha, texture_at_pixels

COMPOSITE_MODES = ("auto", "delta", "ratio", "render")
#: ratio mode: the render of the unedited texture below this counts as black (no change applied)
RATIO_FLOOR = 1e-3
RATIO_MAX = 4.0


@dataclass(frozen=True, eq=False)
class Composite:
    """Attributes:
    image: (C, H, W) the edited photo (linear RGB).
    changed: (H, W) bool, the pixels whose value differs from the photo's.
    """

    image: torch.Tensor
    changed: torch.Tensor


def composite_edit(
    photo: torch.Tensor,
    edited: torch.Tensor,
    original: torch.Tensor,
    view: FaceView,
    *,
    mode: str = "delta",
    feather: float = 0.01,
) -> Composite:
    """Apply the change from ``original`` to ``edited`` (two (C, N, N) textures in the UV space
    of ``view.layout``) to the (C, H, W) linear ``photo`` (see the module docstring)."""
    if mode not in COMPOSITE_MODES:
        raise ConfigError(f"--composite must be one of {', '.join(COMPOSITE_MODES)}, got {mode!r}")
    mode = "delta" if mode == "auto" else mode
    edited, original = edited.clamp(0, 1), original.clamp(0, 1)
    if mode == "render":
        rendered = render_back(edited, view, photo, feather=feather)
        changed = (rendered.image != photo).any(0)
        return Composite(torch.where(changed[None], rendered.image, photo), changed)
    new, covered = texture_at_pixels(edited, view)
    old, _ = texture_at_pixels(original, view)
    cover = covered.to(photo.dtype)
    alpha, radius = soft_face_alpha(cover, view, feather)
    if mode == "delta":
        change = view.full_size(bleed((new - old) * cover, cover, radius=radius))
        image = photo + view.full_size(alpha) * change
    else:
        ratio = torch.where(
            old > RATIO_FLOOR, new / old.clamp(min=RATIO_FLOOR), torch.ones_like(new)
        )
        ratio = torch.where(new == old, torch.ones_like(new), ratio).clamp(0, RATIO_MAX)
        gain = view.full_size(bleed((ratio - 1) * cover, cover, radius=radius))
        image = photo * (1 + view.full_size(alpha) * gain)
    image = image.clamp(0, 1)
    changed = (image != photo).any(0)
    return Composite(torch.where(changed[None], image, photo), changed)


def composite_steps(
    photo: torch.Tensor,
    steps: list[tuple[torch.Tensor, torch.Tensor, str]],
    view: FaceView,
    *,
    feather: float = 0.01,
) -> Composite:
    """Apply several changes one after the other: ``steps`` is a list of (edited, original, mode),
    each step composited into the photo the step before it made. ``changed`` is against the
    input ``photo``."""
    image = photo
    for edited, original, mode in steps:
        image = composite_edit(image, edited, original, view, mode=mode, feather=feather).image
    changed = (image != photo).any(0)
    return Composite(torch.where(changed[None], image, photo), changed)
