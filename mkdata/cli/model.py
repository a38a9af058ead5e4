"""PCA makeup models (paper Sec. 6.1): fit, info, sample; reconstruction."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import (
    DEVICE,
    IMAGE,
    OUTPUT,
    THREADS,
    app,
    console,
    face_setup,
    fail,
    model_app,
    out,
    plain,
    resolve_device,
)
from mkdata.errors import MkdataError, check_number
from mkdata.io.files import check_output_file, check_output_folder
from mkdata.runtime import share_cpus


@model_app.command("fit")
def model_fit(
    dataset: str = typer.Argument(
        ..., help="dataset of mkdata build: a folder or s3://bucket/prefix"
    ),
    output: Path = typer.Option(..., "-o", "--output", help="model file (.npz)"),
    kind: str = typer.Option(
        "residual", "--kind", help="residual (paper), alpha (follow-up) or albedo (bare skin)"
    ),
    components: int = typer.Option(20, "--components", help="K"),
    where: Optional[str] = typer.Option(
        None,
        "--where",
        help="filter selecting catalog rows (docs/datasets.md: the --where grammar)",
    ),
    uv_size: Optional[int] = typer.Option(
        None, "--uv-size", help="fit at this texture size (default: the dataset's)"
    ),
    holdout: float = typer.Option(
        0.1, "--holdout", help="fraction of samples held out for the error curve"
    ),
    batch_size: int = typer.Option(
        64, "--batch-size", help="samples per incremental step (memory bound)"
    ),
    augment_flip: bool = typer.Option(
        False, "--augment-flip", help="also fit the mirrored textures"
    ),
    strict: bool = typer.Option(
        False,
        "--strict",
        help="stop at a sample whose files cannot be read (default: skip it with a warning)",
    ),
) -> None:
    """Fit a PCA model out of core on the ok samples of a dataset."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    try:
        check_output_file(output)
        from mkdata.dataset.model_fit import check_fit_options, fit_dataset
        from mkdata.model.sheets import save_components_sheet, save_curve_png

        check_fit_options(components, uv_size, holdout, batch_size)

        bar = Progress(
            TextColumn(f"fit {kind}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        )
        tasks: list = []

        def progress(done: int, total: int) -> None:
            # the bar appears with the first texture read, not before the dataset's checks
            if not tasks:
                bar.start()
                tasks.append(bar.add_task("fit", total=total))
            bar.update(tasks[0], completed=done, total=total)

        try:
            model = fit_dataset(
                dataset,
                kind=kind,
                n_components=components,
                where=where,
                uv_size=uv_size,
                holdout=holdout,
                batch_size=batch_size,
                augment_flip=augment_flip,
                strict=strict,
                progress=progress,
            )
        finally:
            bar.stop()
        for sample_id, reason in model.meta.get("skipped", {}).items():
            console.print(
                f"[yellow]mkdata: warning:[/] sample {plain(sample_id)} skipped: {plain(reason)}",
                highlight=False,
                soft_wrap=True,
            )
        path = model.save(output)
        sheet = save_components_sheet(model, output.with_suffix(".components.png"))
        curve = model.meta.get("holdout_rmse_by_k")
        plot = save_curve_png({kind: curve}, output.with_suffix(".curve.png")) if curve else None
    except MkdataError as error:
        fail(error)
        return
    info = model.info()
    k = info["n_components"]
    fewer = (  # a PCA of N textures has at most N - 1 components
        f" (of --components {components}: the most {info['samples']} training textures"
        + (" and their mirror images" if augment_flip else "")
        + " give)"
        if k < components
        else ""
    )
    out.print(
        f"[green]{plain(path)}[/]: {kind}, {k} component{'s' if k != 1 else ''}{fewer} from "
        f"{info['samples']} samples ({info['holdout']} held out), "
        f"{info['cumulative'][-1]:.3f} of the variance, {model.meta['fit_seconds']:.1f} s"
    )
    out.print(f"  {sheet}" + (f"\n  {plot}" if plot else ""), markup=False)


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
    seed: int = typer.Option(0, "--seed", help="random seed of the draws"),
    scale: float = typer.Option(
        1.0, "--scale", help="standard deviations of the code distribution"
    ),
) -> None:
    """Draw random textures: an EXR each (the model texture and the made-up albedo) and a sheet."""
    try:
        check_output_folder(output)
        check_number("-n", n, at_least=1)
        check_number("--scale", scale, at_least=0)
        from mkdata.model.makeup_model import MakeupModel
        from mkdata.model.write import write_samples

        paths = write_samples(
            MakeupModel.load(model), output, n=n, seed=seed, scale=scale, model_name=model.name
        )
    except MkdataError as error:
        fail(error)
        return
    out.print(
        f"{output}: {n} samples; {paths['samples.png']}; {paths['components.png']}", markup=False
    )


@app.command()
def reconstruct(
    image: Path = IMAGE,
    model: Path = typer.Option(
        ..., "--model", help="residual or alpha makeup model (mkdata model fit)"
    ),
    albedo_model: Optional[Path] = typer.Option(
        None,
        "--albedo-model",
        help="bare-skin albedo model (--kind albedo); built-in prior when absent",
    ),
    output: Path = OUTPUT,
    pipeline: str = typer.Option("preview", "--pipeline", help="preset of the unwrap"),
    iterations: int = typer.Option(
        300, "--iterations", help="optimisation steps of each fit (with and without the model)"
    ),
    device: str = DEVICE,
    threads: Optional[int] = THREADS,
) -> None:
    """Fit a portrait with the makeup model (D' = D + D^m), and without it for comparison."""
    try:
        check_output_folder(output)
        share_cpus(threads)
        check_number("--iterations", iterations, at_least=1)
        from mkdata.model.makeup_model import MakeupModel
        from mkdata.model.reconstruct import reconstruct_portrait
        from mkdata.model.write import write_reconstruction

        dev = resolve_device(device)
        setup = face_setup(pipeline)
        makeup = MakeupModel.load(model)
        with console.status(f"fitting {plain(image.name)}"):
            unwrapped, with_model, without = reconstruct_portrait(
                image,
                makeup,
                setup=setup,
                albedo_model=albedo_model,
                iterations=iterations,
                device=dev,
            )
            paths, comparison = write_reconstruction(
                unwrapped, with_model, without, output, model=makeup, model_path=model
            )
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{plain(output)}[/]: photometric error with / without the makeup model")
    for region, row in comparison.items():
        out.print(f"  {region:14s} {row['with_model']:.4f} / {row['without_model']:.4f}")
    for name, path in paths.items():
        out.print(f"  {name:14s} {path}", markup=False)
