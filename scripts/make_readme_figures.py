"""Regenerate the README's pictures from the public-domain portraits (no research data).

- docs/images/<name>_makeup_teaser_<prior|learned>.png: a portrait wearing a synthetic look
  (mkdata.demo.LOOKS) through the whole pipeline (unwrap, decompose, extract);
- docs/images/transfer.png, removal.png, relight.png: the applications (mkdata transfer / edit);
- docs/images/pca_components_<kind>.png and pca_curve.png: PCA makeup models fitted on a synthetic
  dataset (random looks over the two portraits' own bare skins);
- docs/images/reconstruct.png: a made-up portrait fitted with and without the makeup model.

Usage: python scripts/make_readme_figures.py [--out docs/images] [--extractor prior|CKPT]
       [--applications-only]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from mkdata.apps.edit import edit_makeup, load_lighting, removal_sequence
from mkdata.apps.portrait import load_portrait
from mkdata.apps.transfer import transfer_makeup
from mkdata.config import load_pipeline
from mkdata.demo import LOOKS, demo_portraits, wear_look
from mkdata.io.images import save_png_srgb
from mkdata.io.sheets import Panel, save_sheet
from mkdata.pipeline import run_portrait, teaser_panels, write_run


def crop(image, portrait, margin: float = 0.3):
    """The face of ``portrait`` cut out of an (H, W, 3) image, with a margin around its box."""
    x0, y0, x1, y1 = portrait.geometry.box
    w, h = x1 - x0, y1 - y0
    H, W = image.shape[:2]
    left, right = max(0, int(x0 - margin * w)), min(W, int(x1 + margin * w))
    top, bottom = max(0, int(y0 - margin * h)), min(H, int(y1 + margin * h))
    return image[top:bottom, left:right]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument(
        "--extractor", default="prior", help="'prior' or a checkpoint of mkdata train extractor"
    )
    parser.add_argument(
        "--applications-only",
        action="store_true",
        help="stop after the teasers and the application figures (no PCA models)",
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    config = load_pipeline("preview")
    work = Path(tempfile.mkdtemp(prefix="mkdata-figures-"))
    tag = "prior" if args.extractor == "prior" else "learned"
    runs = {}
    for name, path in demo_portraits().items():
        portrait, _ = wear_look(path, LOOKS[name][0], config)
        synthetic_path = work / f"{name}_look1.png"
        save_png_srgb(synthetic_path, portrait)
        result = run_portrait(synthetic_path, config=config, extractor=args.extractor)
        save_sheet(
            args.out / f"{name}_makeup_teaser_{tag}.png",
            teaser_panels(result),
            columns=6,
            height=200,
        )
        write_run(result, work / f"{name}_look1", config=config, extractor=args.extractor)
        runs[f"{name}_look1"] = work / f"{name}_look1"
        write_run(
            run_portrait(path, config=config, extractor=args.extractor), work / name, config=config
        )
        runs[name] = work / name
        print(args.out / f"{name}_makeup_teaser_{tag}.png")
    if tag == "learned":
        return 0

    # transfer: the astronaut's look onto Grace Hopper, under Hopper's own light
    source, reference = load_portrait(runs["grace_hopper"]), load_portrait(runs["astronaut_look1"])
    moved = transfer_makeup(source, reference)
    lips_only = transfer_makeup(source, reference, regions=["lips"])
    save_sheet(
        args.out / "transfer.png",
        [
            Panel(crop(source.image.linear, source), "source"),
            Panel(crop(reference.image.linear, reference), "reference"),
            Panel(crop(moved.image, source), "transfer (all)"),
            Panel(crop(lips_only.image, source), "transfer (lips)"),
        ],
        height=260,
    )
    # removal sequence and relighting
    made_up = load_portrait(runs["grace_hopper_look1"])
    save_sheet(
        args.out / "removal.png",
        [Panel(crop(img, made_up), f"sigma = {s:.2f}") for s, img in removal_sequence(made_up, 5)],
        height=260,
    )
    # relighting the photo itself (the made-up one is a render: its glasses are the texture's)
    bare = load_portrait(runs["grace_hopper"])
    relit = [Panel(crop(bare.image.linear, bare), "input")] + [
        Panel(
            crop(edit_makeup(bare, relight=load_lighting(p, like=bare)).image, bare), f"relit: {p}"
        )
        for p in ("left", "right", "top")
    ]
    left_delta = edit_makeup(bare, relight=load_lighting("left", like=bare), composite="delta")
    relit.append(Panel(crop(left_delta.image, bare), "left, --composite delta"))
    save_sheet(args.out / "relight.png", relit, height=260)
    print(args.out / "transfer.png", args.out / "removal.png", args.out / "relight.png")
    if args.applications_only:
        return 0

    # PCA models on a synthetic dataset over the two portraits' bare skins
    from mkdata.dataset.model_fit import fit_dataset
    from mkdata.dataset.textures import synthetic_makeup_items, write_texture_dataset
    from mkdata.model.sheets import save_components_sheet, save_curve_png

    bases = {n: load_portrait(runs[n]).layer("bare") for n in ("grace_hopper", "astronaut")}
    raster = load_portrait(runs["grace_hopper"]).raster
    dataset = write_texture_dataset(
        work / "pca-dataset",
        synthetic_makeup_items(bases, raster, 80, seed=3, bare_copies=4),
        name="readme-figures",
    )
    curves = {}
    models = {}
    for kind in ("residual", "alpha"):
        model = fit_dataset(dataset, kind=kind, n_components=24, holdout=0.2)
        model.base_albedo = bases["astronaut"].numpy()  # one face to show the components on
        models[kind] = model
        save_components_sheet(model, args.out / f"pca_components_{kind}.png", n=4)
        curves[kind] = model.meta["holdout_rmse_by_k"]
    save_curve_png(curves, args.out / "pca_curve.png")
    (args.out / "pca_curve.json").write_text(
        json.dumps(
            {k: {str(a): round(b, 5) for a, b in v.items()} for k, v in curves.items()}, indent=1
        )
    )
    print(args.out / "pca_curve.png")

    # reconstruction with and without the alpha model (paper Fig. 11)
    from mkdata.model.reconstruct import fit_with_makeup
    from mkdata.model.write import write_reconstruction
    from mkdata.priors import builtin_prior
    from mkdata.steps.unwrap import unwrap_portrait

    unwrapped = unwrap_portrait(work / "grace_hopper_look1.png", config=config)
    prior = builtin_prior(unwrapped.raster)
    with_model = fit_with_makeup(unwrapped.texture, unwrapped.raster, prior, models["alpha"])
    without = fit_with_makeup(unwrapped.texture, unwrapped.raster, prior, None)
    paths, comparison = write_reconstruction(
        unwrapped,
        with_model,
        without,
        work / "reconstruct",
        model=models["alpha"],
        model_path="alpha",
    )
    (args.out / "reconstruct.png").write_bytes(paths["sheet.png"].read_bytes())
    (args.out / "reconstruct.json").write_text(json.dumps(comparison, indent=1))
    print(args.out / "reconstruct.png", comparison)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
