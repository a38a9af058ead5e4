"""One portrait through every step: unwrap, decompose (Sec. 3.1-3.2), extract (Sec. 3.3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mkdata.config import PipelineConfig
from mkdata.face_setup import FaceSetup, resolve_face_setup
from mkdata.io.images import to_hwc
from mkdata.io.sheets import Panel, over_checker, photo_window, save_sheet
from mkdata.makeup.revision import extraction_revision
from mkdata.makeup.synthetic import MadeUp
from mkdata.render.render_back import render_back
from mkdata.steps.decompose import Decomposition, decompose, write_decomposition
from mkdata.steps.extract import extract_albedo, load_extractor, made_up_layers
from mkdata.steps.unwrap import unwrap_portrait


@dataclass(frozen=True, eq=False)
class PortraitResult:
    decomposition: Decomposition
    made_up: MadeUp


def run_portrait(
    path,
    *,
    setup: FaceSetup | None = None,
    config: PipelineConfig | None = None,
    extractor: str = "prior",
    progress=None,
    **unwrap_options,
) -> PortraitResult:
    """Unwrap, decompose and extract one portrait.

    ``setup`` (:func:`~mkdata.face_setup.resolve_face_setup`) gives the config, layout, geometry
    backend and albedo prior; ``config`` alone stands for the setup of that preset with MediaPipe
    in ``mp468-v1``. ``progress(stage, done, total)``, where given, is called as each step goes
    (``unwrap``, the stages of :func:`~mkdata.steps.decompose.decompose`, ``extract``).
    ``unwrap_options`` go to :func:`~mkdata.steps.unwrap.unwrap_portrait`.
    """
    report = progress or (lambda stage, done, total: None)
    if setup is None:
        setup = resolve_face_setup(config or "eg2023", uv_layout=unwrap_options.pop("layout", None))
    report("unwrap", 0, 1)
    unwrapped = unwrap_portrait(path, setup=setup, **unwrap_options)
    report("unwrap", 1, 1)
    decomposition = decompose(unwrapped, setup.config, prior=setup.prior, progress=progress)
    report("extract", 0, 1)
    raster = unwrapped.raster
    made = extract_albedo(
        decomposition.refined.albedo,
        raster,
        load_extractor(extractor),
        visibility=unwrapped.texture.visibility,
    )
    report("extract", 1, 1)
    return PortraitResult(decomposition, made)


def teaser_panels(result: PortraitResult) -> list[Panel]:
    """The paper's teaser row: input, T_f, albedo, bare, makeup blend, alpha, shading, specular, and
    the renders bare -> + makeup -> x shading -> + specular over the portrait."""
    d, m = result.decomposition, result.made_up
    u, r = d.unwrapped, d.refined
    photo = u.image_tensor()
    face = to_hwc(u.raster.covered.float())
    window = photo_window(u)
    shading = r.diffuse_shading
    renders = [
        ("render: bare skin", m.bare),
        ("render: bare + makeup", m.albedo),
        ("render: x shading", m.albedo * shading),
        ("render: + specular", m.albedo * shading + r.specular),
    ]
    panels = [
        Panel(u.image.linear, "input", window=window),
        Panel(over_checker(to_hwc(d.completion.texture), face), "T_f completed"),
        Panel(over_checker(to_hwc(r.albedo), face), "albedo D"),
        Panel(over_checker(to_hwc(m.bare), face), "bare skin B"),
        Panel(over_checker(to_hwc(m.makeup_blend), face), "makeup (1-A) M"),
        Panel(to_hwc(m.alpha[0]), "alpha A", data=True),
        Panel(over_checker(to_hwc(shading) * 0.5, face), "shading (x0.5)"),
        Panel(over_checker(to_hwc(r.specular.expand(3, -1, -1)) * 4, face), "specular (x4)"),
    ]
    for title, texture in renders:
        image = to_hwc(render_back(texture.clamp(0, 1), u.view, photo).image)
        panels.append(Panel(image, title, window=window))
    return panels


def write_run(
    result: PortraitResult, outdir: str | Path, *, config: PipelineConfig, extractor: str = "prior"
) -> dict[str, Path]:
    """Everything ``mkdata decompose`` writes, the makeup layers in materials.exr, and
    teaser.png."""
    outdir = Path(outdir)
    paths = write_decomposition(
        result.decomposition,
        outdir,
        config=config,
        extra_layers=made_up_layers(result.made_up),
        attributes={
            "mkdata:extractor": extractor,
            "mkdata:extraction_revision": extraction_revision(),
        },
    )
    paths["teaser.png"] = save_sheet(outdir / "teaser.png", teaser_panels(result), columns=6)
    return paths
