"""How far removal can get with a prior for the bare lips: the ceiling of `mkdata eval removal`.

Usage: python benchmarks/removal_bounds.py EVAL.json [EVAL.json ...] [--out FILE.json]

Each EVAL.json is the output of ``mkdata eval removal FOLDER -o EVAL.json``; its work folder
(``EVAL-cases/`` beside it, or its ``--work``) holds the painted photos, the runs of the painted
and of the unpainted photos. Each painted run is extracted again with the report's extractor
(the folder keeps the layers of whichever extractor scored it last). Per collection this reports,
over the painted lipstick pixels (opacity > 0.02):

- ``lips_rmse_nothing`` and ``lips_rmse`` (what ``edit --sigma 1`` gives, from EVAL.json);
- ``lips_rmse_known_opacity``: the painted photo un-blended with the **painted opacity known
  exactly**, I = (I' - o S M) / (1 - o), the colour S M chosen so that the mean bare lip is the
  one the extractor predicted (its B rendered under the run's shading). What is left is the error
  of the predicted natural lip colour alone: no opacity estimate, however good, gets below it;
- per product (lips, eyes, cheeks), ``found_opacity_ratio``: the painted photo un-blended with
  the **painted colour S M known exactly and the opacity the extractor found** (its 1 - A
  rendered into the photo, given to the product painted strongest at each pixel, at most 0.95),
  product over product in the reverse of the painting order, over that product's painted pixels,
  against doing nothing. What is left is the error of the found opacity alone: the other half of
  the split, telling which of the two limits each product;
- per product and over all painted pixels, ``bare_known_ratio``: the removal through the real
  render path (``edit --sigma 1``, the default composite) with the **bare skin known**: the
  painted run's B replaced by the refined albedo of the unpainted photo's own run, everything
  else (coverage, shading, specular, geometry) the painted run's. What is left is what the
  decomposition and the render-back lose, which no extractor can win back;
- the same, ``bare_texture_known_ratio``, with the unpainted run's shading and specular as well:
  the photo plus the change from the painted run's reconstruction to the unpainted run's. Set
  beside the previous one, it tells how much of that loss is makeup the painted run put into its
  shading or specular rather than its albedo;
- the same, ``photo_known_ratio``, with B = B*, the target the removal head trains on
  (:func:`mkdata.evaluation.painted_looks.photo_bare_albedo`: the albedo that under the painted
  run's own shading and specular gives back the unpainted photo): what is left is what the
  resampling to UV and back, the texels' clamping to [0, 1] and the coverage-free texels lose;
- the same, ``photo_known_at_network_size_ratio``, with B*'s change seen as the removal head sees
  it: its log change from D, log(B* + eps) - log(D + eps), area-resampled to the coverage
  network's size (the report's checkpoint's, else
  :attr:`~mkdata.makeup.coverage.CoverageSettings.uv_size`), back by bilinear
  interpolation and kept to the grown product regions, as the head's output is applied: what a
  head that predicted B* exactly would still leave;
- with the report's extractor a coverage checkpoint (when its file is there), ``head_correlation``:
  the Pearson correlation, over the grown product regions, of the removal head's log change with
  B*'s, and ``head_ratio``: the removal with B = D times the head's change (its bare skin
  alone, without the coverage's blend): how much of B* the head finds on these faces;
- the lip test's Mahalanobis distance (the default extractor's decision) on the unpainted and the
  painted faces: how far the two overlap;
- the natural lip colour of the unpainted faces, mean over faces of the lips' median
  log(D / F) (F the skin-tone field): how much it moves from one collection to another.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np


def _cases_folder(eval_json: Path, report: dict) -> Path:
    """The cases folder the report names (``--work``), else the default beside it."""
    if "work" in report:
        return Path(report["work"])
    return eval_json.with_name(f"{eval_json.stem}-cases")


def _ratio_to_nothing(image, painted, bare, sel) -> float:
    """RMSE of ``image`` (clipped to [0, 1]) against the unpainted photo over the pixels ``sel``,
    over that of the painted photo (doing nothing)."""
    nothing = np.sqrt(((painted[sel] - bare[sel]) ** 2).mean())
    return float(
        np.sqrt(((np.clip(image[sel], 0, 1) - bare[sel]) ** 2).mean()) / max(nothing, 1e-9)
    )


def _found_opacity_bounds(portrait, look, opacities, painted, bare, shading) -> dict:
    """Per region, the RMSE of the un-blend with the painted colours and the found opacity over
    the product's painted pixels, over that of doing nothing (see the module docstring)."""
    from mkdata.evaluation.removal import PAINTED, PRODUCT_REGION
    from mkdata.render.render_back import texture_at_pixels

    window, _ = texture_at_pixels(1 - portrait.layer("alpha"), portrait.view)
    found = np.clip(portrait.view.full_size(window)[0].numpy(), 0, 0.95)
    total = np.maximum.reduce(list(opacities.values()))
    image = painted.astype(np.float64)
    for name in reversed(list(look.colours)):
        strongest = (opacities[name] >= total) & (total > 0.005)
        o = np.where(strongest, found, 0.0)[..., None]
        colour = shading[..., None] * np.asarray(look.colours[name], np.float64)
        image = (image - o * colour) / (1 - o)
    out = {}
    for name, region in PRODUCT_REGION.items():
        sel = opacities.get(name, np.zeros(1)) > PAINTED
        if sel.any():
            out[region] = _ratio_to_nothing(image, painted, bare, sel)
    return out


def _at_network_size(change, raster, size: int):
    """(3, N, N) log change as the removal head gives it: area-resampled to the network's
    ``size``, back by bilinear interpolation, zero outside the grown product regions."""
    import torch.nn.functional as F

    from mkdata.makeup.coverage import allowed_regions

    n = change.shape[-1]
    small = F.interpolate(change[None], size=(size, size), mode="area")
    back = F.interpolate(small, size=(n, n), mode="bilinear", align_corners=False)[0]
    return back * allowed_regions(raster, n).amax(0)


def _known_bare_ratios(portrait, bare_run, opacities, painted, bare, head=None) -> tuple:
    """Against doing nothing, per product region and over every painted pixel (``painted``), the
    RMSE of ``edit --sigma 1`` with the unpainted run's albedo as B, of the photo with the
    change from the painted run's reconstruction to the unpainted run's (its albedo, shading and
    specular) added, with B*, with B*'s change at the network's size and (``head``: a
    :class:`~mkdata.makeup.coverage.CoverageExtractor`) with the removal head's bare skin; and
    the correlation of the head's change with B*'s (None without ``head``)."""
    import torch

    from mkdata.evaluation.removal import PAINTED, PRODUCT_REGION
    from mkdata.makeup.coverage import REMOVAL_EPS, CoverageSettings, allowed_regions

    def texture(albedo, run):
        return albedo * run.layer("diffuse_shading") + run.layer("specular")

    # what edit --sigma 1 composites (the change from D' to B under the run's shading), with B
    # the unpainted run's albedo
    painted_texture = texture(portrait.layer("albedo"), portrait)
    albedo_known, _ = portrait.composite(
        texture(bare_run.layer("albedo"), portrait), painted_texture, "delta"
    )
    texture_known, _ = portrait.composite(
        texture(bare_run.layer("albedo"), bare_run), painted_texture, "delta"
    )
    from mkdata.evaluation.painted_looks import photo_bare_albedo

    photo_bare = photo_bare_albedo(portrait, bare, painted)
    photo_known, _ = portrait.composite(texture(photo_bare, portrait), painted_texture, "delta")
    albedo = portrait.layer("albedo")

    def changed(change):
        return ((albedo + REMOVAL_EPS) * torch.exp(change) - REMOVAL_EPS).clamp(0, 1)

    star_change = torch.log(photo_bare + REMOVAL_EPS) - torch.log(albedo + REMOVAL_EPS)
    size = (head.settings if head is not None else CoverageSettings()).uv_size
    network_size, _ = portrait.composite(
        texture(changed(_at_network_size(star_change, portrait.raster, size)), portrait),
        painted_texture,
        "delta",
    )
    edits = [albedo_known, texture_known, photo_known, network_size]
    correlation = None
    if head is not None:
        _, change = head.predict(albedo, portrait.raster, portrait.layer("visibility")[0])
        head_known, _ = portrait.composite(
            texture(changed(change), portrait), painted_texture, "delta"
        )
        edits.append(head_known)
        grown = allowed_regions(portrait.raster, albedo.shape[-1]).amax(0) > 0
        pair = torch.stack([change[:, grown].flatten(), star_change[:, grown].flatten()])
        correlation = float(torch.corrcoef(pair)[0, 1])
    total = np.maximum.reduce(list(opacities.values()))
    ratios = tuple({} for _ in edits)
    for region, sel in [
        *((PRODUCT_REGION[n], o > PAINTED) for n, o in opacities.items()),
        ("painted", total > PAINTED),
    ]:
        if sel.any():
            for out, edited in zip(ratios, edits):
                out[region] = _ratio_to_nothing(edited, painted, bare, sel)
    return (*ratios, *(() if head is not None else ({},)), correlation)


def collection_bounds(eval_json: Path, detector) -> dict:
    from mkdata.apps.portrait import load_portrait
    from mkdata.evaluation.face_paint import PaintedLook, face_regions, paint_look, photo_shading
    from mkdata.evaluation.removal import PRODUCT_REGION
    from mkdata.io.images import load_image
    from mkdata.makeup.natural_colours import region_log_ratio
    from mkdata.makeup.prior_extractor import PriorExtractor, seen_part

    report = json.loads(eval_json.read_text())
    work = _cases_folder(eval_json, report)
    from mkdata.makeup.coverage import CoverageExtractor
    from mkdata.steps.extract import extract_albedo, load_extractor

    extractor = PriorExtractor()
    # the report's extractor: its extraction is made again here, since a cases folder keeps the
    # layers of whichever extractor scored it last (--work)
    reported = load_extractor(str(report.get("extractor", "prior")))
    head = reported if isinstance(reported, CoverageExtractor) else None
    if head is not None and head.net.removal_out is None:
        head = None
    rows = []
    for case in report["cases"]:
        stem = Path(case["source_path"]).stem
        run_dir, bare_dir = work / case["case"], work / f"{stem}-bare"
        if not (run_dir / "materials.exr").is_file() or not (bare_dir / "materials.exr").is_file():
            continue
        bare_png = work / f"{stem}-bare.png"
        image = load_image(bare_png)
        geometry = detector.detect(image.srgb8, source=str(bare_png))
        regions = face_regions(geometry.vertices, image.linear.shape[:2])
        shading = photo_shading(image.linear, regions)
        look = PaintedLook.from_dict(case["look"])
        _, opacities = paint_look(image.linear, look, regions, shading)
        painted = load_image(work / f"{case['case']}.png").linear
        bare = image.linear
        portrait = load_portrait(run_dir)
        made = extract_albedo(
            portrait.layer("albedo"),
            portrait.raster,
            reported,
            visibility=portrait.layer("visibility")[0],
        )
        portrait.layers.update(bare=made.bare, makeup=made.makeup, alpha=made.alpha)
        opacity = np.clip(opacities["lipstick"], 0, 0.97)[..., None]
        sel = opacity[..., 0] > 0.02
        predicted = portrait.render(
            portrait.layer("bare") * portrait.layer("diffuse_shading") + portrait.layer("specular")
        )
        colour = (painted[sel] - (1 - opacity[sel]) * predicted[sel]).sum(0) / opacity[sel].sum(0)
        unblended = (painted - opacity * colour) / (1 - opacity)
        rmse = float(np.sqrt(((unblended[sel] - bare[sel]) ** 2).mean()))
        found_opacity = _found_opacity_bounds(portrait, look, opacities, painted, bare, shading)

        bare_run = load_portrait(bare_dir, require_makeup=False)
        bare_known, texture_known, photo_known, network_size, head_known, correlation = (
            _known_bare_ratios(portrait, bare_run, opacities, painted, bare, head)
        )
        distances = {}
        for name, run in (("bare", bare_run), ("painted", portrait)):
            albedo, visibility = run.layers["albedo"], run.layers["visibility"][0]
            prior, _ = extractor.bare_prior(albedo, run.raster)
            distances[name] = float(extractor.lip_distance(albedo, prior, run.raster, visibility))
            if name == "bare":
                natural = region_log_ratio(
                    albedo,
                    extractor.skin_field(albedo, run.raster),
                    seen_part(run.raster.masks["lips"], visibility),
                )
        rows.append(
            {
                "case": case["case"],
                "lips_rmse_nothing": case.get("lips_rmse_nothing"),
                "lips_rmse": case.get("lips_rmse"),
                "lips_rmse_known_opacity": rmse,
                "found_opacity_ratio": found_opacity,
                "bare_known_ratio": bare_known,
                "bare_texture_known_ratio": texture_known,
                "photo_known_ratio": photo_known,
                "photo_known_at_network_size_ratio": network_size,
                "head_ratio": head_known,
                "head_correlation": correlation,
                "painted_removal_ratio": case.get("painted_rmse_ratio"),
                "lip_distance_bare": distances["bare"],
                "lip_distance_painted": distances["painted"],
                "natural_lip_log_ratio": [round(float(v), 4) for v in natural],
                **{
                    f"{region}_removal_ratio": case[f"{region}_rmse"]
                    / case[f"{region}_rmse_nothing"]
                    for region in PRODUCT_REGION.values()
                    if case.get(f"{region}_rmse_nothing")
                },
            }
        )
    median = lambda key: statistics.median(r[key] for r in rows if r[key] is not None)  # noqa: E731
    bare_d = np.array([r["lip_distance_bare"] for r in rows])
    painted_d = np.array([r["lip_distance_painted"] for r in rows])
    natural = np.array([r["natural_lip_log_ratio"] for r in rows])
    return {
        "eval": str(eval_json),
        "folder": report["folder"],
        "pipeline": report["pipeline"],
        "n": len(rows),
        "lips_rmse_nothing": median("lips_rmse_nothing"),
        "lips_rmse": median("lips_rmse"),
        "lips_rmse_known_opacity": median("lips_rmse_known_opacity"),
        "known_opacity_ratio": median("lips_rmse_known_opacity") / median("lips_rmse_nothing"),
        "found_opacity_ratio": {
            region: statistics.median(
                r["found_opacity_ratio"][region] for r in rows if region in r["found_opacity_ratio"]
            )
            for region in PRODUCT_REGION.values()
            if any(region in r["found_opacity_ratio"] for r in rows)
        },
        "painted_removal_ratio": median("painted_removal_ratio"),
        **{
            key: {
                region: statistics.median(r[key][region] for r in rows if region in r[key])
                for region in (*PRODUCT_REGION.values(), "painted")
                if any(region in r[key] for r in rows)
            }
            for key in (
                "bare_known_ratio",
                "bare_texture_known_ratio",
                "photo_known_ratio",
                "photo_known_at_network_size_ratio",
                "head_ratio",
            )
        },
        "head_correlation": (
            statistics.median(r["head_correlation"] for r in rows)
            if head is not None and rows
            else None
        ),
        "head": str(report.get("extractor")) if head is not None else None,
        "removal_ratio": {
            region: statistics.median(
                r[f"{region}_removal_ratio"] for r in rows if f"{region}_removal_ratio" in r
            )
            for region in PRODUCT_REGION.values()
        },
        "lip_distance_bare": {
            "median": float(np.median(bare_d)),
            "p90": float(np.percentile(bare_d, 90)),
            "max": float(bare_d.max()),
        },
        "lip_distance_painted": {
            "p25": float(np.percentile(painted_d, 25)),
            "median": float(np.median(painted_d)),
            "below_4": int((painted_d < 4).sum()),
        },
        "natural_lip_log_ratio_mean": natural.mean(0).round(4).tolist(),
        "natural_lip_log_ratio_sd": natural.std(0).round(4).tolist(),
        "cases": rows,
    }


def _ratios(ratios: dict) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in ratios.items())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evals", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("bench-results/removal_bounds.json"))
    args = parser.parse_args()
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
    from mkdata.uv.layout import load_layout

    layout = load_layout()
    with MediaPipeFaceMesh(
        canonical_vertices=layout.vertices, triangles=layout.triangles
    ) as detector:
        collections = [collection_bounds(path, detector) for path in args.evals]
    result = {
        "benchmark": "removal_bounds",
        "command": "python benchmarks/removal_bounds.py "
        + " ".join(str(p) for p in args.evals)
        + f" --out {args.out}",
        "collections": collections,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    for c in collections:
        print(
            f"{c['folder']} ({c['pipeline']}, {c['n']} faces): lips RMSE nothing "
            f"{c['lips_rmse_nothing']:.4f}, removal {c['lips_rmse']:.4f}, with the painted "
            f"opacity known {c['lips_rmse_known_opacity']:.4f} ({c['known_opacity_ratio']:.2f}x); "
            f"lip test bare max {c['lip_distance_bare']['max']:.2f}, painted median "
            f"{c['lip_distance_painted']['median']:.2f} ({c['lip_distance_painted']['below_4']} "
            f"painted below 4); natural lips log(D/F) {c['natural_lip_log_ratio_mean']}"
        )
        print(
            "  against doing nothing, removal / with the painted colour and the found opacity: "
            + ", ".join(
                f"{region} {c['removal_ratio'][region]:.2f} / {ratio:.2f}"
                for region, ratio in c["found_opacity_ratio"].items()
            )
        )
        for key, what in (
            ("bare_known_ratio", "with the bare skin known (the unpainted run's albedo as B)"),
            (
                "bare_texture_known_ratio",
                "with its texture known (the unpainted run's albedo, shading and specular)",
            ),
            ("photo_known_ratio", "with B* as B (the removal head's target)"),
            (
                "photo_known_at_network_size_ratio",
                "with B*'s change at the coverage network's size",
            ),
        ):
            print(f"  {what}: {_ratios(c[key])}")
        if c["head"] is not None:
            print(
                f"  the removal head of {c['head']}: its change's correlation with B*'s "
                f"{c['head_correlation']:.2f}; removal with its bare skin alone: "
                + _ratios(c["head_ratio"])
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
