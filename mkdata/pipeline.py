"""One portrait through every step: unwrap, decompose (Sec. 3.1-3.2), extract (Sec. 3.3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mkdata.config import PipelineConfig
from mkdata.io.sheets import Panel, over_checker, save_sheet
from mkdata.makeup.synthetic import MadeUp
from mkdata.render.render_back import render_back
from mkdata.steps.decompose import Decomposition, decompose, write_decomposition
from mkdata.steps.extract import extract_albedo, load_extractor, made_up_layers
from mkdata.steps.unwrap import to_hwc, unwrap_portrait


@dataclass(frozen=True, eq=False)
class PortraitResult:
    decomposition: Decomposition
    made_up: MadeUp


def run_portrait(path, *, config: PipelineConfig, extractor: str = "prior", **unwrap_options) -> PortraitResult:
    """Unwrap, decompose and extract one portrait (``unwrap_options`` go to ``unwrap_portrait``)."""
    unwrapped = unwrap_portrait(path, config=config, **unwrap_options)
    decomposition = decompose(unwrapped, config)
    raster = unwrapped.raster
    made = extract_albedo(decomposition.refined.albedo, raster, load_extractor(extractor),
                          visibility=unwrapped.texture.visibility)
    return PortraitResult(decomposition, made)


def teaser_panels(result: PortraitResult) -> list[Panel]:
    """The paper's teaser row: input, T_f, albedo, bare, makeup blend, alpha, shading, specular, and
    the renders bare -> + makeup -> x shading -> + specular over the portrait."""
    d, m = result.decomposition, result.made_up
    u, r = d.unwrapped, d.refined
    photo = u.image_tensor()
    face = to_hwc(u.raster.covered.float())
    shading = r.diffuse_shading
    renders = [
        ("render: bare skin", m.bare),
        ("render: bare + makeup", m.albedo),
        ("render: x shading", m.albedo * shading),
        ("render: + specular", m.albedo * shading + r.specular),
    ]
    panels = [
        Panel(u.image.linear, "input"),
        Panel(over_checker(to_hwc(d.completion.texture), face), "T_f completed"),
        Panel(over_checker(to_hwc(r.albedo), face), "albedo D"),
        Panel(over_checker(to_hwc(m.bare), face), "bare skin B"),
        Panel(over_checker(to_hwc(m.makeup_blend), face), "makeup (1-A) M"),
        Panel(to_hwc(m.alpha[0]), "alpha A", data=True),
        Panel(over_checker(to_hwc(shading) * 0.5, face), "shading (x0.5)"),
        Panel(over_checker(to_hwc(r.specular.expand(3, -1, -1)) * 4, face), "specular (x4)"),
    ]
    for title, texture in renders:
        panels.append(Panel(to_hwc(render_back(texture.clamp(0, 1), u.view, photo).image), title))
    return panels


def write_run(result: PortraitResult, outdir: str | Path, *, config: PipelineConfig, extractor: str = "prior") -> dict[str, Path]:
    """Everything ``mkdata decompose`` writes, the makeup layers in materials.exr, and teaser.png."""
    outdir = Path(outdir)
    paths = write_decomposition(result.decomposition, outdir, config=config,
                                extra_layers=made_up_layers(result.made_up), attributes={"mkdata:extractor": extractor})
    paths["teaser.png"] = save_sheet(outdir / "teaser.png", teaser_panels(result), columns=6)
    return paths
