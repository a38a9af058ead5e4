"""``make demo``: the main job, ``mkdata build``, on a sample made from public-domain portraits.

The portraits are matplotlib's ``grace_hopper.jpg`` and scikit-image's ``astronaut.png`` (both
public domain). :func:`make_sample_source` writes an MT-layout source from them: the two photos
as non-makeup samples and, as makeup samples, each photo wearing synthetic looks
(``mkdata.makeup.synthetic``) put on its own refined albedo and rendered back under its own
shading and specular; ``looks.json`` records each look (the ground truth). The demo then builds
the dataset (``--pipeline preview``), writes its report page and one teaser sheet.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from rich.console import Console
from rich.markup import escape

from mkdata.errors import MkdataError
from mkdata.makeup.synthetic import Blush, Eyeliner, Eyeshadow, Lipstick, MakeupSpec

#: Hand-made looks of the demo (the README figures use the first of each).
LOOKS = {
    "grace_hopper": [
        MakeupSpec(
            lipstick=Lipstick((0.72, 0.08, 0.16), 0.85),
            eyeshadow=Eyeshadow((0.40, 0.22, 0.45), 0.6),
            blush=Blush((0.85, 0.38, 0.40), 0.35),
            eyeliner=Eyeliner(),
        ),
        MakeupSpec(
            lipstick=Lipstick((0.85, 0.35, 0.30), 0.6),
            eyeshadow=Eyeshadow((0.55, 0.40, 0.22), 0.45),
        ),
    ],
    "astronaut": [
        MakeupSpec(
            lipstick=Lipstick((0.85, 0.30, 0.35), 0.7),
            eyeshadow=Eyeshadow((0.55, 0.38, 0.25), 0.5),
            blush=Blush((0.90, 0.45, 0.45), 0.3),
        ),
        MakeupSpec(
            lipstick=Lipstick((0.55, 0.05, 0.12), 0.9),
            eyeshadow=Eyeshadow((0.20, 0.25, 0.50), 0.7),
            eyeliner=Eyeliner(),
        ),
    ],
}


def demo_portraits() -> dict[str, Path]:
    """The two public-domain portraits, from the packages that ship them (matplotlib and
    scikit-image, in mkdata's ``dev`` extra). Raises :class:`~mkdata.errors.MkdataError` in one
    line when either is not installed."""
    try:
        import matplotlib.cbook
        import skimage.data
    except ImportError as exc:
        module = (exc.name or "").split(".")[0]
        missing = {"matplotlib": "matplotlib", "skimage": "scikit-image"}.get(module, "one of them")
        raise MkdataError(
            "the public-domain portraits (grace_hopper.jpg, astronaut.png) come with matplotlib "
            f"and scikit-image, and {missing} is not installed: pip install matplotlib scikit-image"
        ) from None

    return {
        "grace_hopper": Path(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)),
        "astronaut": Path(os.path.dirname(skimage.data.__file__)) / "astronaut.png",
    }


def wear_look(path: str | Path, spec: MakeupSpec, config):
    """The portrait at ``path`` wearing ``spec``: (linear (H, W, 3) image, MadeUp ground truth)."""
    from mkdata.io.images import to_hwc
    from mkdata.makeup.synthetic import apply_makeup
    from mkdata.render.render_back import render_back
    from mkdata.steps.decompose import decompose
    from mkdata.steps.unwrap import unwrap_portrait

    unwrapped = unwrap_portrait(path, config=config)
    refined = decompose(unwrapped, config).refined
    made = apply_makeup(refined.albedo, spec, unwrapped.raster)
    texture = made.albedo * refined.diffuse_shading + refined.specular
    image = render_back(texture.clamp(0, 1), unwrapped.view, unwrapped.image_tensor()).image
    return to_hwc(image), made


def make_sample_source(
    folder: str | Path, *, looks_per_portrait: int = 2, pipeline: str = "preview"
) -> Path:
    """Write the demo source (MT layout) to ``folder``; reuses it when ``looks.json`` is there."""
    from PIL import Image

    from mkdata.config import load_pipeline
    from mkdata.io.images import save_png_srgb

    folder = Path(folder)
    record = folder / "looks.json"
    if record.is_file():
        return folder
    config = load_pipeline(pipeline)
    (folder / "images" / "makeup").mkdir(parents=True, exist_ok=True)
    (folder / "images" / "non-makeup").mkdir(parents=True, exist_ok=True)
    looks = {}
    for name, path in demo_portraits().items():
        Image.open(path).convert("RGB").save(folder / "images" / "non-makeup" / f"{name}.png")
        for k, spec in enumerate(LOOKS[name][:looks_per_portrait]):
            image, _ = wear_look(path, spec, config)
            target = folder / "images" / "makeup" / f"{name}_look{k + 1}.png"
            save_png_srgb(target, image)
            looks[target.relative_to(folder).as_posix()] = {
                "portrait": name,
                "look": spec.to_dict(),
            }
    tmp = record.with_suffix(".tmp")
    tmp.write_text(json.dumps({"pipeline": pipeline, "looks": looks}, indent=1))
    tmp.replace(record)
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo-output"))
    parser.add_argument("--pipeline", default="preview", help="preset of the build")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    console = Console()

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from mkdata.config import load_pipeline
    from mkdata.dataset import build_dataset
    from mkdata.dataset.report import write_report
    from mkdata.pipeline import run_portrait, write_run

    source = args.out / "source"
    with console.status(
        "making the sample source: the public-domain portraits with synthetic makeup"
    ):
        make_sample_source(source)
    console.print(
        f"source: [bold]{escape(str(source))}[/] (MT layout; looks.json has the ground truth)"
    )
    dataset = args.out / "dataset"
    with Progress(
        TextColumn("mkdata build"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[last]}", markup=False),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        task = {}

        def on_ingest(ingest, todo):
            task["id"] = bar.add_task("build", total=todo, last="")

        def on_row(row):
            bar.update(task["id"], advance=1, last=f"{row['source_path']} {row['status']}")

        summary = build_dataset(
            source,
            dataset,
            pipeline=args.pipeline,
            workers=args.workers,
            on_ingest=on_ingest,
            on_row=on_row,
        )
    console.print(
        f"dataset: [bold]{escape(str(dataset))}[/]: {summary.ok} ok, {summary.failed} failed "
        f"({summary.seconds:.0f} s)"
    )
    bare = summary.bare_subspace
    if bare is not None:
        console.print(
            "extractor: "
            + (
                f"bare-skin subspaces of its {bare['faces']} non-makeup faces"
                if bare["used"]
                else f"the plain prior, a smooth skin model ({bare['reason']})"
            )
        )
    report = write_report(dataset, args.out / "report.html")
    config = load_pipeline(args.pipeline)
    example = source / "images" / "makeup" / "grace_hopper_look1.png"
    with console.status("one portrait through every step (mkdata run)"):
        paths = write_run(
            run_portrait(example, config=config), args.out / "run-grace_hopper_look1", config=config
        )
    console.print("\nResults:")
    results = [
        f"  {report}  the dataset's report page (open it in a browser)",
        f"  {dataset}/catalog  the Parquet catalog: pandas.read_parquet('{dataset}/catalog')",
        f"  {dataset}/samples/<id>/<version>/materials.exr  the UV materials of each sample",
        f"  {paths['teaser.png']}  every layer of one made-up portrait",
    ]
    console.print("\n".join(results), markup=False, soft_wrap=True)  # paths stay whole to copy
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
