"""How far removal can get with a prior for the bare lips: the ceiling of `mkdata eval removal`.

Usage: python benchmarks/removal_bounds.py EVAL.json [EVAL.json ...] [--out FILE.json]

Each EVAL.json is the output of ``mkdata eval removal FOLDER -o EVAL.json``; its work folder
(``EVAL-cases/`` beside it) holds the painted photos, the runs of the painted and of the unpainted
photos. Per collection this reports, over the painted lipstick pixels (opacity > 0.02):

- ``lips_rmse_nothing`` and ``lips_rmse`` (what ``edit --sigma 1`` gives, from EVAL.json);
- ``lips_rmse_known_opacity``: the painted photo un-blended with the **painted opacity known
  exactly**, I = (I' - o S M) / (1 - o), the colour S M chosen so that the mean bare lip is the
  one the extractor predicted (its B rendered under the run's shading). What is left is the error
  of the predicted natural lip colour alone: no opacity estimate, however good, gets below it;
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


def collection_bounds(eval_json: Path, detector) -> dict:
    from mkdata.apps.portrait import load_portrait
    from mkdata.evaluation.face_paint import PaintedLook, face_regions, paint_look, photo_shading
    from mkdata.io.images import load_image
    from mkdata.makeup.natural_colours import region_log_ratio
    from mkdata.makeup.prior_extractor import PriorExtractor, seen_part

    report = json.loads(eval_json.read_text())
    work = _cases_folder(eval_json, report)
    extractor = PriorExtractor()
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
        _, opacities = paint_look(
            image.linear,
            PaintedLook.from_dict(case["look"]),
            regions,
            photo_shading(image.linear, regions),
        )
        painted = load_image(work / f"{case['case']}.png").linear
        bare = image.linear
        portrait = load_portrait(run_dir)
        opacity = np.clip(opacities["lipstick"], 0, 0.97)[..., None]
        sel = opacity[..., 0] > 0.02
        predicted = portrait.render(
            portrait.layer("bare") * portrait.layer("diffuse_shading") + portrait.layer("specular")
        )
        colour = (painted[sel] - (1 - opacity[sel]) * predicted[sel]).sum(0) / opacity[sel].sum(0)
        unblended = (painted - opacity * colour) / (1 - opacity)
        rmse = float(np.sqrt(((unblended[sel] - bare[sel]) ** 2).mean()))

        distances = {}
        for name, run in (
            ("bare", load_portrait(bare_dir, require_makeup=False)),
            ("painted", portrait),
        ):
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
                "lip_distance_bare": distances["bare"],
                "lip_distance_painted": distances["painted"],
                "natural_lip_log_ratio": [round(float(v), 4) for v in natural],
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
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
