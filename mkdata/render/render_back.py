"""UV -> image render-back: textures drawn onto the detected face and composited over the photo."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from mkdata.render.filters import gaussian_blur2d
from mkdata.render.mesh_view import FaceView
from mkdata.render.unwrap import sample_image


@dataclass(frozen=True)
class Rendered:
    """Result of :func:`render_back`.

    Attributes:
        image: (C, H, W) the composite over the background (the photo).
        render: (C, H, W) the texture drawn on the face, 0 off the face.
        alpha: (H, W) soft coverage used for compositing, in [0, 1].
    """

    image: torch.Tensor
    render: torch.Tensor
    alpha: torch.Tensor


def texture_at_pixels(
    texture: torch.Tensor, view: FaceView, mode: str = "bilinear"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Look up a (C, N, N) texture at every covered pixel of the face window.

    Returns the (C, h, w) window of values and its (h, w) coverage mask.
    """
    frags = view.fragments
    uv = torch.as_tensor(view.layout.uv, device=texture.device, dtype=torch.float64)
    tris = torch.as_tensor(view.layout.triangles, device=texture.device)
    pix_uv = frags.interpolate(uv, tris)  # (h, w, 2)
    n = texture.shape[-1]
    texel = torch.stack([pix_uv[..., 0] * n, (1 - pix_uv[..., 1]) * n], -1)
    return sample_image(texture, texel, mode=mode) * frags.covered, frags.covered


def bleed(values: torch.Tensor, cover: torch.Tensor, radius: int = 2) -> torch.Tensor:
    """Extend (C, h, w) ``values`` valid where ``cover`` (h, w) is 1 outwards by ``radius`` pixels.

    Uncovered pixels near the coverage take the normalised average of the covered pixels around
    them, in repeated 3x3 box steps, so bilinear lookups at the silhouette see face colours. Each
    step reaches one ring of pixels further; only that ring is computed (its 3x3 sums accumulated
    in row-major order, which gives a zero-padded 3x3 box convolution's values bit for bit on the
    CPU), so the cost follows the silhouette's length, not the window's area: the radius grows
    with the face (2 sigma of the soft edge), and a face 1,800 px wide bleeds 37 pixels.
    """
    c, h, w = values.shape
    out = F.pad(values * cover, (1, 1, 1, 1))  # a zero border: the convolution's padding
    weight = F.pad(cover, (1, 1, 1, 1))
    inside = torch.zeros(h + 2, w + 2, dtype=torch.bool, device=values.device)
    inside[1:-1, 1:-1] = True
    offsets = torch.tensor(
        [dy * (w + 2) + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1)], device=values.device
    )
    flat_out, flat_weight, flat_inside = out.view(c, -1), weight.view(-1), inside.view(-1)
    occupied = weight > 0
    near = F.max_pool2d(occupied[None, None].to(values.dtype), 3, stride=1, padding=1)[0, 0] > 0
    ring = torch.nonzero((near & ~occupied & inside).view(-1)).squeeze(1)
    for step in range(radius):
        if ring.numel() == 0:
            break
        neighbours = ring[:, None] + offsets[None, :]  # (R, 9) flat indices
        total = flat_weight.new_zeros(len(ring))
        acc = flat_out.new_zeros(c, len(ring))
        for k in range(9):  # in the convolution's order
            total = total + flat_weight[neighbours[:, k]]
            acc = acc + flat_out[:, neighbours[:, k]]
        flat_out[:, ring] = acc / total.clamp(min=1e-12)
        flat_weight[ring] = 1.0
        if step + 1 < radius:
            candidates = torch.unique(neighbours.reshape(-1))
            ring = candidates[(flat_weight[candidates] == 0) & flat_inside[candidates]]
    return out[:, 1:-1, 1:-1]


def soft_face_alpha(
    cover: torch.Tensor, view: FaceView, feather: float = 0.01
) -> tuple[torch.Tensor, int]:
    """The soft compositing mask of the face.

    Args:
        cover: (h, w) hard coverage of the face window, 0 or 1.
        view: the face in the image.
        feather: width of the soft edge as a fraction of the face width.

    Returns:
        The (h, w) soft alpha in [0, 1] and the radius (pixels) by which values must be bled
        outwards so that the outer half of the edge has face values to show.
    """
    sigma = max(0.5, feather * view.face_width)
    soft = gaussian_blur2d(cover[None, None], sigma)[0, 0]
    # the soft edge straddles the mesh boundary: alpha is 0.5 on it and reaches 1 about
    # 0.7 sigma inside
    return ((soft - 0.25) / 0.5).clamp(0, 1), max(2, int(2 * sigma + 1))


def render_back(
    texture: torch.Tensor,
    view: FaceView,
    background: torch.Tensor | None = None,
    *,
    texture_mask: torch.Tensor | None = None,
    feather: float = 0.01,
) -> Rendered:
    """Render a UV texture onto the face and composite it over ``background`` with a soft edge.

    Args:
        texture: (C, N, N) texture in the UV space of ``view.layout`` (linear values).
        view: the face in the image.
        background: (C, H, W) photo to composite over; zeros when None.
        texture_mask: optional (N, N) texel validity; pixels whose texel is invalid keep the
            background.
        feather: width of the soft edge as a fraction of the face width.

    Returns:
        :class:`Rendered` at the image's full resolution.
    """
    values, covered = texture_at_pixels(texture, view)
    cover = covered.to(texture.dtype)
    if texture_mask is not None:
        valid, _ = texture_at_pixels(texture_mask[None].to(texture.dtype), view, mode="nearest")
        cover = cover * (valid[0] > 0.5)
    alpha_window, radius = soft_face_alpha(cover, view, feather)
    render = view.full_size(bleed(values * cover, cover, radius=radius))
    alpha = view.full_size(alpha_window)
    if background is None:
        background = torch.zeros_like(render)
    image = alpha * render + (1 - alpha) * background
    return Rendered(image=image, render=render, alpha=alpha)
