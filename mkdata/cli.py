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

EXTRACTOR_HELP = ("'prior' (the default, no checkpoint), 'prior:BARE.npz' (the default with a bare-skin model of "
                  "mkdata model fit --kind albedo --where \"label == 'non-makeup'\"), 'prior:DATASET' (the bare-skin "
                  "subspace mkdata build fitted on a dataset's non-makeup faces), 'prior:NATURAL.json' (the default with the natural "
                  "colours of mkdata train prior) or a checkpoint of mkdata train extractor")
BUILD_EXTRACTOR_HELP = ("'prior:dataset' (the default: the prior extractor with bare-skin subspaces fitted on the dataset's own "
                        "non-makeup faces, each of those held out of the subspace it gets; the plain prior below "
                        "--bare-min-faces), or any --extractor of mkdata extract; a changed extractor only re-extracts")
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
model_app = typer.Typer(help="PCA makeup models of a dataset (paper Sec. 6.1).", no_args_is_help=True)
app.add_typer(model_app, name="model")
eval_app = typer.Typer(help="Evaluations: synthetic ground truth, Table 1 on real portraits, relighting, false makeup, "
                       "removal of makeup painted on bare portraits.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")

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
FACE_MODEL = typer.Option("mediapipe", "--face-model", help="mediapipe (default) or flame (needs --flame-dir)")
COMPOSITE = typer.Option("delta", "--composite", help="how the edit goes into the photo: delta (the photo plus the change "
                         "the edit makes to the render; pixels it does not change keep their values), ratio, or render "
                         "(the full re-render pasted over the face)")
FLAME_DIR = typer.Option(None, "--flame-dir", help="folder of the FLAME 2020 files (generic_model.pkl, FLAME_texture.npz, ...)")


def geometry_options(face_model: str, flame_dir: Optional[Path], layout=None) -> dict:
    """unwrap_portrait options of the face model: the FLAME backend and its UV layout, or none."""
    if face_model == "mediapipe":
        if flame_dir is not None:
            raise MkdataError("--flame-dir needs --face-model flame")
        return {} if layout is None else {"layout": layout}
    if face_model != "flame":
        raise MkdataError(f"--face-model must be mediapipe or flame, got {face_model!r}")
    if flame_dir is None:
        raise MkdataError("--face-model flame needs --flame-dir DIR (the FLAME files are licensed; mkdata ships none)")
    import os

    from mkdata.geometry.flame.backend import FLAME_DIR_ENV, FlameBackend

    os.environ[FLAME_DIR_ENV] = str(flame_dir.resolve())
    backend = FlameBackend(flame_dir)
    return {"detector": backend, "layout": backend.layout}

console = Console(stderr=True)
out = Console()


def check_output_folder(path: Path) -> None:
    from mkdata.io.files import check_output_folder as check

    check(path)


def check_output_file(path: Path) -> None:
    from mkdata.io.files import check_output_file as check

    check(path)


def check_composite(mode: str) -> None:
    from mkdata.render.composite import COMPOSITE_MODES

    if mode not in COMPOSITE_MODES:
        raise MkdataError(f"--composite must be one of {', '.join(COMPOSITE_MODES)}, got {mode!r}")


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
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
) -> None:
    """Detect the face and unwrap the portrait into UV space: uv.exr, uv.png, sheet.png, geometry.json."""
    try:
        check_output_folder(output)
        from mkdata.config import load_pipeline
        from mkdata.steps.unwrap import unwrap_portrait, write_unwrap
        from mkdata.uv.layout import load_layout

        dev = resolve_device(device)
        config = load_pipeline(pipeline).with_overrides(uv_size=uv_size)
        geometry = geometry_options(face_model, flame_dir, load_layout(uv_layout))
        start = time.perf_counter()
        with console.status(f"unwrapping {image.name}"):
            result = unwrap_portrait(
                image, config=config, mask_path=mask, labels=labels,
                max_pixels=max_pixels, device=dev, **geometry,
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
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
) -> None:
    """Decompose a portrait (paper Sec. 3.1-3.2): materials.exr, lighting.json, metrics.json, previews."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_folder(output)
        from mkdata.config import load_pipeline
        from mkdata.losses import VGGPerceptual
        from mkdata.priors import load_albedo_prior
        from mkdata.steps.decompose import decompose as run_decompose
        from mkdata.steps.decompose import write_decomposition
        from mkdata.steps.unwrap import unwrap_portrait
        from mkdata.uv.layout import load_layout

        dev = resolve_device(device)
        config = load_pipeline(pipeline).with_overrides(uv_size=uv_size)
        geometry = geometry_options(face_model, flame_dir, load_layout(uv_layout))
        perceptual = VGGPerceptual.from_file(vgg_weights).to(dev) if vgg_weights else None
        start = time.perf_counter()
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeElapsedColumn(), console=console, transient=True) as bar:
            task = bar.add_task(f"unwrap {image.name}", total=1)
            unwrapped = unwrap_portrait(image, config=config, mask_path=mask, labels=labels,
                                        max_pixels=max_pixels, device=dev, **geometry)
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
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    uv_layout: Optional[str] = typer.Option(None, "--uv-layout", help="the OBJ layout, when the folder used one"),
) -> None:
    """Extract bare skin, makeup and alpha from the refined albedo (adds layers to materials.exr)."""
    try:
        check_output_folder(outdir)
        from mkdata.steps.extract import extract_materials, resolve_extractor_spec

        extractor = resolve_extractor_spec(extractor)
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
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    device: str = DEVICE,
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
) -> None:
    """Unwrap, decompose and extract makeup from one portrait; writes teaser.png with every layer."""
    try:
        check_output_folder(output)
        from mkdata.config import load_pipeline
        from mkdata.pipeline import run_portrait, write_run
        from mkdata.steps.extract import resolve_extractor_spec

        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        extractor = resolve_extractor_spec(extractor)  # prior:DATASET -> the subspace file it stands for
        start = time.perf_counter()
        with console.status(f"running {image.name} ({config.name})"):
            result = run_portrait(image, config=config, extractor=extractor, mask_path=mask, labels=labels, device=dev,
                                  **geometry_options(face_model, flame_dir))
            paths = write_run(result, output, config=config, extractor=extractor)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{image}[/]: {config.name}, extractor {extractor}, {time.perf_counter() - start:.1f} s")
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@train_app.command("prior")
def train_prior_command(
    sources: list[Path] = typer.Argument(..., help="datasets of mkdata build (their non-makeup faces), or folders of "
                                                   "mkdata run / decompose outputs of bare faces"),
    output: Path = typer.Option(..., "-o", "--output", help="natural-colours JSON (use it as --extractor prior:FILE.json)"),
    where: str = typer.Option("label == 'non-makeup'", "--where", help="which rows of a dataset are bare faces"),
    name: Optional[str] = typer.Option(None, "--name", help="what the faces are, recorded in the file (default: the paths)"),
) -> None:
    """Measure the natural colours of bare faces (lips, eye sockets, cheeks) that the default
    extractor compares a face against."""
    try:
        check_output_file(output)
        import torch

        from mkdata.dataset.catalog import bare_face_textures
        from mkdata.makeup.natural_colours import measure_natural_colours
        from mkdata.uv.layout import load_layout, rasterize_layout

        if output.exists() and output.is_dir():
            raise MkdataError("is a folder, give a file name", output)
        rasters = {}

        def faces():
            for name, albedo, visibility, layout in bare_face_textures(sources, where=where):
                key = (layout, albedo.shape[0])
                if key not in rasters:
                    rasters[key] = rasterize_layout(load_layout(layout), albedo.shape[0])
                vis = None if visibility is None else torch.from_numpy(visibility.copy())
                yield torch.from_numpy(albedo.transpose(2, 0, 1).copy()), rasters[key], vis

        with console.status("measuring bare faces"):
            natural = measure_natural_colours(faces(), source=name or ", ".join(str(s) for s in sources))
        output.parent.mkdir(parents=True, exist_ok=True)
        natural.save(output)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: natural colours of {natural.faces} bare faces")


@train_app.command("extractor")
def train_extractor_command(
    sources: list[Path] = typer.Argument(None, help="datasets of mkdata build, or mkdata decompose outputs (folders with materials.exr; makeup / non-makeup in the path labels them)"),
    output: Path = typer.Option(..., "-o", "--output", help="checkpoint file"),
    epochs: int = typer.Option(1, "--epochs", help="passes over the makeup albedos (100 steps per epoch without data)"),
    steps: Optional[int] = typer.Option(None, "--steps", help="total steps (overrides --epochs)"),
    synthetic_ratio: float = typer.Option(0.5, "--synthetic-ratio", help="share of steps on synthetic makeup with ground truth"),
    uv_size: int = typer.Option(128, "--uv-size"),
    batch_size: int = typer.Option(2, "--batch-size"),
    seed: int = typer.Option(0, "--seed"),
    checkpoint_every: int = typer.Option(50, "--checkpoint-every"),
    augment_bare: bool = typer.Option(False, "--augment-bare/--no-augment-bare",
                                      help="also show E the bare faces mirrored and in other skin tones"),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="continue from the checkpoint when it exists"),
    device: str = DEVICE,
) -> None:
    """Train the makeup extractor E (paper Sec. 3.3) on albedos and synthetic makeup."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_file(output)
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
                                 seed=seed, checkpoint_every=checkpoint_every, augment_bare=augment_bare)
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
    extractor: str = typer.Option("prior:dataset", "--extractor", help=BUILD_EXTRACTOR_HELP),
    bare_min_faces: int = typer.Option(10, "--bare-min-faces", help="prior:dataset: fewest non-makeup faces for the subspaces"),
    bare_components: int = typer.Option(20, "--bare-components", help="prior:dataset: most components of a subspace (and at most half its faces)"),
    bare_folds: int = typer.Option(5, "--bare-folds", help="prior:dataset: folds of the non-makeup faces (each held out of its subspace)"),
    bare_flip: bool = typer.Option(True, "--bare-flip/--no-bare-flip", help="prior:dataset: also fit the mirrored faces"),
    workers: Optional[int] = typer.Option(None, "--workers", help="worker processes / Ray tasks at once (default: CPU cores)"),
    executor: str = typer.Option("local", "--executor", help="local (processes) or ray"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="connect to this Ray cluster instead of starting one"),
    gpus_per_task: float = typer.Option(0.0, "--gpus-per-task", help="GPUs each Ray task declares"),
    limit: Optional[int] = typer.Option(None, "--limit", help="build at most N new samples"),
    device: str = DEVICE,
    force: bool = typer.Option(False, "--force", help="rebuild every sample"),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="rebuild the failed samples (failures of the machine "
                                      "-- a full disk, memory, a worker that died -- are retried without it)"),
    verify: bool = typer.Option(False, "--verify", help="check the sha256 of every reused sample's files (sizes are always checked)"),
    strict: bool = typer.Option(False, "--strict", help="exit 1 when any sample failed"),
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
) -> None:
    """Build a UV makeup dataset: EXR materials, thumbnails and a Parquet catalog per sample."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    try:
        check_output_folder(output)
        from mkdata.dataset.build import build_dataset

        dev = resolve_device(device)
        if face_model not in ("mediapipe", "flame") or (face_model == "flame") != (flame_dir is not None):
            raise MkdataError("--face-model flame goes with --flame-dir DIR (and mediapipe without it)")
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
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

            def on_reextract(todo: int):
                console.print(f"re-extracting {todo} samples with {extractor}")
                task = bar.add_task("extract", total=todo, last="")
                return lambda row: bar.update(task, advance=1, last=row["source_path"])

            summary = build_dataset(source, output, layout=layout, pipeline=pipeline, extractor=extractor,
                                    workers=workers, executor=executor, ray_address=ray_address,
                                    gpus_per_task=gpus_per_task, limit=limit, device=dev, force=force,
                                    retry_failed=retry_failed, verify=verify, on_ingest=on_ingest, on_row=on_row,
                                    on_reextract=on_reextract, bare_min_faces=bare_min_faces,
                                    bare_components=bare_components, bare_folds=bare_folds, bare_flip=bare_flip,
                                    flame_dir=flame_dir if face_model == "flame" else None)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: {summary.ok} ok, {summary.failed} failed, {summary.skipped} skipped "
              f"({summary.built} built, {summary.reused} reused, {summary.reextracted} re-extracted) in {summary.seconds:.1f} s")
    bare = summary.bare_subspace
    if bare is not None:
        if bare["used"]:
            held = [v for k, v in bare["parts"].items() if k != "full"]
            span = lambda key: f"{min(v[key] for v in held)}-{max(v[key] for v in held)}"  # noqa: E731
            out.print(f"bare-skin subspaces of {bare['faces']} non-makeup faces: full (K={bare['parts']['full']['components']}) "
                      f"and {bare['folds']} with one fold held out ({span('faces')} faces, K={span('components')}): {output}/models")
        else:
            out.print(f"[yellow]no bare-skin subspace[/] ({bare['reason']}): the plain prior, a smooth skin model")
    for failure in summary.reextract_failures[:20]:
        out.print(f"  [red]not re-extracted[/] {failure['source_path']}: {failure['error']}")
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
    where: Optional[str] = typer.Option(None, "--where", help="filter (mkdata's own grammar, docs/datasets.md), e.g. \"label == 'makeup' and recon_rmse < 0.05\""),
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
    where: Optional[str] = typer.Option(None, "--where", help="filter over the catalog (docs/datasets.md: the --where grammar)"),
    max_samples: int = typer.Option(200, "--max-samples", help="samples shown with thumbnails"),
    sort: str = typer.Option("id", "--sort", help="catalog column, '-' prefix for descending (e.g. -recon_rmse)"),
    inline: bool = typer.Option(False, "--inline", help="one self-contained file (thumbnails inlined) instead of the page and REPORT_files/"),
) -> None:
    """Write the dataset's HTML page: histograms of the quality metrics, the samples with their
    thumbnails (in REPORT_files/ beside the page), failures and source problems by kind."""
    try:
        check_output_file(output)
        from mkdata.dataset.report import write_report

        path = write_report(dataset, output, where=where, max_samples=max_samples, sort=sort, inline=inline)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{path}[/]")


@model_app.command("fit")
def model_fit(
    dataset: Path = typer.Argument(..., help="dataset folder of mkdata build"),
    output: Path = typer.Option(..., "-o", "--output", help="model file (.npz)"),
    kind: str = typer.Option("residual", "--kind", help="residual (paper), alpha (follow-up) or albedo (bare skin)"),
    components: int = typer.Option(20, "--components", help="K"),
    where: Optional[str] = typer.Option(None, "--where", help="filter selecting catalog rows (docs/datasets.md: the --where grammar)"),
    uv_size: Optional[int] = typer.Option(None, "--uv-size", help="fit at this texture size (default: the dataset's)"),
    holdout: float = typer.Option(0.1, "--holdout", help="fraction of samples held out for the error curve"),
    batch_size: int = typer.Option(64, "--batch-size", help="samples per incremental step (memory bound)"),
    augment_flip: bool = typer.Option(False, "--augment-flip", help="also fit the mirrored textures"),
    strict: bool = typer.Option(False, "--strict", help="stop at a sample whose files cannot be read (default: skip it with a warning)"),
) -> None:
    """Fit a PCA model out of core on the ok samples of a dataset."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_file(output)
        from mkdata.model.makeup_model import fit_dataset
        from mkdata.model.sheets import save_components_sheet, save_curve_png

        with Progress(TextColumn(f"fit {kind}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console) as bar:
            task = bar.add_task("fit", total=None)
            model = fit_dataset(dataset, kind=kind, n_components=components, where=where, uv_size=uv_size,
                                holdout=holdout, batch_size=batch_size, augment_flip=augment_flip, strict=strict,
                                progress=lambda done, total: bar.update(task, completed=done, total=total))
        for sample_id, reason in model.meta.get("skipped", {}).items():
            console.print(f"[yellow]mkdata: warning:[/] sample {sample_id} skipped: {reason}", highlight=False, soft_wrap=True)
        path = model.save(output)
        sheet = save_components_sheet(model, output.with_suffix(".components.png"))
        curve = model.meta.get("holdout_rmse_by_k")
        plot = save_curve_png({kind: curve}, output.with_suffix(".curve.png")) if curve else None
    except MkdataError as error:
        fail(error)
        return
    info = model.info()
    out.print(f"[green]{path}[/]: {kind}, {info['n_components']} components from {info['samples']} samples "
              f"({info['holdout']} held out), {info['cumulative'][-1]:.3f} of the variance, {model.meta['fit_seconds']:.1f} s")
    out.print(f"  {sheet}" + (f"\n  {plot}" if plot else ""))


@model_app.command("info")
def model_info(model: Path = typer.Argument(..., help="model file")) -> None:
    """Print a model's metadata and explained variance."""
    try:
        from mkdata.model.makeup_model import MakeupModel

        info = MakeupModel.load(model).info()
    except MkdataError as error:
        fail(error)
        return
    out.print_json(json.dumps(info, default=str))


@model_app.command("sample")
def model_sample(
    model: Path = typer.Argument(..., help="model file"),
    n: int = typer.Option(16, "-n", help="number of samples"),
    output: Path = typer.Option(..., "-o", "--output", help="folder"),
    seed: int = typer.Option(0, "--seed"),
    scale: float = typer.Option(1.0, "--scale", help="standard deviations of the code distribution"),
) -> None:
    """Draw random textures: an EXR each (the model texture and the made-up albedo) and a sheet."""
    try:
        check_output_folder(output)
        import numpy as np

        from mkdata.io.exr import write_exr
        from mkdata.model.makeup_model import MakeupModel
        from mkdata.model.sheets import save_components_sheet, save_samples_sheet

        m = MakeupModel.load(model)
        textures = m.sample(n, random_state=seed, scale=scale)
        albedos = m.made_up(textures)
        output.mkdir(parents=True, exist_ok=True)
        for i, (texture, albedo) in enumerate(zip(textures, albedos)):
            layers = {"albedo": albedo.transpose(1, 2, 0)}
            if m.kind == "residual":
                layers["makeup_blend"] = texture.transpose(1, 2, 0)
            elif m.kind == "alpha":
                a = np.clip(texture[3:4], 1e-4, 1)
                layers["makeup_blend"] = texture[:3].transpose(1, 2, 0)
                layers["alpha"] = (1 - np.clip(texture[3:4], 0, 1)).transpose(1, 2, 0)
                layers["makeup"] = np.clip(texture[:3] / a, 0, 1).transpose(1, 2, 0)
            write_exr(output / f"sample_{i:03d}.exr", layers, kind="materials",
                      attributes={"mkdata:uv_layout": m.meta.get("uv_layout", ""), "mkdata:model": model.name})
        sheet = save_samples_sheet(m, textures, output / "samples.png")
        components = save_components_sheet(m, output / "components.png")
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: {n} samples; {sheet}; {components}")


@app.command()
def reconstruct(
    image: Path = IMAGE,
    model: Path = typer.Option(..., "--model", help="residual or alpha makeup model (mkdata model fit)"),
    albedo_model: Optional[Path] = typer.Option(None, "--albedo-model", help="bare-skin albedo model (--kind albedo); built-in prior when absent"),
    output: Path = OUTPUT,
    pipeline: str = typer.Option("preview", "--pipeline", help="preset of the unwrap"),
    iterations: int = typer.Option(300, "--iterations"),
    device: str = DEVICE,
) -> None:
    """Fit a portrait with the makeup model (D' = D + D^m), and without it for comparison."""
    try:
        check_output_folder(output)
        from mkdata.config import load_pipeline
        from mkdata.model.makeup_model import MakeupModel
        from mkdata.model.reconstruct import ReconstructSettings, fit_with_makeup
        from mkdata.model.write import write_reconstruction
        from mkdata.priors import builtin_prior, load_albedo_prior
        from mkdata.steps.unwrap import unwrap_portrait

        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        makeup = MakeupModel.load(model)
        with console.status(f"fitting {image.name}"):
            unwrapped = unwrap_portrait(image, config=config, device=dev)
            prior = load_albedo_prior(albedo_model, unwrapped.raster) if albedo_model else builtin_prior(unwrapped.raster)
            settings = ReconstructSettings(iterations=iterations)
            with_model = fit_with_makeup(unwrapped.texture, unwrapped.raster, prior, makeup, settings)
            without = fit_with_makeup(unwrapped.texture, unwrapped.raster, prior, None, settings)
            paths, comparison = write_reconstruction(unwrapped, with_model, without, output, model=makeup, model_path=model)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{output}[/]: photometric error with / without the makeup model")
    for region, row in comparison.items():
        out.print(f"  {region:14s} {row['with_model']:.4f} / {row['without_model']:.4f}")
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


def _regions(value: Optional[str]) -> Optional[list]:
    return [r.strip() for r in value.split(",") if r.strip()] if value else None


@app.command()
def transfer(
    source: Path = typer.Argument(..., help="portrait to make up (image, or folder of mkdata run)"),
    reference: Path = typer.Argument(..., help="portrait whose makeup to take (image, or folder of mkdata run)"),
    output: Path = OUTPUT,
    regions: Optional[str] = typer.Option(None, "--regions", help="comma-separated: lips, eyes, cheeks, skin (default all)"),
    amount: float = typer.Option(1.0, "--amount", help="makeup opacity scale"),
    model: Optional[Path] = typer.Option(None, "--model", help="alpha makeup model: fills what the reference did not show"),
    pipeline: str = typer.Option("preview", "--pipeline", help="preset used when an image is given"),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    composite: str = COMPOSITE,
) -> None:
    """Illumination-aware makeup transfer: the reference's makeup under the source's lighting."""
    try:
        check_output_folder(output)
        from mkdata.apps.portrait import ensure_decomposed
        from mkdata.apps.transfer import transfer_makeup
        from mkdata.apps.write import write_edit

        check_composite(composite)
        with console.status("decomposing"):
            src = ensure_decomposed(source, output / "source", pipeline=pipeline, extractor=extractor)
            ref = ensure_decomposed(reference, output / "reference", pipeline=pipeline, extractor=extractor)
        makeup_model = None
        if model is not None:
            from mkdata.model.makeup_model import MakeupModel

            makeup_model = MakeupModel.load(model)
        result = transfer_makeup(src, ref, regions=_regions(regions), amount=amount, model=makeup_model, composite=composite)
        paths = write_edit(src, result, output, name="transfer", reference=ref)
    except MkdataError as error:
        fail(error)
        return
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@app.command()
def edit(
    target: Path = typer.Argument(..., help="image, or folder of mkdata run"),
    output: Path = OUTPUT,
    sigma: float = typer.Option(0.0, "--sigma", help="A_sigma = clamp(A + sigma, 0, 1): 1 removes the makeup"),
    scale: float = typer.Option(1.0, "--scale", help="makeup opacity scale"),
    lerp: Optional[Path] = typer.Option(None, "--lerp", help="another portrait (image or run folder) to blend towards"),
    t: float = typer.Option(0.5, "--t", help="blend amount of --lerp"),
    relight: Optional[str] = typer.Option(None, "--relight", help="SH.json (a lighting.json) or a preset: front, left, right, top, ambient"),
    sequence: int = typer.Option(0, "--sequence", help="also write a removal sequence of N steps (sigma 0..1)"),
    pipeline: str = typer.Option("preview", "--pipeline", help="preset used when an image is given"),
    composite: str = COMPOSITE,
) -> None:
    """Interpolate, remove, scale or blend makeup and relight, keeping the illumination otherwise."""
    try:
        check_output_folder(output)
        from mkdata.apps.edit import edit_makeup, load_lighting, removal_sequence
        from mkdata.apps.portrait import ensure_decomposed
        from mkdata.apps.write import write_edit, write_sequence

        check_composite(composite)
        with console.status("decomposing"):
            portrait = ensure_decomposed(target, output / "input", pipeline=pipeline)
            other = ensure_decomposed(lerp, output / "lerp", pipeline=pipeline) if lerp else None
        light = load_lighting(relight) if relight else None
        result = edit_makeup(portrait, sigma=sigma, scale=scale, lerp=other, t=t, relight=light, composite=composite)
        paths = write_edit(portrait, result, output, name="edited")
        if sequence:
            frames = removal_sequence(portrait, sequence, composite=composite)
            paths["sequence"] = write_sequence(portrait, frames, output / "removal.png")
    except MkdataError as error:
        fail(error)
        return
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}")


@app.command()
def export(
    folder: Path = typer.Argument(..., help="folder of mkdata run"),
    output: Path = OUTPUT,
    file_format: Optional[str] = typer.Option(None, "--format", help="obj or glb (default: from the file name)"),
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
        out.print(f"  {path}")


def _write_report(report: dict, output: Path, root: Optional[Path] = None) -> None:
    from mkdata.evaluation.html import write_eval_html

    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.tmp")
    tmp.write_text(json.dumps(report, indent=1, default=str))
    tmp.replace(output)
    page = write_eval_html(report, output.with_suffix(".html"), root=root)
    out.print(f"[green]{output}[/] and {page}")
    for name, s in report.get("summary", {}).items():
        out.print(f"  {name:28s} median {s['median']:.4f}  p90 {s['p90']:.4f}  max {s['max']:.4f}  (n={s['n']})")


def _progress_bar(label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                    TimeElapsedColumn(), console=console)


def _geometry_sources(bases: Optional[Path]):
    from mkdata.evaluation.synthetic import default_geometry_sources, portraits_in

    if bases is not None:
        if not bases.is_dir():
            raise MkdataError("--bases is not a folder", bases)
        return portraits_in(bases)
    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    return default_geometry_sources(shared if shared.is_dir() else None)


@eval_app.command("synthetic")
def eval_synthetic(
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json (an .html page is written beside it)"),
    bases: Optional[Path] = typer.Option(None, "--bases", help="folder of portraits whose geometries are used"),
    n: int = typer.Option(12, "--n", help="synthetic portraits"),
    seed: int = typer.Option(0, "--seed"),
    pipeline: str = typer.Option("preview", "--pipeline"),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
) -> None:
    """Synthetic portraits with known makeup, lighting and specular through the whole pipeline."""
    try:
        check_output_file(output)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.synthetic import evaluate_synthetic

        config = load_pipeline(pipeline)
        with _progress_bar("eval synthetic") as bar:
            task = bar.add_task("eval", total=n, last="")
            report = evaluate_synthetic(config, _geometry_sources(bases), n=n, seed=seed, extractor=extractor,
                                        sheets=output.with_suffix("").with_name(output.stem + "-sheets"),
                                        progress=lambda i, t, row: bar.update(task, completed=i, last=f"albedo {row['albedo_rmse']:.3f}"))
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
    except MkdataError as error:
        fail(error)


@eval_app.command("relight")
def eval_relight(
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    bases: Optional[Path] = typer.Option(None, "--bases", help="folder of portraits whose geometries are used"),
    faces: int = typer.Option(3, "--faces"),
    lightings: int = typer.Option(3, "--lightings"),
    seed: int = typer.Option(0, "--seed"),
    pipeline: str = typer.Option("preview", "--pipeline"),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
) -> None:
    """Each synthetic face under several lightings: the spread of albedo, bare skin and makeup."""
    try:
        check_output_file(output)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.synthetic import evaluate_relight

        config = load_pipeline(pipeline)
        with _progress_bar("eval relight") as bar:
            task = bar.add_task("eval", total=faces, last="")
            report = evaluate_relight(config, _geometry_sources(bases), faces=faces, lightings=lightings, seed=seed,
                                      extractor=extractor, progress=lambda i, t, row: bar.update(task, completed=i))
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
    except MkdataError as error:
        fail(error)


def _real_dataset(path: Path, output: Path, pipeline: str, workers: Optional[int], limit: Optional[int]) -> Path:
    from mkdata.evaluation.real import as_dataset

    if not path.is_dir():
        raise MkdataError("not a folder or dataset", path)
    if (path / "catalog").exists():
        return path
    work = output.with_name(output.stem + "-dataset")
    with _progress_bar("build") as bar:
        task = bar.add_task("build", total=None, last="")
        return as_dataset(path, work, pipeline=pipeline, workers=workers, limit=limit,
                          on_row=lambda row: bar.update(task, advance=1, last=row["source_path"]))


@eval_app.command("real")
def eval_real(
    source: Path = typer.Argument(..., help="dataset of mkdata build, or a folder of portraits (built first)"),
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    pipeline: str = typer.Option("preview", "--pipeline", help="preset when a folder is built"),
    workers: Optional[int] = typer.Option(None, "--workers"),
    limit: Optional[int] = typer.Option(None, "--limit"),
) -> None:
    """The paper's Table 1 protocol: portrait vs render in the image skin (coarse, +specular, final)."""
    try:
        check_output_file(output)
        from mkdata.evaluation.real import evaluate_real

        dataset = _real_dataset(source, output, pipeline, workers, limit)
        report = evaluate_real(dataset)
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output, root=dataset)
    except MkdataError as error:
        fail(error)


@eval_app.command("false-makeup")
def eval_false_makeup(
    source: Path = typer.Argument(..., help="dataset, or a folder of non-makeup portraits (built first)"),
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    pipeline: str = typer.Option("preview", "--pipeline"),
    workers: Optional[int] = typer.Option(None, "--workers"),
    limit: Optional[int] = typer.Option(None, "--limit"),
    threshold: float = typer.Option(0.02, "--threshold", help="mean 1 - A over skin counted as false makeup"),
) -> None:
    """Makeup coverage the extractor reports on non-makeup faces."""
    try:
        check_output_file(output)
        from mkdata.evaluation.real import evaluate_false_makeup

        dataset = _real_dataset(source, output, pipeline, workers, limit)
        report = evaluate_false_makeup(dataset, threshold)
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output, root=dataset)
        out.print(f"  faces over {threshold}: {report['faces_over_threshold']} of {report['n']}")
    except MkdataError as error:
        fail(error)


@eval_app.command("removal")
def eval_removal(
    folder: Path = typer.Argument(..., help="folder of bare portraits (its images/non-makeup/ when it has an MT-style layout)"),
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json (the cases go beside it, in REPORT-cases/)"),
    pipeline: str = PIPELINE,
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    composite: str = COMPOSITE,
    looks: int = typer.Option(1, "--looks", help="painted looks per portrait"),
    seed: int = typer.Option(0, "--seed"),
    limit: Optional[int] = typer.Option(None, "--limit", help="first N portraits"),
    false_makeup: bool = typer.Option(True, "--false-makeup/--no-false-makeup", help="also run each unpainted portrait"),
    device: str = DEVICE,
) -> None:
    """Makeup painted in image space on bare portraits, then mkdata run + edit --sigma 1: removal
    error against doing nothing, and the opacity found per product (lips, eyes, cheeks)."""
    try:
        check_output_file(output)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.removal import bare_portraits, evaluate_removal
        from mkdata.steps.extract import resolve_extractor_spec

        check_composite(composite)
        if not folder.is_dir():
            raise MkdataError("not a folder", folder)
        if not bare_portraits(folder):
            raise MkdataError("no portraits in this folder", folder)
        if looks < 1:
            raise MkdataError(f"--looks must be >= 1, got {looks}")
        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        extractor = resolve_extractor_spec(extractor)
        work = output.with_name(output.stem + "-cases")
        n = len(bare_portraits(folder)[:limit]) * looks
        with _progress_bar("eval removal") as bar:
            task = bar.add_task("eval", total=n, last="")
            report = evaluate_removal(folder, work, config=config, extractor=extractor, composite=composite, looks=looks,
                                      seed=seed, limit=limit, false_makeup=false_makeup, device=dev,
                                      progress=lambda i, t, row: bar.update(task, completed=i, last=row["case"]))
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
        for key, ok in report["targets_met"].items():
            out.print(f"  target {key:22s} {report['targets'][key]:10s} {'met' if ok else 'MISSED'}")
    except MkdataError as error:
        fail(error)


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
        check_output_file(output)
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
    from mkdata.runtime import keep_freed_memory

    keep_freed_memory()
    try:
        app()
    except KeyboardInterrupt:
        console.print("[red]interrupted[/]")
        sys.exit(130)


if __name__ == "__main__":
    main()
