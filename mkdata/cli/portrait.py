"""One portrait: unwrap, decompose, extract, run (paper Sec. 3)."""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from mkdata import __version__
from mkdata.cli.common import (
    DEVICE,
    EXTRACTOR_HELP,
    FACE_MODEL,
    FLAME_DIR,
    IMAGE,
    LABELS,
    MASK,
    MAX_PIXELS,
    OUTPUT,
    PIPELINE,
    THREADS,
    UV_LAYOUT,
    UV_SIZE,
    app,
    console,
    face_setup,
    faces_note,
    fail,
    out,
    plain,
    resolve_device,
)
from mkdata.errors import MkdataError
from mkdata.io.files import check_output_folder, check_run_folder
from mkdata.runtime import share_cpus


@app.command()
def version() -> None:
    """Print the mkdata version."""
    out.print(__version__)


@app.command()
def unwrap(
    image: Path = IMAGE,
    output: Path = OUTPUT,
    mask: Optional[Path] = MASK,
    labels: str = LABELS,
    uv_size: Optional[int] = UV_SIZE,
    uv_layout: Optional[str] = UV_LAYOUT,
    pipeline: str = PIPELINE,
    max_pixels: int = MAX_PIXELS,
    device: str = DEVICE,
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
    threads: Optional[int] = THREADS,
) -> None:
    """Detect the face and unwrap the portrait into UV space: uv.exr, uv.png, sheet.png,
    geometry.json."""
    try:
        check_output_folder(output)
        check_run_folder(output, image)
        share_cpus(threads)
        from mkdata.steps.unwrap import unwrap_portrait, write_unwrap

        dev = resolve_device(device)
        setup = face_setup(
            pipeline,
            uv_size=uv_size,
            uv_layout=uv_layout,
            face_model=face_model,
            flame_dir=flame_dir,
        )
        config = setup.config
        start = time.perf_counter()
        with console.status(f"unwrapping {plain(image.name)}"):
            result = unwrap_portrait(
                image, setup=setup, mask_path=mask, labels=labels, max_pixels=max_pixels, device=dev
            )
            paths = write_unwrap(result, output)
        seconds = time.perf_counter() - start
    except MkdataError as error:
        fail(error)
        return
    vis = result.texture.visibility
    covered = result.raster.covered
    observed = float((vis[covered] > 0).float().mean())
    out.print(
        f"[green]{plain(image)}[/]: face {result.geometry.face_width:.0f} px, "
        f"{result.geometry.faces_found} found, "
        f"yaw {result.geometry.pose.yaw_pitch_roll[0]:+.1f} deg; {observed:.0%} of the UV face "
        "observed "
        f"({config.uv_size}x{config.uv_size}, {seconds:.2f} s)"
    )
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)


@contextmanager
def stage_bar(image: Path):
    """A transient progress bar of one portrait's steps; yields ``progress(stage, done, total)``
    (the callback of :func:`mkdata.steps.decompose.decompose` and
    :func:`mkdata.pipeline.run_portrait`)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(f"unwrap {image.name}", total=1)

        def progress(stage: str, done: int, total: int) -> None:
            bar.update(task, description=f"{stage} {image.name}", completed=done, total=total)

        yield progress


@app.command()
def decompose(
    image: Path = IMAGE,
    output: Path = OUTPUT,
    pipeline: str = PIPELINE,
    mask: Optional[Path] = MASK,
    labels: str = LABELS,
    uv_size: Optional[int] = UV_SIZE,
    uv_layout: Optional[str] = UV_LAYOUT,
    albedo_prior: Optional[Path] = typer.Option(
        None, "--albedo-prior", help="albedo PCA model (.npz); built-in regional prior when absent"
    ),
    vgg_weights: Optional[Path] = typer.Option(
        None, "--vgg-weights", help="torchvision VGG16/VGG19 state dict for the perceptual loss"
    ),
    max_pixels: int = MAX_PIXELS,
    device: str = DEVICE,
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
    threads: Optional[int] = THREADS,
) -> None:
    """Decompose a portrait (paper Sec. 3.1-3.2): materials.exr, lighting.json, metrics.json,
    previews."""
    try:
        check_output_folder(output)
        check_run_folder(output, image)
        share_cpus(threads)
        from mkdata.losses import VGGPerceptual
        from mkdata.priors import load_albedo_prior
        from mkdata.steps.decompose import decompose as run_decompose
        from mkdata.steps.decompose import write_decomposition
        from mkdata.steps.unwrap import unwrap_portrait

        dev = resolve_device(device)
        setup = face_setup(
            pipeline,
            uv_size=uv_size,
            uv_layout=uv_layout,
            face_model=face_model,
            flame_dir=flame_dir,
        )
        config = setup.config
        perceptual = VGGPerceptual.from_file(vgg_weights).to(dev) if vgg_weights else None
        start = time.perf_counter()
        with stage_bar(image) as progress:
            unwrapped = unwrap_portrait(
                image, setup=setup, mask_path=mask, labels=labels, max_pixels=max_pixels, device=dev
            )
            prior = (
                load_albedo_prior(albedo_prior, unwrapped.raster) if albedo_prior else setup.prior
            )
            progress("unwrap", 1, 1)
            result = run_decompose(
                unwrapped, config, prior=prior, perceptual=perceptual, progress=progress
            )
        paths = write_decomposition(result, output, config=config)
        seconds = time.perf_counter() - start
    except MkdataError as error:
        fail(error)
        return
    # the rows write_decomposition scored (not computed a second time; NaN is null in the JSON)
    table = json.loads(paths["metrics.json"].read_text())["image_table1_srgb"]

    def score(row: str) -> str:
        return "/".join(
            "nan" if table[row][k] is None else f"{table[row][k]:.3f}" for k in ("rmse", "ssim")
        )

    out.print(
        f"[green]{plain(image)}[/]: {plain(config.name)} "
        f"{config.uv_size}x{config.uv_size}, {seconds:.1f} s "
        f"(coarse {result.seconds['coarse']:.1f}, refine {result.seconds['refine']:.1f}); "
        f"image RMSE/SSIM coarse {score('coarse')}, refined {score('refined')}; perceptual: "
        f"{result.refined.perceptual}{faces_note(unwrapped.geometry.faces_found)}"
    )
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)


@app.command()
def extract(
    outdir: Path = typer.Argument(..., help="a mkdata decompose output folder"),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    uv_layout: Optional[str] = typer.Option(
        None, "--uv-layout", help="the OBJ layout, when the folder used one"
    ),
) -> None:
    """Extract bare skin, makeup and alpha from the refined albedo (adds layers to
    materials.exr)."""
    try:
        check_output_folder(outdir)
        from mkdata.dataset.bare_subspaces import resolve_extractor_spec
        from mkdata.steps.extract import extract_materials

        extractor = resolve_extractor_spec(extractor)
        made, paths = extract_materials(outdir, extractor=extractor, uv_layout=uv_layout)
    except MkdataError as error:
        fail(error)
        return
    coverage = float((1 - made.alpha).mean())
    out.print(
        f"[green]{plain(outdir)}[/]: makeup layers added ({plain(extractor)}); "
        "mean coverage 1 - A = "
        f"{coverage:.3f}"
    )
    for name, path in paths.items():
        out.print(f"  {name:24s} {path}", markup=False)


@app.command()
def run(
    image: Path = IMAGE,
    output: Path = OUTPUT,
    pipeline: str = PIPELINE,
    mask: Optional[Path] = MASK,
    labels: str = LABELS,
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    uv_size: Optional[int] = UV_SIZE,
    uv_layout: Optional[str] = UV_LAYOUT,
    max_pixels: int = MAX_PIXELS,
    device: str = DEVICE,
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
    threads: Optional[int] = THREADS,
) -> None:
    """Unwrap, decompose and extract makeup from one portrait; writes teaser.png with every
    layer."""
    try:
        check_output_folder(output)
        check_run_folder(output, image)
        share_cpus(threads)
        from mkdata.dataset.bare_subspaces import resolve_extractor_spec
        from mkdata.pipeline import run_portrait, write_run

        dev = resolve_device(device)
        setup = face_setup(
            pipeline,
            uv_size=uv_size,
            uv_layout=uv_layout,
            face_model=face_model,
            flame_dir=flame_dir,
        )
        config = setup.config
        extractor = resolve_extractor_spec(
            extractor
        )  # prior:DATASET -> the subspace file it stands for
        start = time.perf_counter()
        with stage_bar(image) as progress:
            result = run_portrait(
                image,
                setup=setup,
                extractor=extractor,
                mask_path=mask,
                labels=labels,
                max_pixels=max_pixels,
                device=dev,
                progress=progress,
            )
            progress("write", 0, 1)
            paths = write_run(result, output, config=config, extractor=extractor)
    except MkdataError as error:
        fail(error)
        return
    out.print(
        f"[green]{plain(image)}[/]: {plain(config.name)}, "
        f"extractor {plain(extractor)}, "
        f"{time.perf_counter() - start:.1f} s"
        f"{faces_note(result.decomposition.unwrapped.geometry.faces_found)}"
    )
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)
