"""Applications (paper Sec. 6.2): transfer, edit, export."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import (
    COMPOSITE,
    EXTRACTOR_HELP,
    OUTPUT,
    THREADS,
    app,
    check_composite,
    console,
    fail,
    out,
)
from mkdata.errors import ConfigError, MkdataError, check_number
from mkdata.io.files import check_output_file, check_output_folder
from mkdata.runtime import share_cpus


def _regions(value: Optional[str]) -> Optional[list]:
    return [r.strip() for r in value.split(",") if r.strip()] if value else None


@app.command()
def transfer(
    source: Path = typer.Argument(..., help="portrait to make up (image, or folder of mkdata run)"),
    reference: Path = typer.Argument(
        ..., help="portrait whose makeup to take (image, or folder of mkdata run)"
    ),
    output: Path = OUTPUT,
    regions: Optional[str] = typer.Option(
        None, "--regions", help="comma-separated: lips, eyes, cheeks, skin (default all)"
    ),
    amount: float = typer.Option(1.0, "--amount", help="makeup opacity scale"),
    model: Optional[Path] = typer.Option(
        None, "--model", help="alpha makeup model: fills what the reference did not show"
    ),
    pipeline: str = typer.Option(
        "preview", "--pipeline", help="preset used when an image is given"
    ),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    composite: str = COMPOSITE,
    threads: Optional[int] = THREADS,
) -> None:
    """Illumination-aware makeup transfer: the reference's makeup under the source's lighting."""
    try:
        check_output_folder(output)
        share_cpus(threads)
        from mkdata.apps.portrait import ensure_decomposed
        from mkdata.apps.transfer import check_regions, transfer_makeup
        from mkdata.apps.write import write_edit

        check_composite(composite)
        # the options and the model are checked before any decomposition
        check_regions(_regions(regions))
        check_number("--amount", amount, at_least=0)
        makeup_model = None
        if model is not None:
            from mkdata.model.makeup_model import MakeupModel

            makeup_model = MakeupModel.load(model)
        with console.status("decomposing"):
            src = ensure_decomposed(
                source, output / "source", pipeline=pipeline, extractor=extractor
            )
            ref = ensure_decomposed(
                reference, output / "reference", pipeline=pipeline, extractor=extractor
            )
        result = transfer_makeup(
            src,
            ref,
            regions=_regions(regions),
            amount=amount,
            model=makeup_model,
            composite=composite,
        )
        paths = write_edit(src, result, output, name="transfer", reference=ref)
    except MkdataError as error:
        fail(error)
        return
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)


@app.command()
def edit(
    target: Path = typer.Argument(..., help="image, or folder of mkdata run"),
    output: Path = OUTPUT,
    sigma: float = typer.Option(
        0.0, "--sigma", help="A_sigma = clamp(A + sigma, 0, 1): 1 removes the makeup"
    ),
    scale: float = typer.Option(1.0, "--scale", help="makeup opacity scale"),
    lerp: Optional[Path] = typer.Option(
        None, "--lerp", help="another portrait (image or run folder) to blend towards"
    ),
    t: Optional[float] = typer.Option(None, "--t", help="blend amount of --lerp (default: 0.5)"),
    relight: Optional[str] = typer.Option(
        None,
        "--relight",
        help="SH.json (a lighting.json, used as it is), the folder of another run (its "
        "lighting.json) or a preset: front, left, right, top, ambient (in the colour and mean "
        "level of the portrait's own light)",
    ),
    sequence: int = typer.Option(
        0, "--sequence", help="also write a removal sequence of N steps (sigma 0..1)"
    ),
    pipeline: str = typer.Option(
        "preview", "--pipeline", help="preset used when an image is given"
    ),
    composite: str = COMPOSITE,
    threads: Optional[int] = THREADS,
) -> None:
    """Interpolate, remove, scale or blend makeup and relight, keeping the illumination
    otherwise."""
    try:
        check_output_folder(output)
        share_cpus(threads)
        from mkdata.apps.edit import check_edit, edit_makeup, load_lighting, removal_sequence
        from mkdata.apps.portrait import ensure_decomposed
        from mkdata.apps.write import write_edit, write_sequence

        # the options are checked before any decomposition
        check_composite(composite)
        if t is not None and lerp is None:
            raise ConfigError("--t is the blend amount of --lerp: give --lerp OTHER too")
        t = 0.5 if t is None else t
        check_edit(sigma=sigma, scale=scale, t=t, sequence=sequence)
        if relight:
            load_lighting(relight)
        with console.status("decomposing"):
            portrait = ensure_decomposed(target, output / "input", pipeline=pipeline)
            other = ensure_decomposed(lerp, output / "lerp", pipeline=pipeline) if lerp else None
        light = load_lighting(relight, like=portrait) if relight else None
        result = edit_makeup(
            portrait, sigma=sigma, scale=scale, lerp=other, t=t, relight=light, composite=composite
        )
        paths = write_edit(portrait, result, output, name="edited")
        if sequence:
            frames = removal_sequence(portrait, sequence, composite=composite)
            paths["sequence"] = write_sequence(portrait, frames, output / "removal.png")
    except MkdataError as error:
        fail(error)
        return
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)


@app.command()
def export(
    folder: Path = typer.Argument(..., help="folder of mkdata run"),
    output: Path = OUTPUT,
    file_format: Optional[str] = typer.Option(
        None, "--format", help="obj or glb (default: from the file name)"
    ),
    variant: str = typer.Option("albedo", "--variant", help="albedo (with makeup), bare or makeup"),
) -> None:
    """Export the textured face mesh (OBJ + MTL + PNG, or GLB) for DCC tools."""
    try:
        check_output_file(output)
        from mkdata.apps.export import export_mesh
        from mkdata.apps.portrait import load_portrait

        paths = export_mesh(load_portrait(folder), output, file_format=file_format, variant=variant)
    except MkdataError as error:
        fail(error)
        return
    for path in paths:
        out.print(f"  {path}", markup=False)
