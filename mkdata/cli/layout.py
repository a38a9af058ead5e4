"""mkdata layout: inspect and export the UV layout."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import UV_LAYOUT, fail, layout_app, out
from mkdata.errors import MkdataError
from mkdata.io.files import check_output_file


@layout_app.command("info")
def layout_info(uv_layout: Optional[str] = typer.Argument(None, help="layout name or OBJ")) -> None:
    """Print the layout's metadata and per-region texel counts at 512."""
    try:
        from mkdata.uv.layout import load_layout, rasterize_layout

        layout = load_layout(uv_layout)
    except MkdataError as error:
        fail(error)
        return
    raster = rasterize_layout(layout, 512)
    info = {
        "name": layout.name,
        "vertices": layout.n_vertices,
        "triangles": int(len(layout.triangles)),
        "meta": dict(layout.meta),
        "texels_at_512": {k: int(v.sum()) for k, v in raster.masks.items()},
    }
    out.print_json(json.dumps(info))


@layout_app.command("export")
def layout_export(
    output: Optional[Path] = typer.Argument(
        None, help="OBJ file to write (regions.png and a .mtl beside it)"
    ),
    output_option: Optional[Path] = typer.Option(
        None, "-o", "--output", help="the OBJ file, as the other commands take their output"
    ),
    uv_layout: Optional[str] = UV_LAYOUT,
    size: int = typer.Option(1024, "--size", help="size of the region-map PNG"),
) -> None:
    """Write the canonical face with its UVs as OBJ, textured with a colour map of the regions."""
    try:
        if (output is None) == (output_option is None):
            raise MkdataError(
                "name the OBJ file once: mkdata layout export FILE.obj (or -o FILE.obj)"
            )
        output = output or output_option
        check_output_file(output)
        from mkdata.uv.export import export_layout
        from mkdata.uv.layout import load_layout

        paths = export_layout(load_layout(uv_layout), output, size=size)
    except MkdataError as error:
        fail(error)
        return
    for path in paths:
        out.print(f"  {path}", markup=False)
