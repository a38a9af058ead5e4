"""A detected face seen in its image: the mesh in the image frame, rasterized once and reused.

:class:`FaceView` ties one :class:`~mkdata.geometry.face.FaceGeometry` to one
:class:`~mkdata.uv.layout.UVLayout` (optionally Loop-subdivided for smoother normals) and
holds the image-space :class:`~mkdata.render.rasterize.Fragments` of the face, computed in a
window around the face so that large photos cost no more than small ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mkdata.geometry.face import FaceGeometry
from mkdata.geometry.mesh import loop_subdivide, subdivision_topology, vertex_normals
from mkdata.render.rasterize import Fragments, rasterize
from mkdata.uv.layout import UVLayout


@dataclass(frozen=True, eq=False)
class FaceView:
    """The face mesh of one image.

    Attributes:
        layout: the (possibly subdivided) layout whose triangles the mesh uses.
        vertices: (V, 3) float64 image-frame positions (pixels; z away from the camera).
        normals: (V, 3) float32 unit normals in the image frame (out of the face).
        fragments: image-space rasterization inside ``fragments.offset`` window.
        image_size: (H, W).
    """

    layout: UVLayout
    vertices: torch.Tensor
    normals: torch.Tensor
    fragments: Fragments
    image_size: tuple[int, int]

    @property
    def triangles(self) -> torch.Tensor:
        return torch.as_tensor(self.layout.triangles, device=self.vertices.device)

    @property
    def face_width(self) -> float:
        return float(self.vertices[:, 0].max() - self.vertices[:, 0].min())

    def full_size(self, window: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
        """Paste a (..., h, w) window map into a (..., H, W) image-sized tensor."""
        h, w = self.image_size
        x0, y0 = self.fragments.offset
        out = torch.full((*window.shape[:-2], h, w), fill, dtype=window.dtype, device=window.device)
        hh, ww = window.shape[-2:]
        out[..., y0 : y0 + hh, x0 : x0 + ww] = window
        return out


def face_view(
    geometry: FaceGeometry, layout: UVLayout, *, subdivision: int = 0, device="cpu"
) -> FaceView:
    """Build the image-space view of a detected face.

    Args:
        geometry: detected face (image frame).
        layout: the UV layout (its triangles are used with the detected vertices).
        subdivision: Loop levels for the normals; positions are midpoint-subdivided so that the
            surface still passes exactly through the detected landmarks.
        device: torch device.
    """
    verts = np.asarray(geometry.vertices[: layout.n_vertices], dtype=np.float64)
    tris = np.asarray(layout.triangles)
    if subdivision > 0:
        loop_verts, _ = loop_subdivide(verts, tris, subdivision)
        fine = layout.subdivided(subdivision)
        lin = verts
        base_tris, n = tris, len(verts)
        for _ in range(subdivision):
            topo = subdivision_topology(base_tris, n)
            lin = topo.midpoints(lin)
            base_tris, n = topo.triangles, len(lin)
        layout, verts = fine, lin
        normal_source = torch.from_numpy(loop_verts)
    else:
        normal_source = torch.from_numpy(verts)
    t = torch.as_tensor(layout.triangles, dtype=torch.int64)
    normals = vertex_normals(normal_source, t).to(torch.float32)
    v = torch.as_tensor(verts, dtype=torch.float64, device=device)
    h, w = geometry.image_size
    x0 = int(np.clip(np.floor(verts[:, 0].min()) - 2, 0, w))
    y0 = int(np.clip(np.floor(verts[:, 1].min()) - 2, 0, h))
    x1 = int(np.clip(np.ceil(verts[:, 0].max()) + 2, 0, w))
    y1 = int(np.clip(np.ceil(verts[:, 1].max()) + 2, 0, h))
    frags = rasterize(
        v[:, :2], t.to(device), max(y1 - y0, 1), max(x1 - x0, 1), depth=v[:, 2], offset=(x0, y0)
    )
    return FaceView(
        layout=layout, vertices=v, normals=normals.to(device), fragments=frags, image_size=(h, w)
    )
