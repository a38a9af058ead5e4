"""mkdata train: natural colours of bare faces, the learned coverage, the learned extractor E."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import (
    DEVICE,
    THREADS,
    console,
    fail,
    out,
    plain,
    resolve_device,
    train_app,
)
from mkdata.errors import MkdataError, check_number
from mkdata.io.files import check_output_file
from mkdata.runtime import share_cpus


@train_app.command("prior")
def train_prior_command(
    sources: list[Path] = typer.Argument(
        ...,
        help="datasets of mkdata build (their non-makeup faces), or folders of "
        "mkdata run / decompose outputs of bare faces",
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="natural-colours JSON (use it as --extractor prior:FILE.json)"
    ),
    where: str = typer.Option(
        "label == 'non-makeup'", "--where", help="which rows of a dataset are bare faces"
    ),
    name: Optional[str] = typer.Option(
        None, "--name", help="what the faces are, recorded in the file (default: the paths)"
    ),
) -> None:
    """Measure the natural colours of bare faces (lips, eye sockets, cheeks) that the default
    extractor compares a face against."""
    try:
        check_output_file(output)
        from mkdata.dataset.textures import bare_face_albedos
        from mkdata.makeup.training import measure_natural_colours

        if output.exists() and output.is_dir():
            raise MkdataError("is a folder, give a file name", output)
        with console.status("measuring bare faces"):
            natural = measure_natural_colours(
                bare_face_albedos(sources, where=where),
                source=name or ", ".join(str(s) for s in sources),
            )
        output.parent.mkdir(parents=True, exist_ok=True)
        natural.save(output)
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{plain(output)}[/]: natural colours of {natural.faces} bare faces")


@train_app.command("extractor")
def train_extractor_command(
    sources: list[Path] = typer.Argument(
        None,
        help="datasets of mkdata build, or mkdata decompose outputs (folders with materials.exr; "
        "makeup / non-makeup in the path labels them)",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="checkpoint file"),
    epochs: int = typer.Option(
        1, "--epochs", help="passes over the makeup albedos (100 steps per epoch without data)"
    ),
    steps: Optional[int] = typer.Option(None, "--steps", help="total steps (overrides --epochs)"),
    synthetic_ratio: float = typer.Option(
        0.5, "--synthetic-ratio", help="share of steps on synthetic makeup with ground truth"
    ),
    uv_size: int = typer.Option(128, "--uv-size", help="texture size E is trained at"),
    batch_size: int = typer.Option(2, "--batch-size", help="albedos per step"),
    seed: int = typer.Option(
        0, "--seed", help="random seed of the batches and the synthetic makeup"
    ),
    checkpoint_every: int = typer.Option(
        50,
        "--checkpoint-every",
        help="steps between checkpoints written (--resume continues there)",
    ),
    augment_bare: bool = typer.Option(
        False,
        "--augment-bare/--no-augment-bare",
        help="also show E the bare faces mirrored and in other skin tones",
    ),
    resume: bool = typer.Option(
        True, "--resume/--no-resume", help="continue from the checkpoint when it exists"
    ),
    device: str = DEVICE,
) -> None:
    """Train the makeup extractor E (paper Sec. 3.3) on albedos and synthetic makeup."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_file(output)
        from mkdata.dataset.textures import load_albedo_folders
        from mkdata.makeup.training import TrainSettings, train_extractor
        from mkdata.uv.layout import load_layout, rasterize_layout

        dev = resolve_device(device)
        check_number("--epochs", epochs, at_least=1)
        # the options are checked here, before the albedos are read; the steps follow from them
        settings = TrainSettings(
            uv_size=uv_size,
            steps=steps if steps is not None else epochs,
            batch_size=batch_size,
            synthetic_ratio=synthetic_ratio,
            seed=seed,
            checkpoint_every=checkpoint_every,
            augment_bare=augment_bare,
        )
        raster = rasterize_layout(load_layout(), uv_size, device="cpu")
        data = load_albedo_folders(list(sources or []), raster)
        per_epoch = max(1, -(-len(data.makeup) // batch_size)) if data.makeup else 100
        total = steps if steps is not None else epochs * per_epoch
        settings = replace(settings, steps=total)
        console.print(
            f"{len(data.makeup)} makeup and {len(data.bare)} bare albedos; {total} steps at "
            f"{uv_size}x{uv_size}"
        )
        with Progress(
            TextColumn("train E"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} {task.fields[loss]}"),
            TimeElapsedColumn(),
            console=console,
        ) as bar:
            task = bar.add_task("train", total=total, loss="")

            def progress(step: int, total_steps: int, losses: dict) -> None:
                shown = (
                    f"G {losses['generator']:.3f} D {losses['discriminators']:.3f}"
                    if "generator" in losses
                    else "resumed"
                )
                bar.update(task, completed=step, loss=shown)

            last = train_extractor(
                data, raster, settings, output, device=dev, resume=resume, progress=progress
            )
    except MkdataError as error:
        fail(error)
        return
    losses = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if k != "step")
    out.print(
        f"[green]{plain(output)}[/]: step {last.get('step', 0)}"
        + (
            f"; losses {losses}"
            if losses
            else f", the {total} steps asked for were done already (--no-resume starts again)"
        )
    )


@train_app.command("coverage")
def train_coverage_command(
    folders: list[Path] = typer.Argument(
        ...,
        help="one or more folders of bare portraits (each one's images/non-makeup/ when it has "
        "an MT-style layout); several collections train one network",
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="checkpoint file (use it as --extractor FILE)"
    ),
    work: Optional[Path] = typer.Option(
        None,
        "--work",
        help="where the painted photos and their runs go (default: OUTPUT-cases/; with several "
        "folders, one subfolder K-NAME each); runs already there for the same image and preset "
        "are reused",
    ),
    pipeline: str = typer.Option(
        "preview", "--pipeline", help="preset the portraits are decomposed with"
    ),
    looks: int = typer.Option(3, "--looks", help="painted looks per portrait"),
    painter: list[str] = typer.Option(
        ["wide"],
        "--painter",
        help="NAME[:LOOKS[:SEED]], repeatable (LOOKS and SEED default to --looks and --seed). "
        "wide: drawn shapes, colours and opacities far wider than the evaluation's, with "
        "eyeliner; eval: the looks mkdata eval removal paints (it paints with seed 0)",
    ),
    seed: int = typer.Option(1, "--seed", help="seed of the looks"),
    limit: Optional[int] = typer.Option(None, "--limit", help="first N portraits of each folder"),
    steps: int = typer.Option(3000, "--steps", help="optimisation steps"),
    training_seed: int = typer.Option(
        0,
        "--training-seed",
        help="seed of the network's initial weights and of its batches (one training of another "
        "seed is another draw: docs/extraction.md gives the spread)",
    ),
    flip: float = typer.Option(
        0.0,
        "--flip",
        help="probability that a training example is mirrored left to right (a face lit from "
        "the other side; the UV layout is its own mirror image)",
    ),
    mix_bare: float = typer.Option(
        0.0,
        "--mix-bare",
        help="probability that a bare training example wears another bare face's natural lips, "
        "eye sockets or cheeks (relative to its skin tone), still as a bare face",
    ),
    lips: str = typer.Option(
        "agree",
        "--lips",
        help="where the checkpoint's extractor takes the lips from: agree (the network's "
        "lipstick, and where it sees some, the larger of it and the prior extractor's whole-lip "
        "test), prior (the whole-lip test alone) or network (the network alone)",
    ),
    eyes: str = typer.Option(
        "union",
        "--eyes",
        help="where the checkpoint's extractor takes the eye surrounds from: union (texel by "
        "texel the larger of the network's eyeshadow and the prior extractor's eye test: more "
        "real eyeshadow found, a recall that does not hang on one training, a little more false "
        "makeup) or network (the network's eyeshadow alone)",
    ),
    bare: str = typer.Option(
        "mean",
        "--bare",
        help="where the checkpoint's extractor takes the bare skin under the products from: "
        "network (its removal head), prior (the skin tone, natural colours and subspace, with "
        "the exact blend) or mean (the mean of the two); the head is trained either way",
    ),
    removal_target: str = typer.Option(
        "photo",
        "--removal-target",
        help="what the removal head learns to reach on a painted face: photo (the albedo that "
        "under the run's own shading and specular gives back the unpainted photo) or bare_run "
        "(the albedo of the unpainted photo's own run)",
    ),
    device: str = DEVICE,
    threads: Optional[int] = THREADS,
) -> None:
    """Learn where lipstick, eyeshadow and blush lie on refined albedos: paint looks on bare
    portraits in image space, decompose them, train the coverage network on the pairs."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_file(output)
        share_cpus(threads)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.painted_looks import collection_examples, parse_painters
        from mkdata.evaluation.removal import checked_bare_portraits
        from mkdata.io.checkpoints import save_checkpoint
        from mkdata.makeup.coverage import CoverageSettings
        from mkdata.makeup.coverage_training import train_coverage
        from mkdata.uv.layout import load_layout, rasterize_layout

        check_number("--looks", looks, at_least=1)
        check_number("--steps", steps, at_least=1)
        check_number("--limit", limit, at_least=1)
        paths = [p for folder in folders for p in checked_bare_portraits(folder)[:limit]]
        painters = parse_painters(painter, looks, seed)
        # bad settings fail here, before any run
        settings = CoverageSettings(
            steps=steps,
            lips=lips,
            eyes=eyes,
            bare=bare,
            removal_target=removal_target,
            seed=training_seed,
            flip=flip,
            mix_bare=mix_bare,
        )
        if output.is_dir():
            raise MkdataError("is a folder, give a file name", output)
        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        work = work or output.with_name(output.stem + "-cases")
        n = len(paths) * sum(k + 1 for _, k, _ in painters)
        columns = (
            BarColumn(),
            TextColumn("{task.completed}/{task.total} {task.fields[last]}", markup=False),
        )
        with Progress(
            TextColumn("paint + run"), *columns, TimeElapsedColumn(), console=console
        ) as bar:
            task = bar.add_task("runs", total=n, last="")
            examples, about = collection_examples(
                folders,
                work,
                painters,
                config=config,
                limit=limit,
                device=dev,
                progress=lambda i, t, name: bar.update(task, completed=i, last=name),
            )
        raster = rasterize_layout(load_layout(), examples[0].albedo.shape[-1])
        # the training computes with one thread count from start to end, recorded in the
        # checkpoint: at another count the same runs train another network
        train_threads = share_cpus(threads)  # --threads, or this process's share of the cores now
        share_cpus(train_threads)  # held from here on
        with Progress(TextColumn("train"), *columns, TimeElapsedColumn(), console=console) as bar:
            task = bar.add_task("train", total=steps, last="")
            state = train_coverage(
                examples,
                raster,
                settings,
                device=dev,
                about=about,
                progress=lambda i, t, loss: bar.update(task, completed=i, last=f"L1 {loss:.4f}"),
            )
        save_checkpoint(output, state)
    except MkdataError as error:
        fail(error)
        return
    info = state["about"]
    out.print(
        f"[green]{plain(output)}[/]: coverage of {info['faces']} "
        f"face{'s' if info['faces'] != 1 else ''}, {info['painted']} painted "
        f"look{'s' if info['painted'] != 1 else ''} "
        f"(final loss {info['final_loss']:.4f}); bare-skin subspace: "
        f"{info.get('bare_subspace', 'none')}; bare skin under the makeup: {settings.bare}; "
        f"use it as --extractor {output}"
    )
