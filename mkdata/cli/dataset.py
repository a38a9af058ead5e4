"""Datasets: build, catalog, report."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from mkdata.cli.common import (
    BUILD_EXTRACTOR_HELP,
    DEVICE,
    FACE_MODEL,
    FLAME_DIR,
    PRESET_HELP,
    THREADS,
    app,
    check_dataset_output,
    console,
    face_setup,
    fail,
    out,
    plain,
    resolve_device,
    say_interrupted,
)
from mkdata.errors import MkdataError, check_number
from mkdata.io.files import check_output_file


def interrupted_counts(output) -> str:
    """'12 ok, 1 failed': what the catalog of a build that Ctrl-C ended holds (its manifest's
    counts; "" where it has none)."""
    try:
        import json

        from mkdata.dataset.store import read_dataset_file

        manifest = json.loads(read_dataset_file(str(output), "dataset.json") or b"{}")
        status = manifest.get("counts", {}).get("status", {})
    except Exception:  # noqa: BLE001 - a note on the way out must not raise
        return ""
    return ", ".join(f"{status[k]} {k}" for k in ("ok", "failed") if status.get(k))


def catalog_table(
    frame, columns: list[str] | None, default: list[str], title: str, width: int = 80
):
    """The rich table of ``mkdata catalog`` for a terminal ``width`` characters wide: the
    ``columns`` asked for; else the ``default`` columns that hold a value in some row, a label,
    split or status every row shares said once in the caption. When they do not all fit, every
    short column is as wide as its widest value (its header folded to fit), and the long ones
    (paths, errors) share the rest and wrap, so that a narrow terminal still shows which file
    each row is."""
    from rich.table import Table

    same = {}
    if columns is None:
        names = [c for c in default if c in frame.columns and frame[c].notna().any()]
        names = [c for c in names if c != "error" or (frame[c].fillna("") != "").any()]
        if len(frame) > 1:
            same = {
                c: frame[c].iloc[0]
                for c in names
                if c in ("split", "status", "label") and frame[c].nunique(dropna=False) == 1
            }
            names = [c for c in names if c not in same]
    else:
        names = columns

    def cell(v) -> str:
        if v is None or (isinstance(v, float) and v != v):
            return ""
        return f"{v:.4f}" if isinstance(v, float) else str(v)

    cells = [[cell(v) for v in row] for row in frame[names].itertuples(index=False)]

    def longest(k: int, header: int) -> int:
        return max([header, *(len(row[k]) for row in cells)])

    natural = {n: longest(k, len(n)) for k, n in enumerate(names)}
    # paths, errors and other long text share the width the short columns leave
    flexible = [n for k, n in enumerate(names) if longest(k, 0) > 20] or names[-1:]
    borders = 3 * len(names) + 1
    if sum(natural.values()) + borders <= width:
        widths = natural
    else:
        # headers fold to their column's values; the flexible columns share what is left
        widths = {n: longest(k, min(len(n), 6)) for k, n in enumerate(names) if n not in flexible}
        left = width - sum(widths.values()) - borders
        for n in flexible:
            widths[n] = max(12, min(natural[n], left // len(flexible)))
    caption = ", ".join(f"{c} {v}" for c, v in same.items())
    table = Table(title=title, caption=f"every row: {caption}" if same else None)
    for name in names:
        table.add_column(
            name,
            justify="right" if frame[name].dtype.kind in "fiu" else "left",
            overflow="fold",
            width=widths[name],
        )
    for row in cells:
        table.add_row(*row)
    return table


@app.command()
def build(
    source: str = typer.Argument(
        ...,
        help="folder of portraits (MT, LADN, CelebAMask-HQ layout, or any tree), or "
        "s3://bucket/prefix of one",
    ),
    output: str = typer.Option(
        ...,
        "-o",
        "--output",
        help="dataset folder, or s3://bucket/prefix (created, or completed when it exists)",
    ),
    layout: str = typer.Option(
        "auto", "--layout", help="auto, mt, ladn, celebamask-hq, folder, or a recipe FILE.toml"
    ),
    pipeline: str = typer.Option("preview", "--pipeline", help=PRESET_HELP),
    extractor: str = typer.Option("prior:dataset", "--extractor", help=BUILD_EXTRACTOR_HELP),
    bare_min_faces: int = typer.Option(
        10, "--bare-min-faces", help="prior:dataset: fewest non-makeup faces for the subspaces"
    ),
    bare_components: int = typer.Option(
        20,
        "--bare-components",
        help="prior:dataset: most components of a subspace (and at most half its faces)",
    ),
    bare_folds: int = typer.Option(
        5,
        "--bare-folds",
        help="prior:dataset: folds of the non-makeup faces (each held out of its subspace)",
    ),
    bare_flip: bool = typer.Option(
        True, "--bare-flip/--no-bare-flip", help="prior:dataset: also fit the mirrored faces"
    ),
    workers: Optional[int] = typer.Option(
        None, "--workers", help="worker processes / Ray tasks at once (default: CPU cores)"
    ),
    executor: str = typer.Option("local", "--executor", help="local (processes) or ray"),
    ray_address: Optional[str] = typer.Option(
        None, "--ray-address", help="connect to this Ray cluster instead of starting one"
    ),
    gpus_per_task: float = typer.Option(0.0, "--gpus-per-task", help="GPUs each Ray task declares"),
    limit: Optional[int] = typer.Option(None, "--limit", help="build at most N new samples"),
    device: str = DEVICE,
    force: bool = typer.Option(False, "--force", help="rebuild every sample"),
    retry_failed: bool = typer.Option(
        False,
        "--retry-failed",
        help="rebuild the failed samples (failures of the machine "
        "-- a full disk, memory, a worker that died -- are retried without it)",
    ),
    verify: bool = typer.Option(
        False,
        "--verify",
        help="check the sha256 of every reused sample's files (sizes are always checked)",
    ),
    strict: bool = typer.Option(False, "--strict", help="exit 1 when any sample failed"),
    face_model: str = FACE_MODEL,
    flame_dir: Optional[Path] = FLAME_DIR,
    threads: Optional[int] = THREADS,
    follow_links: bool = typer.Option(
        False,
        "--follow-links",
        help="follow symlinks that lead out of SOURCE (refused by default: a source folder "
        "could link to any file of this machine)",
    ),
    source_cache: Optional[Path] = typer.Option(
        None,
        "--source-cache",
        help="SOURCE on an object store: the cache folder its local mirror goes in, one "
        "sub-folder per URL (default $MKDATA_CACHE/sources or ~/.cache/mkdata/sources)",
    ),
) -> None:
    """Build a UV makeup dataset: EXR materials, thumbnails and a Parquet catalog per sample."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    try:
        check_dataset_output(output)
        from mkdata.dataset.build import BuildOptions, build_dataset
        from mkdata.dataset.ingest import problem_count

        dev = resolve_device(device)
        setup = face_setup(pipeline, face_model=face_model, flame_dir=flame_dir)
        options = BuildOptions(
            layout=layout,
            pipeline=pipeline,
            extractor=extractor,
            workers=workers,
            executor=executor,
            ray_address=ray_address,
            gpus_per_task=gpus_per_task,
            limit=limit,
            device=dev,
            force=force,
            retry_failed=retry_failed,
            verify=verify,
            setup=setup,
            source_cache=source_cache,
            follow_links=follow_links,
            bare_min_faces=bare_min_faces,
            bare_components=bare_components,
            bare_folds=bare_folds,
            bare_flip=bare_flip,
            threads=threads,
        )
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[last]}", markup=False),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        ) as bar:
            state = {}

            def on_ingest(ingest, todo: int) -> None:
                counts = ingest.counts()
                n = counts["samples"]
                labels = ", ".join(f"{k} {v}" for k, v in counts["labels"].items() if v)
                console.print(
                    f"{plain(source)}: layout [bold]{plain(ingest.recipe.name)}[/], "
                    f"{n} {'sample' if n == 1 else 'samples'} ({plain(labels or 'none')}), "
                    f"{counts['with_mask']} with a label map; {todo} to build"
                )
                hint = _label_folders_hint(source, ingest.recipe.name, layout)
                if hint:
                    console.print(f"  [yellow]{plain(hint)}[/]")
                for kind, n in counts["problems"].items():
                    console.print(f"  [yellow]{problem_count(kind, n)}[/]")
                state["task"] = bar.add_task("build", total=todo, last="")

            def on_row(row: dict) -> None:
                mark = "ok" if row["status"] == "ok" else f"[red]{row['status']}[/]"
                bar.update(state["task"], advance=1, last=f"{row['source_path']} {mark}")

            def on_mirror(done: int, total: int) -> None:
                if "mirror" not in state:
                    state["mirror"] = bar.add_task("download", total=total, last="")
                bar.update(state["mirror"], completed=done, last=f"{source} -> local mirror")

            def on_reextract(todo: int):
                console.print(f"re-extracting {todo} samples with {extractor}", markup=False)
                task = bar.add_task("extract", total=todo, last="")
                return lambda row: bar.update(task, advance=1, last=row["source_path"])

            summary = build_dataset(
                source,
                output,
                options,
                on_ingest=on_ingest,
                on_row=on_row,
                on_reextract=on_reextract,
                on_mirror=on_mirror,
            )
    except KeyboardInterrupt:
        built = interrupted_counts(output)
        say_interrupted(
            (f"{built} in the catalog of {output}" if built else f"nothing built in {output}")
            + "; the same command goes on from there"
        )
        raise typer.Exit(130) from None
    except MkdataError as error:
        fail(error)
        return
    out.print(
        f"[green]{plain(output)}[/]: {summary.ok} ok, {summary.failed} failed, "
        f"{summary.skipped} skipped "
        f"({summary.built} built, {summary.reused} reused, {summary.reextracted} re-extracted) in "
        f"{summary.seconds:.1f} s"
    )
    bare = summary.bare_subspace
    if bare is not None:
        if bare["used"]:
            held = [v for k, v in bare["parts"].items() if k != "full"]
            span = lambda key: f"{min(v[key] for v in held)}-{max(v[key] for v in held)}"  # noqa: E731
            out.print(
                f"bare-skin subspaces of {bare['faces']} non-makeup faces: full "
                f"(K={bare['parts']['full']['components']}) "
                f"and {bare['folds']} with one fold held out ({span('faces')} faces, "
                f"K={span('components')}): {output}/models"
            )
        else:
            out.print(
                f"[yellow]no bare-skin subspace[/] ({bare['reason']}): the plain prior, a smooth "
                "skin model"
            )
    for failure in summary.reextract_failures[:20]:
        out.print(
            f"  [red]not re-extracted[/] {plain(failure['source_path'])}: {plain(failure['error'])}"
        )
    for failure in summary.failures[:20]:
        out.print(f"  [red]failed[/] {plain(failure['source_path'])}: {plain(failure['error'])}")
    if len(summary.failures) > 20:
        out.print(
            f"  ... and {len(summary.failures) - 20} more "
            f"(mkdata catalog {plain(shlex.quote(str(output)))} --where "
            "\"status == 'failed'\")"
        )
    # the commands as a shell takes them: a dataset path with spaces or brackets, quoted
    out.print(
        f"catalog: pandas.read_parquet({str(output) + '/catalog'!r}); report: mkdata report "
        f"{shlex.quote(str(output))} -o report.html",
        markup=False,
    )
    if (strict and summary.failed) or (
        summary.ok == 0 and summary.total > 0 and summary.skipped < summary.total
    ):
        raise typer.Exit(1)


def _label_folders_hint(source, recipe: str, layout: str) -> str:
    """Under the plain ``folder`` layout found by ``--layout auto``, folders named makeup or
    non-makeup (two levels deep at most) give no labels: say which layout reads them."""
    from mkdata.dataset.store import is_url

    if recipe != "folder" or layout != "auto" or is_url(str(source)):
        return ""
    root = Path(source)
    named = [
        p
        for p in [*root.glob("*"), *root.glob("*/*")]
        if p.is_dir() and p.name in ("makeup", "non-makeup")
    ]
    if not named:
        return ""
    where = ", ".join(sorted({p.relative_to(root).as_posix() for p in named})[:3])
    return (
        f"labels unknown: the folder layout does not read folder names ({where}); --layout mt "
        "or --layout ladn take the labels from images/makeup and images/non-makeup"
    )


@app.command()
def catalog(
    dataset: str = typer.Argument(
        ..., help="dataset of mkdata build: a folder or s3://bucket/prefix"
    ),
    where: Optional[str] = typer.Option(
        None,
        "--where",
        help="filter (mkdata's own grammar, docs/datasets.md), e.g. \"label == 'makeup' and "
        'recon_rmse < 0.05"',
    ),
    columns: Optional[str] = typer.Option(None, "--columns", help="comma-separated columns"),
    output_format: str = typer.Option("table", "--format", help="table, csv or json"),
    limit: Optional[int] = typer.Option(None, "--limit", help="at most N rows"),
) -> None:
    """Query the catalog of a dataset."""
    try:
        from mkdata.dataset.catalog import read_catalog

        if output_format not in ("table", "csv", "json"):
            raise MkdataError(f"--format must be table, csv or json, got {output_format!r}")
        check_number("--limit", limit, at_least=0)
        default = [
            "id",
            "source_path",
            "label",
            "split",
            "status",
            "recon_rmse",
            "recon_ssim",
            "mean_makeup",
            "error",
        ]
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
        title = f"{dataset}: {len(frame)} rows"
        out.print(catalog_table(frame, cols, default, title, width=out.width))


@app.command()
def report(
    dataset: str = typer.Argument(
        ..., help="dataset of mkdata build: a folder or s3://bucket/prefix"
    ),
    output: Path = typer.Option(..., "-o", "--output", help="HTML file to write"),
    where: Optional[str] = typer.Option(
        None, "--where", help="filter over the catalog (docs/datasets.md: the --where grammar)"
    ),
    max_samples: int = typer.Option(200, "--max-samples", help="samples shown with thumbnails"),
    sort: str = typer.Option(
        "id", "--sort", help="catalog column, '-' prefix for descending (e.g. -recon_rmse)"
    ),
    inline: bool = typer.Option(
        False,
        "--inline",
        help="one self-contained file (thumbnails inlined) instead of the page and REPORT_files/",
    ),
) -> None:
    """Write the dataset's HTML page: histograms of the quality metrics, the samples with their
    thumbnails (in REPORT_files/ beside the page), failures and source problems by kind."""
    try:
        check_output_file(output)
        from mkdata.dataset.report import write_report

        path = write_report(
            dataset, output, where=where, max_samples=max_samples, sort=sort, inline=inline
        )
    except MkdataError as error:
        fail(error)
        return
    out.print(f"[green]{plain(path)}[/]")
