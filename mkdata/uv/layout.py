"""UV layouts of the MediaPipe topology: the built-in `mp468-v1` and user OBJ files.

A :class:`UVLayout` holds a canonical 3D face, its triangles, per-vertex UVs in [0, 1]^2 (u right,
v up, as in OBJ; texture row 0 is v = 1), the left/right mirror permutation of the vertices, a
semantic region per triangle and the vertex loops bounding the eye and mouth holes.
:func:`rasterize_layout` turns it into texel-space data at a given texture size.
"""

from __future__ import annotations

import contextlib
import functools
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np
import torch

from mkdata.errors import LayoutError
from mkdata.geometry.mesh import subdivision_topology
from mkdata.render.rasterize import Fragments, rasterize
from mkdata.uv.regions import HOLES, MIRROR_REGIONS, REGION_CODES, UNION_REGIONS

DEFAULT_LAYOUT = "mp468-v1"
SUPPORTED_UV_SIZES = (128, 256, 512, 1024)


@dataclass(frozen=True, eq=False)
class UVLayout:
    """A UV layout.

    Attributes:
        name: identifier stored with every texture ("mp468-v1", or "obj:<file name>").
        vertices: (V, 3) float32 canonical face (X subject's left, Y up, Z to the viewer).
        triangles: (F, 3) int64, counter-clockwise seen from outside the face.
        uv: (V, 2) float64 texture coordinates in [0, 1].
        mirror: (V,) int64 vertex of the mirror-symmetric side (itself on the midline).
        triangle_region: (F,) int64 region code (:data:`mkdata.uv.regions.REGION_CODES`).
        holes: vertex loops of the eye and mouth holes, keyed by :data:`~mkdata.uv.regions.HOLES`.
        meta: generator metadata (sources, density statistics, ...).
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    mirror: np.ndarray
    triangle_region: np.ndarray
    holes: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    meta: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    def __reduce__(self):
        # a layout travels to build workers inside their task; mappingproxy does not pickle
        return _rebuild_layout, (
            self.name,
            self.vertices,
            self.triangles,
            self.uv,
            self.mirror,
            self.triangle_region,
            dict(self.holes),
            dict(self.meta),
        )

    def texel_positions(self, size: int) -> np.ndarray:
        """(V, 2) vertex positions in texel units of a size x size texture (x right, y down)."""
        return np.stack([self.uv[:, 0] * size, (1.0 - self.uv[:, 1]) * size], axis=1)

    def subdivided(self, levels: int) -> UVLayout:
        """Midpoint-subdivided copy (same texel domain, 4^levels triangles; see Loop normals)."""
        layout = self
        for _ in range(levels):
            topo = subdivision_topology(layout.triangles, layout.n_vertices)
            edge_index = {tuple(e): i for i, e in enumerate(topo.edges)}
            mirrored = np.sort(layout.mirror[topo.edges], axis=1)
            edge_mirror = np.array([edge_index.get(tuple(e), -1) for e in mirrored])
            edge_mirror = np.where(edge_mirror >= 0, edge_mirror + layout.n_vertices, -1)
            layout = UVLayout(
                name=layout.name,
                vertices=topo.midpoints(layout.vertices.astype(np.float64)).astype(np.float32),
                triangles=topo.triangles,
                uv=topo.midpoints(layout.uv),
                mirror=np.concatenate([layout.mirror, edge_mirror]),
                triangle_region=np.repeat(layout.triangle_region, 4),
                holes=layout.holes,
                meta=MappingProxyType({**layout.meta, "subdivision_levels": levels}),
            )
        return layout


def _rebuild_layout(
    name, vertices, triangles, uv, mirror, triangle_region, holes, meta
) -> UVLayout:
    return UVLayout(
        name,
        vertices,
        triangles,
        uv,
        mirror,
        triangle_region,
        MappingProxyType(holes),
        MappingProxyType(meta),
    )


def _load_npz(path: Path | None = None) -> UVLayout:
    source = path or resources.files("mkdata.uv") / "data" / f"{DEFAULT_LAYOUT}.npz"
    with resources.as_file(source) if path is None else contextlib.nullcontext(path) as file:
        data = np.load(file)
        meta = json.loads(str(data["meta"]))
        holes = {
            k[len("hole_") :]: data[k].astype(np.int64) for k in data.files if k.startswith("hole_")
        }
        return UVLayout(
            name=meta["name"],
            vertices=data["vertices"].astype(np.float32),
            triangles=data["triangles"].astype(np.int64),
            uv=data["uv"].astype(np.float64),
            mirror=data["mirror"].astype(np.int64),
            triangle_region=data["triangle_region"].astype(np.int64),
            holes=MappingProxyType(holes),
            meta=MappingProxyType(meta),
        )


def load_layout(name_or_path: str | Path | None = None) -> UVLayout:
    """Load the built-in layout by name (default ``mp468-v1``) or a layout OBJ file.

    Raises:
        LayoutError: unknown name, or an OBJ that does not follow the 468-vertex topology.
    """
    if name_or_path is None or str(name_or_path) == DEFAULT_LAYOUT:
        return _builtin()
    provider = _PROVIDERS.get(str(name_or_path))
    if provider is not None:
        return provider()
    path = Path(name_or_path)
    if path.suffix.lower() == ".obj":
        return layout_from_obj(path)
    if path.suffix.lower() == ".npz" and path.is_file():
        return _load_npz(path)
    if path.suffix == "" and not path.exists():
        # the name of a layout that a geometry backend owns (flame2020) and nobody registered
        raise LayoutError(
            f"unknown UV layout (built in: {DEFAULT_LAYOUT}; registered in this process: "
            f"{', '.join(sorted(_PROVIDERS)) or 'none'}; flame2020 needs --flame-dir DIR or "
            "MKDATA_FLAME_DIR; or give an .obj file)",
            name_or_path,
        )
    raise LayoutError(
        f"unknown UV layout (expected {DEFAULT_LAYOUT!r} or an .obj file)", name_or_path
    )


#: layouts registered by the geometry backends that own them (name -> a function that makes it)
_PROVIDERS: dict[str, Callable[[], UVLayout]] = {}


def register_layout(name: str, provider: Callable[[], UVLayout]) -> None:
    """Make ``load_layout(name)`` return ``provider()`` in this process.

    A geometry backend whose meshes come with their own UV space registers it here (the FLAME
    backend registers ``flame2020``); the UV layer knows no backend.
    """
    if name == DEFAULT_LAYOUT:
        raise LayoutError("the built-in layout cannot be replaced", name)
    _PROVIDERS[name] = provider


@functools.cache
def _builtin() -> UVLayout:
    """The built-in layout, loaded once per process (it is immutable)."""
    return _load_npz()


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse positions, per-vertex UVs and triangles (polygons fanned) from an OBJ file."""
    positions, texcoords, faces = [], [], []
    try:
        text = path.read_text(errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise LayoutError(f"cannot read OBJ ({exc})", path) from exc
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                positions.append([float(x) for x in parts[1:4]])
            elif parts[0] == "vt":
                texcoords.append([float(x) for x in parts[1:3]])
            elif parts[0] == "f":
                corners = [p.split("/") for p in parts[1:]]
                if any(len(c) < 2 or not c[1] for c in corners):
                    raise LayoutError(f"line {number}: face without texture coordinates", path)
                ids = [(int(c[0]) - 1, int(c[1]) - 1) for c in corners]
                faces.extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
        except ValueError as exc:
            raise LayoutError(f"line {number}: {exc}", path) from exc
    if not faces:
        raise LayoutError("OBJ has no faces", path)
    pos = np.asarray(positions, dtype=np.float64)
    tex = np.asarray(texcoords, dtype=np.float64)
    corners = np.asarray(faces, dtype=np.int64)  # (F, 3, 2)
    uv = np.full((len(pos), 2), np.nan)
    for v, t in corners.reshape(-1, 2):
        if not 0 <= v < len(pos) or not 0 <= t < len(tex):
            raise LayoutError(f"face index out of range (vertex {v + 1}, uv {t + 1})", path)
        if not np.isnan(uv[v, 0]) and not np.allclose(uv[v], tex[t]):
            raise LayoutError(f"vertex {v + 1} has several UVs (UV seams are not supported)", path)
        uv[v] = tex[t]
    return pos, uv, corners[..., 0]


def layout_from_obj(path: str | Path, reference: UVLayout | None = None) -> UVLayout:
    """A layout from an OBJ with the MediaPipe 468-vertex topology and one UV per vertex.

    Mirror pairs and hole loops come from the topology (the built-in layout); triangles inside the
    eye and mouth holes are dropped; each triangle's region is where its vertices' centroid falls
    in the built-in layout.
    """
    path = Path(path)
    reference = reference or _builtin()
    pos, uv, tris = read_obj(path)
    if len(pos) != reference.n_vertices:
        raise LayoutError(
            f"OBJ has {len(pos)} vertices; the MediaPipe topology needs {reference.n_vertices}",
            path,
        )
    if np.isnan(uv).any():
        raise LayoutError(f"{int(np.isnan(uv[:, 0]).sum())} vertices have no UV", path)
    if uv.min() < -1e-6 or uv.max() > 1 + 1e-6:
        raise LayoutError(f"UVs leave [0, 1] (range {uv.min():.3f}..{uv.max():.3f})", path)
    # drop triangles that fill the eye / mouth holes
    ref_uv = reference.uv
    centroid_ref = ref_uv[tris].mean(1)
    in_hole = np.zeros(len(tris), dtype=bool)
    for loop in reference.holes.values():
        if len(loop) and not np.array_equal(loop, reference.holes.get("outline", [])):
            in_hole |= points_in_polygon(centroid_ref, ref_uv[loop])
    tris = tris[~in_hole]
    # orient counter-clockwise in UV (v up)
    q = uv[tris]
    signed = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 1, 1] - q[:, 0, 1]) * (
        q[:, 2, 0] - q[:, 0, 0]
    )
    tris = np.where((signed < 0)[:, None], tris[:, ::-1], tris)
    region = _region_lookup(reference, centroid_ref[~in_hole])
    holes = {k: v for k, v in reference.holes.items() if k != "outline"}
    return UVLayout(
        name=f"obj:{path.name}",
        vertices=pos.astype(np.float32),
        triangles=tris,
        uv=uv,
        mirror=reference.mirror.copy(),
        triangle_region=region,
        holes=MappingProxyType(holes),
        meta=MappingProxyType(
            {"name": f"obj:{path.name}", "source": str(path), "topology": "mp468"}
        ),
    )


def _region_lookup(layout: UVLayout, points_uv: np.ndarray) -> np.ndarray:
    size = 512
    raster = rasterize_layout(layout, size)
    tid = raster.fragments.triangle_id.numpy()
    x = np.clip((points_uv[:, 0] * size).astype(int), 0, size - 1)
    y = np.clip(((1 - points_uv[:, 1]) * size).astype(int), 0, size - 1)
    t = tid[y, x]
    return np.where(t >= 0, layout.triangle_region[np.maximum(t, 0)], REGION_CODES["other_skin"])


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test of (N, 2) points against a closed (L, 2) polygon -> (N,) bool."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[:, 0][None], polygon[:, 1][None]
    x1, y1 = np.roll(polygon[:, 0], -1)[None], np.roll(polygon[:, 1], -1)[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return ((crosses & (x < x_at)).sum(1) % 2) == 1


@dataclass(frozen=True, eq=False)
class UVRaster:
    """A layout rasterized at ``size`` x ``size`` texels.

    Attributes:
        layout: the layout.
        size: texture size N.
        fragments: texel -> triangle and barycentrics (see
        :class:`~mkdata.render.rasterize.Fragments`).
        mirror_texel: (N, N) int64 flat index of the mirror-symmetric texel, -1 where that texel
            is not on the face.
    """

    layout: UVLayout
    size: int
    fragments: Fragments
    mirror_texel: torch.Tensor

    @property
    def device(self) -> torch.device:
        return self.fragments.triangle_id.device

    @property
    def covered(self) -> torch.Tensor:
        """(N, N) bool: texels on the face surface (the `skin` region)."""
        return self.fragments.covered

    @cached_property
    def masks(self) -> MappingProxyType:
        """Region masks, name -> (N, N) bool tensor (regions, unions and holes)."""
        tid = self.fragments.triangle_id
        region = torch.as_tensor(self.layout.triangle_region, device=tid.device)[tid.clamp(min=0)]
        region = torch.where(tid >= 0, region, torch.full_like(region, -1))
        out = {name: region == code for name, code in REGION_CODES.items()}
        for name, members in UNION_REGIONS.items():
            stacked = torch.stack([out[m] for m in members])
            out[name] = stacked.any(0)
        centres = (
            np.stack(np.meshgrid(np.arange(self.size), np.arange(self.size)), -1) + 0.5
        ).reshape(-1, 2)
        pixels = self.layout.texel_positions(self.size)
        for name in HOLES:
            loop = self.layout.holes.get(name)
            mask = np.zeros(self.size * self.size, dtype=bool)
            if loop is not None and len(loop) >= 3:
                mask = points_in_polygon(centres, pixels[loop])
            out[name] = torch.from_numpy(mask.reshape(self.size, self.size)).to(tid.device) & (
                tid < 0
            )
        return MappingProxyType(out)

    def mirror(self, texture: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mirror a (..., N, N) texture across the layout's symmetry.

        Returns the mirrored texture and an (N, N) bool mask of texels that received a value.
        """
        flat = self.mirror_texel.flatten()
        valid = flat >= 0
        src = texture.flatten(-2)
        out = torch.zeros_like(src)
        out[..., valid] = src[..., flat[valid]]
        return out.unflatten(-1, (self.size, self.size)), valid.view(self.size, self.size)


def rasterize_layout(layout: UVLayout, size: int, device: str | torch.device = "cpu") -> UVRaster:
    """Rasterize a layout into texel space (cheap: a few ms at 512)."""
    if size < 16 or size > 8192:
        raise ValueError(f"uv size must be between 16 and 8192, got {size}")
    tex = torch.as_tensor(layout.texel_positions(size), dtype=torch.float64, device=device)
    tris = torch.as_tensor(layout.triangles, dtype=torch.int64, device=device)
    frags = rasterize(tex, tris, size, size)
    mirror_uv = frags.interpolate(
        tex[torch.as_tensor(layout.mirror, device=device)], tris
    )  # (N, N, 2)
    col = torch.floor(mirror_uv[..., 0]).long().clamp(0, size - 1)
    row = torch.floor(mirror_uv[..., 1]).long().clamp(0, size - 1)
    target = row * size + col
    ok = frags.covered & frags.covered.flatten()[target]
    mirror_texel = torch.where(ok, target, torch.full_like(target, -1))
    return UVRaster(layout=layout, size=size, fragments=frags, mirror_texel=mirror_texel)


__all__ = [
    "DEFAULT_LAYOUT",
    "MIRROR_REGIONS",
    "SUPPORTED_UV_SIZES",
    "UVLayout",
    "UVRaster",
    "load_layout",
    "layout_from_obj",
    "rasterize_layout",
]
