"""A z-buffered triangle rasterizer in plain torch (CPU and CUDA, no compiled extension).

Pixel convention: pixel (row i, column j) has its centre at (x, y) = (j + 0.5, i + 0.5); a pixel is
covered by a triangle when its centre lies inside it (edges included, so shared edges leave no
gaps). Depth is interpolated linearly in screen space, which is exact for the weak-perspective
(orthographic) projections used here; the smallest depth wins.

The rasterizer enumerates, per triangle, the pixel centres of its bounding box, in chunks that
bound memory, and resolves visibility with one ``scatter_reduce(amin)`` on an int64 key packing the
quantised depth with the triangle id, so the result is deterministic on every device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

_DEPTH_BITS = 40
_ID_BITS = 22  # up to 4M triangles


@dataclass(frozen=True)
class Fragments:
    """Per-pixel rasterization result.

    Attributes:
        triangle_id: (H, W) int64 id of the visible triangle, -1 where no triangle covers the pixel.
        barycentric: (H, W, 3) float32 barycentric coordinates of the pixel centre in that
            triangle (weights of its vertices 0, 1, 2); 0 where uncovered.
        depth: (H, W) float32 interpolated depth, +inf where uncovered.
        offset: (x0, y0) of the window in the full image: pixel (i, j) of these maps is pixel
            (y0 + i, x0 + j) of the image.
    """

    triangle_id: torch.Tensor
    barycentric: torch.Tensor
    depth: torch.Tensor
    offset: tuple[int, int] = (0, 0)

    @property
    def covered(self) -> torch.Tensor:
        """(H, W) bool mask of covered pixels."""
        return self.triangle_id >= 0

    def interpolate(self, values: torch.Tensor, triangles: torch.Tensor) -> torch.Tensor:
        """Interpolate per-vertex ``values`` (V, C) at every pixel -> (H, W, C), 0 where
        uncovered."""
        tid = self.triangle_id.clamp(min=0)
        corner = values[triangles[tid]]  # (H, W, 3, C)
        out = (corner * self.barycentric[..., None].to(values.dtype)).sum(-2)
        return out * self.covered[..., None].to(values.dtype)


def _barycentric_setup(tri: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per triangle: inverse of the 2x2 edge matrix and the first vertex. tri: (F, 3, 2)."""
    a = tri[:, 0]
    m = torch.stack([tri[:, 1] - a, tri[:, 2] - a], dim=2)  # (F, 2, 2): columns e1, e2
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    safe = torch.where(det.abs() > 1e-12, det, torch.ones_like(det))
    inv = (
        torch.stack(
            [torch.stack([m[:, 1, 1], -m[:, 0, 1]], 1), torch.stack([-m[:, 1, 0], m[:, 0, 0]], 1)],
            1,
        )
        / safe[:, None, None]
    )
    inv = torch.where((det.abs() > 1e-12)[:, None, None], inv, torch.full_like(inv, float("nan")))
    return inv, a


def rasterize(
    vertices: torch.Tensor,
    triangles: torch.Tensor,
    height: int,
    width: int,
    *,
    depth: torch.Tensor | None = None,
    offset: tuple[int, int] = (0, 0),
    max_candidates: int = 4_000_000,
) -> Fragments:
    """Rasterize a triangle mesh.

    Args:
        vertices: (V, 2) screen positions in pixels of the full image (x right, y down).
        triangles: (F, 3) int64 vertex ids (either winding; back faces are not culled).
        height: rows of the window to rasterize.
        width: columns of the window to rasterize.
        depth: (V,) per-vertex depth (smaller is closer); all zero when None (UV space).
        offset: (x0, y0) of the window in the full image.
        max_candidates: (triangle, pixel) pairs per chunk, bounding peak memory.

    Returns:
        :class:`Fragments` of shape (height, width).
    """
    if vertices.ndim != 2 or vertices.shape[1] != 2:
        raise ValueError(f"vertices must be (V, 2), got {tuple(vertices.shape)}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must be (F, 3), got {tuple(triangles.shape)}")
    device = vertices.device
    verts = vertices.to(torch.float64) - torch.tensor(offset, dtype=torch.float64, device=device)
    tris = triangles.to(device=device, dtype=torch.int64)
    z = (
        torch.zeros(len(verts), dtype=torch.float64, device=device)
        if depth is None
        else depth.to(device, torch.float64)
    )
    tri_xy = verts[tris]  # (F, 3, 2)
    tri_z = z[tris]
    z_lo, z_hi = z.min(), z.max()
    z_scale = ((1 << _DEPTH_BITS) - 1) / torch.clamp(z_hi - z_lo, min=1e-12)

    lo = torch.ceil(tri_xy.amin(1) - 0.5).clamp(min=0)
    hi = torch.floor(tri_xy.amax(1) - 0.5)
    hi = torch.minimum(hi, torch.tensor([width - 1, height - 1], dtype=hi.dtype, device=device))
    span = (hi - lo + 1).clamp(min=0).to(torch.int64)  # (F, 2): columns, rows
    count = span[:, 0] * span[:, 1]
    inv, origin = _barycentric_setup(tri_xy)

    key = torch.full(
        (height * width,), torch.iinfo(torch.int64).max, dtype=torch.int64, device=device
    )
    order = torch.nonzero(count > 0).flatten()
    cum = torch.cumsum(count[order], 0)
    start = 0
    while start < len(order):
        # a chunk of triangles whose candidates fit the budget (at least one triangle)
        base = cum[start - 1] if start > 0 else torch.tensor(0, device=device)
        stop = int(torch.searchsorted(cum, base + max_candidates, right=True))
        stop = max(stop, start + 1)
        ids = order[start:stop]
        _rasterize_chunk(ids, count, span, lo, inv, origin, tri_z, z_lo, z_scale, width, key)
        start = stop

    empty = key == torch.iinfo(torch.int64).max
    tid = torch.where(empty, torch.full_like(key, -1), key & ((1 << _ID_BITS) - 1)).view(
        height, width
    )
    bary, pix_depth = _pixel_barycentrics(tid, inv, origin, tri_z)
    return Fragments(triangle_id=tid, barycentric=bary, depth=pix_depth, offset=offset)


def _rasterize_chunk(ids, count, span, lo, inv, origin, tri_z, z_lo, z_scale, width, key) -> None:
    n = count[ids]
    tri = torch.repeat_interleave(ids, n)
    first = torch.repeat_interleave(torch.cumsum(n, 0) - n, n)
    local = torch.arange(len(tri), device=ids.device) - first
    cols = span[tri, 0]
    x = lo[tri, 0] + (local % cols).to(lo.dtype)
    y = lo[tri, 1] + (local // cols).to(lo.dtype)
    rel = torch.stack([x + 0.5, y + 0.5], 1) - origin[tri]
    uv = (inv[tri] @ rel[:, :, None])[:, :, 0]  # weights of vertices 1 and 2
    b0 = 1.0 - uv[:, 0] - uv[:, 1]
    eps = -1e-9
    inside = (uv[:, 0] >= eps) & (uv[:, 1] >= eps) & (b0 >= eps)
    if not bool(inside.any()):
        return
    tri, x, y, uv, b0 = tri[inside], x[inside], y[inside], uv[inside], b0[inside]
    zi = b0 * tri_z[tri, 0] + uv[:, 0] * tri_z[tri, 1] + uv[:, 1] * tri_z[tri, 2]
    zq = ((zi - z_lo) * z_scale).round().to(torch.int64).clamp(0, (1 << _DEPTH_BITS) - 1)
    packed = (zq << _ID_BITS) | tri
    pixel = y.to(torch.int64) * width + x.to(torch.int64)
    key.scatter_reduce_(0, pixel, packed, reduce="amin")


def _pixel_barycentrics(tid, inv, origin, tri_z):
    h, w = tid.shape
    device = tid.device
    covered = tid >= 0
    bary = torch.zeros((h, w, 3), dtype=torch.float32, device=device)
    depth = torch.full((h, w), float("inf"), dtype=torch.float32, device=device)
    if not bool(covered.any()):
        return bary, depth
    ii, jj = torch.nonzero(covered, as_tuple=True)
    t = tid[ii, jj]
    rel = torch.stack([jj.to(torch.float64) + 0.5, ii.to(torch.float64) + 0.5], 1) - origin[t]
    uv = (inv[t] @ rel[:, :, None])[:, :, 0]
    b = torch.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1).clamp(0.0, 1.0)
    b = b / b.sum(1, keepdim=True)
    bary[ii, jj] = b.to(torch.float32)
    depth[ii, jj] = (b * tri_z[t]).sum(1).to(torch.float32)
    return bary, depth


def rasterize_reference(
    vertices: torch.Tensor,
    triangles: torch.Tensor,
    height: int,
    width: int,
    depth: torch.Tensor | None = None,
) -> torch.Tensor:
    """Slow, obviously correct per-pixel loop; returns the (H, W) triangle-id map. For tests."""
    import numpy as np

    v = vertices.double().cpu().numpy()
    z = np.zeros(len(v)) if depth is None else depth.double().cpu().numpy()
    out = np.full((height, width), -1, dtype=np.int64)
    best = np.full((height, width), np.inf)
    for f, (a, b, c) in enumerate(triangles.cpu().numpy()):
        m = np.array([v[b] - v[a], v[c] - v[a]]).T
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        minv = np.linalg.inv(m)
        for i in range(height):
            for j in range(width):
                w1, w2 = minv @ (np.array([j + 0.5, i + 0.5]) - v[a])
                w0 = 1 - w1 - w2
                if min(w0, w1, w2) >= -1e-9:
                    d = w0 * z[a] + w1 * z[b] + w2 * z[c]
                    if d < best[i, j] - 1e-9 or (abs(d - best[i, j]) <= 1e-9 and f < out[i, j]):
                        best[i, j], out[i, j] = d, f
    return torch.from_numpy(out)
