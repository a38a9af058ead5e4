"""The ``mkdata`` command line (typer + rich).

Every command reports bad input as one line, ``mkdata: error: FILE: reason``, and exits with
status 2; nothing already written is removed or left half-written.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from mkdata import __version__
from mkdata.errors import MkdataError

app = typer.Typer(
    name="mkdata",
    help="UV-space makeup datasets and makeup models from portrait collections (Yang et al., EG 2023).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
layout_app = typer.Typer(help="Inspect and export the UV layout.", no_args_is_help=True)
app.add_typer(layout_app, name="layout")
train_app = typer.Typer(help="Train the learned parts.", no_args_is_help=True)
app.add_typer(train_app, name="train")

# Options shared by the per-image commands (typer allows one Option object in several commands).
OUTPUT = typer.Option(..., "-o", "--output", help="output folder")
MASK = typer.Option(None, "--mask", help="segmentation label map of the image")
LABELS = typer.Option("celebamask19", "--labels", help="label order of --mask (celebamask19, mt14, or a TOML file)")
UV_SIZE = typer.Option(None, "--uv-size", help="texture size (128, 256, 512, 1024)")
UV_LAYOUT = typer.Option(None, "--uv-layout", help="mp468-v1 (default) or an OBJ with the MediaPipe topology")
PIPELINE = typer.Option("eg2023", "--pipeline", help="preset name (preview, eg2023) or TOML file")
MAX_PIXELS = typer.Option(50_000_000, "--max-pixels", help="refuse larger images")
DEVICE = typer.Option("cpu", "--device", help="cpu, cuda, cuda:N or auto")
IMAGE = typer.Argument(..., help="portrait image file")

console = Console(stderr=True)
out = Console()


def fail(error: MkdataError) -> None:
    console.print(f"[bold red]mkdata: error:[/] {error}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def resolve_device(device: str) -> str:
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise MkdataError(f"--device {device}: CUDA is not available on this machine")
    if device != "cpu" and not device.startswith("cuda"):
        raise MkdataError(f"--device must be cpu, cuda, cuda:N or auto, got {device!r}")
    return device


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
) -> None:
    """Detect the face and unwrap the portrait into UV space: uv.exr, uv.png, sheet.png, geometry.json."""
    try:
        from mkdata.config import load_pipeline
        from mkdata.steps.unwrap import unwrap_portrait, write_unwrap
        from mkdata.uv.layout import load_layout

        dev = resolve_device(device)
        config = load_pipeline(pipeline).with_overrides(uv_size=uv_size)
        layout = load_layout(uv_layout)
        start = time.perf_counter()
        with console.status(f"unwrapping {image.name}"):
            result = unwrap_portrait(
                image, config=config, layout=layout, mask_path=mask, labels=labels,
                max_pixels=max_pixels, device=dev,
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
        f"[green]{image}[/]: face {result.geometry.face_width:.0f} px, {result.geometry.faces_found} found, "
        f"yaw {result.geometry.pose.yaw_pitch_roll[0]:+.1f} deg; {observed:.0%} of the UV face observed "
        f"({config.uv_size}x{config.uv_size}, {seconds:.2f} s)"
    )
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@app.command()
def decompose(
    image: Path = IMAGE,
    output: Path = OUTPUT,
    pipeline: str = PIPELINE,
    mask: Optional[Path] = MASK,
    labels: str = LABELS,
    uv_size: Optional[int] = UV_SIZE,
    uv_layout: Optional[str] = UV_LAYOUT,
    albedo_prior: Optional[Path] = typer.Option(None, "--albedo-prior", help="albedo PCA model (.npz); built-in regional prior when absent"),
    vgg_weights: Optional[Path] = typer.Option(None, "--vgg-weights", help="torchvision VGG16/VGG19 state dict for the perceptual loss"),
    max_pixels: int = MAX_PIXELS,
    device: str = DEVICE,
) -> None:
    """Decompose a portrait (paper Sec. 3.1-3.2): materials.exr, lighting.json, metrics.json, previews."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        from mkdata.config import load_pipeline
        from mkdata.losses import VGGPerceptual
        from mkdata.priors import load_albedo_prior
        from mkdata.steps.decompose import decompose as run_decompose
        from mkdata.steps.decompose import write_decomposition
        from mkdata.steps.unwrap import unwrap_portrait
        from mkdata.uv.layout import load_layout

        dev = resolve_device(device)
        config = load_pipeline(pipeline).with_overrides(uv_size=uv_size)
        layout = load_layout(uv_layout)
        perceptual = VGGPerceptual.from_file(vgg_weights).to(dev) if vgg_weights else None
        start = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeElapsedColumn(), console=console, transient=True) as bar:
            task = bar.add_task(f"unwrap {image.name}", total=1)
            unwrapped = unwrap_portrait(image, config=config, layout=layout, mask_path=mask, labels=labels,
                                        max_pixels=max_pixels, device=dev)
            prior = load_albedo_prior(albedo_prior, unwrapped.raster) if albedo_prior else None
            bar.update(task, completed=1)

            def progress(stage: str, done: int, total: int) -> None:
                bar.update(task, description=f"{stage} {image.name}", completed=done, total=total)

            result = run_decompose(unwrapped, config, prior=prior, perceptual=perceptual, progress=progress)
        paths = write_decomposition(result, output, config=config)
        seconds = time.perf_counter() - start
    except MkdataError as error:
        fail(error)
        return
    table = result.metrics()["image_table1_srgb"]
    out.print(
        f"[green]{image}[/]: {config.name} {config.uv_size}x{config.uv_size}, {seconds:.1f} s "
        f"(coarse {result.seconds['coarse']:.1f}, refine {result.seconds['refine']:.1f}); "
        f"image RMSE/SSIM coarse {table['coarse']['rmse']:.3f}/{table['coarse']['ssim']:.3f}, "
        f"refined {table['refined']['rmse']:.3f}/{table['refined']['ssim']:.3f}; perceptual: {result.refined.perceptual}"
    )
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@app.command()
def extract(
    outdir: Path = typer.Argument(..., help="a mkdata decompose output folder"),
    extractor: str = typer.Option("prior", "--extractor", help="'prior' (no checkpoint)"),
    uv_layout: Optional[str] = typer.Option(None, "--uv-layout", help="the OBJ layout, when the folder used one"),
) -> None:
    """Extract bare skin, makeup and alpha from the refined albedo (adds layers to materials.exr)."""
    try:
        from mkdata.steps.extract import extract_materials

        made, paths = extract_materials(outdir, extractor=extractor, uv_layout=uv_layout)
    except MkdataError as error:
        fail(error)
        return
    coverage = float((1 - made.alpha).mean())
    out.print(f"[green]{outdir}[/]: makeup layers added ({extractor}); mean coverage 1 - A = {coverage:.3f}")
    for name, path in paths.items():
        out.print(f"  {name:24s} {path}")


@app.command()
def run(
    image: Path = IMAGE,
    output: Path = OUTPUT,
    pipeline: str = PIPELINE,
    mask: Optional[Path] = MASK,
    labels: str = LABELS,
    extractor: str = typer.Option("prior", "--extractor", help="'prior' (no checkpoint)"),
    device: str = DEVICE,
) -> None:
    """Unwrap, decompose and extract makeup from one portrait; writes teaser.png with every layer."""
    try:
        from mkdata.config import load_pipeline
        from mkdata.pipeline import run_portrait, write_run

        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        start = time.perf_counter()
        with console.status(f"running {image.name} ({config.name})"):
            result = run_portrait(image, config=config, extractor=extractor, mask_path=mask, labels=labels, device=dev)
            paths = write_run(result, output, config=config, extractor=extractor)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{image}[/]: {config.name}, {time.perf_counter() - start:.1f} s")
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@train_app.command("extractor")
def train_extractor_command(
    sources: list[Path] = typer.Argument(None, help="mkdata decompose outputs (folders with materials.exr; 'makeup' / 'non-makeup' in the path labels them)"),
    output: Path = typer.Option(..., "-o", "--output", help="checkpoint file"),
    epochs: int = typer.Option(1, "--epochs", help="passes over the makeup albedos (100 steps per epoch without data)"),
    steps: Optional[int] = typer.Option(None, "--steps", help="total steps (overrides --epochs)"),
    synthetic_ratio: float = typer.Option(0.5, "--synthetic-ratio", help="share of steps on synthetic makeup with ground truth"),
    uv_size: int = typer.Option(128, "--uv-size"),
    batch_size: int = typer.Option(2, "--batch-size"),
    seed: int = typer.Option(0, "--seed"),
    checkpoint_every: int = typer.Option(50, "--checkpoint-every"),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="continue from the checkpoint when it exists"),
    device: str = DEVICE,
) -> None:
    """Train the makeup extractor E (paper Sec. 3.3) on albedos and synthetic makeup."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        from mkdata.makeup.training import TrainSettings, load_albedo_folders, train_extractor
        from mkdata.uv.layout import load_layout, rasterize_layout

        dev = resolve_device(device)
        if not 0.0 <= synthetic_ratio <= 1.0:
            raise MkdataError(f"--synthetic-ratio must be in [0, 1], got {synthetic_ratio}")
        raster = rasterize_layout(load_layout(), uv_size, device="cpu")
        data = load_albedo_folders(list(sources or []), raster)
        per_epoch = max(1, -(-len(data.makeup) // batch_size)) if data.makeup else 100
        total = steps if steps is not None else epochs * per_epoch
        settings = TrainSettings(uv_size=uv_size, steps=total, batch_size=batch_size, synthetic_ratio=synthetic_ratio,
                                 seed=seed, checkpoint_every=checkpoint_every)
        console.print(f"{len(data.makeup)} makeup and {len(data.bare)} bare albedos; {total} steps at {uv_size}x{uv_size}")
        with Progress(TextColumn("train E"), BarColumn(), TextColumn("{task.completed}/{task.total} {task.fields[loss]}"),
                      TimeElapsedColumn(), console=console) as bar:
            task = bar.add_task("train", total=total, loss="")

            def progress(step: int, total_steps: int, losses: dict) -> None:
                bar.update(task, completed=step, loss=f"G {losses['generator']:.3f} D {losses['discriminators']:.3f}")

            last = train_extractor(data, raster, settings, output, device=dev, resume=resume, progress=progress)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: step {last.get('step', 0)}, losses {last}")


@app.command()
def build(
    source: Path = typer.Argument(..., help="folder of portraits (MT, LADN, CelebAMask-HQ layout, or any tree)"),
    output: Path = typer.Option(..., "-o", "--output", help="dataset folder (created, or completed when it exists)"),
    layout: str = typer.Option("auto", "--layout", help="auto, mt, ladn, celebamask-hq, folder, or a recipe FILE.toml"),
    pipeline: str = typer.Option("preview", "--pipeline", help="preset name (preview, eg2023) or TOML file"),
    extractor: str = typer.Option("prior", "--extractor", help="'prior' (no checkpoint) or a checkpoint of mkdata train extractor"),
    workers: Optional[int] = typer.Option(None, "--workers", help="worker processes / Ray tasks at once (default: CPU cores)"),
    executor: str = typer.Option("local", "--executor", help="local (processes) or ray"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="connect to this Ray cluster instead of starting one"),
    gpus_per_task: float = typer.Option(0.0, "--gpus-per-task", help="GPUs each Ray task declares"),
    limit: Optional[int] = typer.Option(None, "--limit", help="build at most N new samples"),
    device: str = DEVICE,
    force: bool = typer.Option(False, "--force", help="rebuild every sample"),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="rebuild the failed samples"),
    strict: bool = typer.Option(False, "--strict", help="exit 1 when any sample failed"),
) -> None:
    """Build a UV makeup dataset: EXR materials, thumbnails and a Parquet catalog per sample."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    try:
        from mkdata.dataset.build import build_dataset

        dev = resolve_device(device)
        with Progress(TextColumn("build"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False) as bar:
            state = {}

            def on_ingest(ingest, todo: int) -> None:
                counts = ingest.counts()
                console.print(f"{source}: layout [bold]{ingest.recipe.name}[/], {counts['samples']} samples "
                              f"({counts['labels']}), {counts['with_mask']} with masks; {todo} to build")
                for kind, n in counts["problems"].items():
                    console.print(f"  [yellow]{n} {kind.replace('_', ' ')}[/]")
                state["task"] = bar.add_task("build", total=todo, last="")

            def on_row(row: dict) -> None:
                mark = "ok" if row["status"] == "ok" else f"[red]{row['status']}[/]"
                bar.update(state["task"], advance=1, last=f"{row['source_path']} {mark}")

            summary = build_dataset(source, output, layout=layout, pipeline=pipeline, extractor=extractor,
                                    workers=workers, executor=executor, ray_address=ray_address,
                                    gpus_per_task=gpus_per_task, limit=limit, device=dev, force=force,
                                    retry_failed=retry_failed, on_ingest=on_ingest, on_row=on_row)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: {summary.ok} ok, {summary.failed} failed, {summary.skipped} skipped "
              f"({summary.built} built, {summary.reused} reused) in {summary.seconds:.1f} s")
    for failure in summary.failures[:20]:
        out.print(f"  [red]failed[/] {failure['source_path']}: {failure['error']}")
    if len(summary.failures) > 20:
        out.print(f"  ... and {len(summary.failures) - 20} more (mkdata catalog {output} --where \"status == 'failed'\")")
    out.print(f"catalog: pandas.read_parquet('{output}/catalog'); report: mkdata report {output} -o report.html")
    if (strict and summary.failed) or (summary.ok == 0 and summary.total > 0 and summary.skipped < summary.total):
        raise typer.Exit(1)


@app.command()
def catalog(
    dataset: Path = typer.Argument(..., help="dataset folder of mkdata build"),
    where: Optional[str] = typer.Option(None, "--where", help="pandas query, e.g. \"label == 'makeup' and recon_rmse < 0.05\""),
    columns: Optional[str] = typer.Option(None, "--columns", help="comma-separated columns"),
    output_format: str = typer.Option("table", "--format", help="table, csv or json"),
    limit: Optional[int] = typer.Option(None, "--limit", help="at most N rows"),
) -> None:
    """Query the catalog of a dataset."""
    try:
        from mkdata.dataset.catalog import read_catalog

        if output_format not in ("table", "csv", "json"):
            raise MkdataError(f"--format must be table, csv or json, got {output_format!r}")
        default = ["id", "source_path", "label", "split", "status", "recon_rmse", "recon_ssim", "mean_makeup", "error"]
        cols = [c.strip() for c in columns.split(",")] if columns else None
        frame = read_catalog(dataset, where, cols)
        if limit is not None:
            frame = frame.head(limit)
    except MkdataError as error:
        fail(error)
        return
    if output_format == "csv":
        sys.stdout.write(frame.to_csv(index=False))
    elif output_format == "json":
        sys.stdout.write(frame.to_json(orient="records", date_format="iso") + "\n")
    else:
        from rich.table import Table

        shown = frame[cols or [c for c in default if c in frame.columns]]
        table = Table(title=f"{dataset}: {len(frame)} rows")
        for name in shown.columns:
            table.add_column(name)
        for row in shown.itertuples(index=False):
            table.add_row(*["" if v is None or (isinstance(v, float) and v != v) else f"{v:.4f}" if isinstance(v, float) else str(v) for v in row])
        out.print(table)


@app.command()
def report(
    dataset: Path = typer.Argument(..., help="dataset folder of mkdata build"),
    output: Path = typer.Option(..., "-o", "--output", help="HTML file to write"),
    where: Optional[str] = typer.Option(None, "--where", help="pandas query over the catalog"),
    max_samples: int = typer.Option(200, "--max-samples", help="samples shown with thumbnails"),
    sort: str = typer.Option("id", "--sort", help="catalog column, '-' prefix for descending (e.g. -recon_rmse)"),
) -> None:
    """Write a self-contained HTML page: thumbnails, failures and histograms of the quality metrics."""
    try:
        from mkdata.dataset.report import write_report

        path = write_report(dataset, output, where=where, max_samples=max_samples, sort=sort)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{path}[/]")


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
    output: Path = typer.Argument(..., help="OBJ file to write (regions.png and a .mtl beside it)"),
    uv_layout: Optional[str] = typer.Option(None, "--uv-layout"),
    size: int = typer.Option(1024, "--size", help="size of the region-map PNG"),
) -> None:
    """Write the canonical face with its UVs as OBJ, textured with a colour map of the regions."""
    try:
        from mkdata.uv.export import export_layout

        from mkdata.uv.layout import load_layout

        paths = export_layout(load_layout(uv_layout), output, size=size)
    except MkdataError as error:
        fail(error)
        return
    for path in paths:
        out.print(f"  {path}")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        console.print("[red]interrupted[/]")
        sys.exit(130)


if __name__ == "__main__":
    main()
