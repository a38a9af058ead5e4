"""Image -> UV unwrapping: the observed texture T_u and its per-texel visibility (paper Sec. 3.2).

Each texel of the face is mapped through its triangle and barycentric coordinates to a point on the
detected mesh, projected into the image, and sampled bilinearly. Its visibility weight is

    w = [texel on the face] * [projection inside the image] * [not hidden by the face itself]
        * smoothstep(cos_min, cos_full, cos(normal, view direction)) * [image mask says skin]

so it is 0 on surfaces facing away or occluded, falls off with foreshortening, and is 0 where the
image mask marks occluders (hair, hands, glasses) or non-skin (eyes, mouth interior).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from mkdata.render.filters import erode, smoothstep
from mkdata.render.mesh_view import FaceView
from mkdata.settings import UnwrapSettings
from mkdata.uv.layout import UVRaster


@dataclass(frozen=True)
class UVTexture:
    """Result of :func:`unwrap`.

    Attributes:
        observed: (3, N, N) float32 linear RGB T_u; 0 where the texel is off the face.
        visibility: (N, N) float32 in [0, 1].
        image_xy: (N, N, 2) float32 image position (pixels) each texel sampled.
        normal: (3, N, N) float32 unit normals in the image frame (0 off the face).
        cosine: (N, N) float32 cosine between normal and the direction to the camera.
        sampled: (N, N) bool, texels whose surface point shows in the photo (inside the image,
            unoccluded, facing the camera, on the image mask before its erosion): their T_u is
            the photo's colour there, even where a grazing angle or the mask border lowers the
            visibility. None when unknown (textures read back from files) or untrusted (the
            pipeline drops it when the image mask came from the mesh, not from a label map).
    """

    observed: torch.Tensor
    visibility: torch.Tensor
    image_xy: torch.Tensor
    normal: torch.Tensor
    cosine: torch.Tensor
    sampled: torch.Tensor | None = None


def sample_image(image: torch.Tensor, xy: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample a (C, H, W) image at (..., 2) pixel positions -> (C, ...); 0 outside the image."""
    c, h, w = image.shape
    grid = torch.stack([xy[..., 0] / w * 2 - 1, xy[..., 1] / h * 2 - 1], -1).to(image.dtype)
    flat = grid.reshape(1, 1, -1, 2)
    out = F.grid_sample(image[None], flat, mode=mode, padding_mode="zeros", align_corners=False)
    return out.reshape(c, *xy.shape[:-1])


def unwrap(
    image: torch.Tensor,
    view: FaceView,
    raster: UVRaster,
    *,
    mask: torch.Tensor | None = None,
    settings: UnwrapSettings = UnwrapSettings(),
) -> UVTexture:
    """Unwrap an image into the UV space of ``raster``.

    Args:
        image: (3, H, W) float32 linear RGB of the upright photo.
        view: the face mesh in that image (:func:`~mkdata.render.mesh_view.face_view`).
        raster: the layout of ``view`` rasterized at the texture size.
        mask: optional (H, W) float/bool image mask, 1 where the pixel shows face surface.
        settings: visibility settings.

    Returns:
        :class:`UVTexture`.
    """
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"image must be (3, H, W), got {tuple(image.shape)}")
    if tuple(image.shape[1:]) != tuple(view.image_size):
        raise ValueError(
            f"image is {tuple(image.shape[1:])}, the face view was made for {view.image_size}"
        )
    if raster.layout.n_vertices != view.layout.n_vertices:
        raise ValueError("raster and face view use different layouts (subdivision levels differ?)")
    device = image.device
    tris = torch.as_tensor(raster.layout.triangles, device=device)
    frags = raster.fragments
    covered = frags.covered
    position = frags.interpolate(view.vertices.to(device), tris)  # (N, N, 3) float64
    normal = F.normalize(frags.interpolate(view.normals.to(device), tris), dim=-1)
    xy = position[..., :2]
    observed = sample_image(image, xy) * covered

    h, w = view.image_size
    inside = (xy[..., 0] >= 0) & (xy[..., 0] < w) & (xy[..., 1] >= 0) & (xy[..., 1] < h)
    x0, y0 = view.fragments.offset
    zbuf = view.fragments.depth
    col = (torch.floor(xy[..., 0]).long() - x0).clamp(0, zbuf.shape[1] - 1)
    row = (torch.floor(xy[..., 1]).long() - y0).clamp(0, zbuf.shape[0] - 1)
    front = zbuf[row, col].to(torch.float64)
    unoccluded = position[..., 2] <= front + settings.depth_tolerance * view.face_width

    cosine = (-normal[..., 2]).to(torch.float32)
    weight = smoothstep(settings.cos_min, settings.cos_full, cosine)
    visible = covered & inside & unoccluded
    sampled = visible & (cosine > 0)
    if mask is not None:
        on_mask = mask.to(device) > 0.5
        sampled = sampled & (
            sample_image(on_mask[None].to(image.dtype), xy, mode="nearest")[0] > 0.5
        )
        radius = int(round(settings.mask_erode_px * view.face_width / 256.0))
        clean = erode(on_mask, radius).to(image.dtype)
        visible = visible & (sample_image(clean[None], xy, mode="nearest")[0] > 0.5)
    visibility = weight * visible
    return UVTexture(
        observed=observed.to(torch.float32),
        visibility=visibility.to(torch.float32),
        image_xy=xy.to(torch.float32),
        normal=(normal.permute(2, 0, 1) * covered).to(torch.float32),
        cosine=cosine * covered,
        sampled=sampled,
    )
