"""Export a UV layout as a textured OBJ (canonical face, UVs, region colour map)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mkdata.errors import check_number
from mkdata.io.images import save_png_data
from mkdata.uv.layout import UVLayout, rasterize_layout
from mkdata.uv.regions import REGION_CODES


def region_colours(n: int) -> np.ndarray:
    """n distinct colours (golden-angle hues), (n, 3) in [0, 1]."""
    import colorsys

    return np.array([colorsys.hsv_to_rgb((k * 0.618034) % 1.0, 0.55, 0.95) for k in range(n)])


def region_map(layout: UVLayout, size: int) -> np.ndarray:
    """(size, size, 3) picture of the regions (black off the face)."""
    raster = rasterize_layout(layout, size)
    tid = raster.fragments.triangle_id.numpy()
    colours = region_colours(len(REGION_CODES))
    picture = colours[layout.triangle_region[np.maximum(tid, 0)]]
    return picture * (tid >= 0)[..., None]


def export_layout(layout: UVLayout, path: str | Path, *, size: int = 1024) -> list[Path]:
    """Write ``path`` (OBJ), a ``.mtl`` and ``<stem>_regions.png`` (``size`` 16 to 8192 a side);
    returns the paths."""
    check_number("--size", size, at_least=16, at_most=8192)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    png = path.with_name(f"{path.stem}_regions.png")
    mtl = path.with_suffix(".mtl")
    save_png_data(png, region_map(layout, size))
    mtl.write_text(f"newmtl regions\nKd 1 1 1\nmap_Kd {png.name}\n")
    lines = [f"# mkdata UV layout {layout.name}", f"mtllib {mtl.name}", "usemtl regions"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in layout.vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in layout.uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in layout.triangles]
    path.write_text("\n".join(lines) + "\n")
    return [path, mtl, png]
