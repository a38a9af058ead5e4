"""mkdata eval: synthetic ground truth, Table 1, relighting, false makeup, removal."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import (
    COMPOSITE,
    DEVICE,
    EXTRACTOR_HELP,
    PIPELINE,
    PRESET_HELP,
    THREADS,
    _progress_bar,
    _write_report,
    check_composite,
    console,
    eval_app,
    fail,
    geometry_sources,
    out,
    plain,
    resolve_device,
)
from mkdata.errors import MkdataError, check_number
from mkdata.io.files import check_output_file
from mkdata.runtime import share_cpus

#: eval real and false-makeup, when they build a folder first
WORKERS = typer.Option(
    None,
    "--workers",
    help="build worker processes when a folder is built (default: CPU cores; 0: in this process)",
)
LIMIT = typer.Option(None, "--limit", help="build the first N portraits when a folder is built")
FOLDER_PIPELINE = typer.Option(
    None, "--pipeline", help="preset when a folder is built (default: preview)"
)

#: the synthetic evaluations' face geometries
BASES = typer.Option(
    None,
    "--bases",
    help="folder of portraits whose geometries are used after the two public-domain ones (6 in "
    "all)",
)


@eval_app.command("synthetic")
def eval_synthetic(
    output: Path = typer.Option(
        ..., "-o", "--output", help="REPORT.json (an .html page is written beside it)"
    ),
    bases: Optional[Path] = BASES,
    n: int = typer.Option(12, "--n", help="synthetic portraits"),
    seed: int = typer.Option(0, "--seed", help="random seed of the faces, makeup and lighting"),
    pipeline: str = typer.Option("preview", "--pipeline", help=PRESET_HELP),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
) -> None:
    """Synthetic portraits with known makeup, lighting and specular through the whole pipeline."""
    try:
        check_output_file(output)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.synthetic import evaluate_synthetic

        check_number("--n", n, at_least=1)
        config = load_pipeline(pipeline)
        sources = geometry_sources(bases)
        with _progress_bar("eval synthetic") as bar:
            task = bar.add_task("eval", total=n, last="")
            report = evaluate_synthetic(
                config,
                sources,
                n=n,
                seed=seed,
                extractor=extractor,
                sheets=output.with_suffix("").with_name(output.stem + "-sheets"),
                progress=lambda i, t, row: bar.update(
                    task, completed=i, last=f"albedo {row['albedo_rmse']:.3f}"
                ),
            )
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
    except MkdataError as error:
        fail(error)


@eval_app.command("relight")
def eval_relight(
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    bases: Optional[Path] = BASES,
    faces: int = typer.Option(3, "--faces", help="synthetic faces"),
    lightings: int = typer.Option(3, "--lightings", help="lightings per face (at least 2)"),
    seed: int = typer.Option(0, "--seed", help="random seed of the faces, makeup and lighting"),
    pipeline: str = typer.Option("preview", "--pipeline", help=PRESET_HELP),
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
) -> None:
    """Each synthetic face under several lightings: the spread of albedo, bare skin and makeup."""
    try:
        check_output_file(output)
        from mkdata.config import load_pipeline
        from mkdata.evaluation.synthetic import evaluate_relight

        check_number("--faces", faces, at_least=1)
        check_number("--lightings", lightings, at_least=2)
        config = load_pipeline(pipeline)
        sources = geometry_sources(bases)
        with _progress_bar("eval relight") as bar:
            task = bar.add_task("eval", total=faces, last="")
            report = evaluate_relight(
                config,
                sources,
                faces=faces,
                lightings=lightings,
                seed=seed,
                extractor=extractor,
                progress=lambda i, t, row: bar.update(task, completed=i),
            )
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
    except MkdataError as error:
        fail(error)


def _real_dataset(
    source: str,
    output: Path,
    pipeline: Optional[str],
    workers: Optional[int],
    limit: Optional[int],
) -> str | Path:
    """The dataset to measure: ``source`` itself when it is one (a folder with a catalog, or
    an object-store URL), else a dataset built from the folder of portraits beside ``output``."""
    from mkdata.dataset.store import is_url
    from mkdata.evaluation.real import as_dataset

    check_number("--workers", workers, at_least=0)
    check_number("--limit", limit, at_least=1)  # before the folder is read or the bar drawn
    remote = is_url(source)
    if remote or (Path(source) / "catalog").exists():
        options = {"--pipeline": pipeline, "--workers": workers, "--limit": limit}
        given = [name for name, value in options.items() if value is not None]
        if given:
            console.print(
                f"[yellow]mkdata: warning:[/] {plain(source)} is a built dataset: "
                f"{', '.join(given)} appl{'y' if len(given) > 1 else 'ies'} only to a folder of "
                "portraits, which is built first",
                highlight=False,
                soft_wrap=True,
            )
        return source if remote else Path(source)
    path = Path(source)
    if not path.is_dir():
        raise MkdataError("not a folder or dataset", path)
    work = output.with_name(output.stem + "-dataset")
    with _progress_bar("build") as bar:
        task = bar.add_task("build", total=None, last="")
        return as_dataset(
            path,
            work,
            pipeline=pipeline or "preview",
            workers=workers,
            limit=limit,
            on_row=lambda row: bar.update(task, advance=1, last=row["source_path"]),
        )


@eval_app.command("real")
def eval_real(
    source: str = typer.Argument(
        ...,
        help="dataset of mkdata build (a folder or s3://bucket/prefix), or a folder of portraits "
        "(built first)",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    pipeline: Optional[str] = FOLDER_PIPELINE,
    workers: Optional[int] = WORKERS,
    limit: Optional[int] = LIMIT,
) -> None:
    """The paper's Table 1 protocol: portrait vs render in the image skin (coarse, +specular,
    final)."""
    try:
        check_output_file(output)
        from mkdata.dataset.store import is_url
        from mkdata.evaluation.real import evaluate_real

        remote = is_url(source)
        dataset = _real_dataset(source, output, pipeline, workers, limit)
        report = evaluate_real(dataset)
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output, root=None if remote else dataset)
    except MkdataError as error:
        fail(error)


@eval_app.command("false-makeup")
def eval_false_makeup(
    source: str = typer.Argument(
        ...,
        help="dataset (a folder or s3://bucket/prefix), or a folder of non-makeup portraits "
        "(built first)",
    ),
    output: Path = typer.Option(..., "-o", "--output", help="REPORT.json"),
    pipeline: Optional[str] = FOLDER_PIPELINE,
    workers: Optional[int] = WORKERS,
    limit: Optional[int] = LIMIT,
    threshold: float = typer.Option(
        0.02, "--threshold", help="mean 1 - A over skin counted as false makeup"
    ),
) -> None:
    """Makeup coverage the extractor reports on non-makeup faces."""
    try:
        check_output_file(output)
        from mkdata.dataset.store import is_url
        from mkdata.evaluation.real import evaluate_false_makeup

        check_number("--threshold", threshold, at_least=0, at_most=1)
        remote = is_url(source)
        dataset = _real_dataset(source, output, pipeline, workers, limit)
        report = evaluate_false_makeup(dataset, threshold)
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output, root=None if remote else dataset)
        out.print(f"  faces over {threshold}: {report['faces_over_threshold']} of {report['n']}")
    except MkdataError as error:
        fail(error)


@eval_app.command("removal")
def eval_removal(
    folder: Path = typer.Argument(
        ..., help="folder of bare portraits (its images/non-makeup/ when it has an MT-style layout)"
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="REPORT.json (the cases go in REPORT-cases/, or --work)"
    ),
    pipeline: str = PIPELINE,
    extractor: str = typer.Option("prior", "--extractor", help=EXTRACTOR_HELP),
    composite: str = COMPOSITE,
    looks: int = typer.Option(1, "--looks", help="painted looks per portrait"),
    seed: int = typer.Option(0, "--seed", help="random seed of the looks"),
    limit: Optional[int] = typer.Option(None, "--limit", help="first N portraits"),
    work: Optional[Path] = typer.Option(
        None,
        "--work",
        help="where the painted photos, runs and sheets go (default: REPORT-cases/); runs "
        "already there for the same image and preset are re-extracted in place (their edits "
        "and sheets replaced), not decomposed again",
    ),
    false_makeup: bool = typer.Option(
        True, "--false-makeup/--no-false-makeup", help="also run each unpainted portrait"
    ),
    device: str = DEVICE,
    threads: Optional[int] = THREADS,
) -> None:
    """Makeup painted in image space on bare portraits, then mkdata run + edit --sigma 1: removal
    error against doing nothing, and the opacity found per product (lips, eyes, cheeks)."""
    try:
        check_output_file(output)
        share_cpus(threads)
        from mkdata.config import load_pipeline
        from mkdata.dataset.bare_subspaces import resolve_extractor_spec
        from mkdata.evaluation.removal import checked_bare_portraits, evaluate_removal

        check_composite(composite)
        work = work or output.with_name(output.stem + "-cases")
        if work.exists() and not work.is_dir():
            raise MkdataError("--work is a file, give a folder", work)
        check_number("--looks", looks, at_least=1)
        check_number("--limit", limit, at_least=1)
        paths = checked_bare_portraits(folder)
        dev = resolve_device(device)
        config = load_pipeline(pipeline)
        extractor = resolve_extractor_spec(extractor)
        n = len(paths[:limit]) * looks
        with _progress_bar("eval removal") as bar:
            task = bar.add_task("eval", total=n, last="")
            report = evaluate_removal(
                folder,
                work,
                config=config,
                extractor=extractor,
                composite=composite,
                looks=looks,
                seed=seed,
                limit=limit,
                false_makeup=false_makeup,
                device=dev,
                progress=lambda i, t, row: bar.update(task, completed=i, last=row["case"]),
            )
        report["command"] = " ".join(["mkdata", *sys.argv[1:]])
        _write_report(report, output)
        for key, ok in report["targets_met"].items():
            out.print(
                f"  target {key:22s} {report['targets'][key]:10s} {'met' if ok else 'MISSED'}"
            )
        skipped = _skipped_line(report["skipped"])
        if skipped:
            out.print(f"  {skipped}", markup=False)
    except MkdataError as error:
        fail(error)
    if report["n"] == 0:
        out.print("no portrait could be measured (the report lists why)", markup=False)
        raise typer.Exit(1)


def _skipped_line(skipped: list[dict]) -> str:
    """``3 portraits skipped: no face detected (2), cannot read (1)`` from a report's skipped
    cases (each ``reason`` is ``PATH: why``)."""
    if not skipped:
        return ""
    reasons: dict[str, int] = {}
    for case in skipped:
        why = str(case["reason"]).removeprefix(f"{case['source_path']}: ").split(": ")[0]
        reasons[why] = reasons.get(why, 0) + 1
    listed = ", ".join(f"{why} ({count})" for why, count in reasons.items())
    noun = "portrait" if len(skipped) == 1 else "portraits"
    return f"{len(skipped)} {noun} skipped: {listed}"
