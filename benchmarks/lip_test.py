"""The prior extractor's lip test (``PriorExtractorSettings.lip_test``) on built datasets: what it
finds, its thresholds on held-out statistics, and what perfect regions would be worth.

On the non-makeup faces of the datasets, each wearing ``--looks`` synthetic looks (the looks of
eval_extractor_dataset.py: seed 1000 + i + 100000 j), with the extractor each catalog row records
(``mkdata build``'s default: the face's held-out bare-skin subspace):

- ``lips``: with the lip test off and on, how many synthetic lipsticks are found in full (mean lip
  evidence > 0.8) or missed (< 0.5), the mean coverage found over the lips of those found against
  the true one, and the largest coverage found over the lips of the bare faces;
- ``held_out``: the lip test with its statistics taken, for each bare face, from the other faces
  (leave one out): the bare faces' distances (median, 90th percentile, largest), and for each
  ``--thresholds LOW,HIGH`` pair the medians of eval_extractor_dataset.py (blend, alpha, bare) with
  the false makeup of the bare faces and the coverage of their lips;
- ``oracle`` (``--oracle``): the makeup-blend median with the lip test off when the true layers are
  put back one region at a time (what a perfect extractor in that region would be worth).

Usage: python benchmarks/lip_test.py DATASET [DATASET ...] [--looks 3] [--thresholds 2.5,4 ...]
       [--oracle] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ORACLE_REGIONS = (("lips",), ("eye_surrounds",), ("cheeks",), ("brows",), ("forehead", "nose", "chin", "other_skin"))


def load_cases(datasets, looks: int) -> list[dict]:
    """The bare faces of the datasets, their recorded extractors and their synthetic looks."""
    from mkdata.dataset.bare_subspaces import recorded_spec
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.steps.extract import load_extractor
    from mkdata.uv.layout import load_layout, rasterize_layout

    rows = [(d, row) for d in datasets for _, row in read_catalog(d, "status == 'ok' and label == 'non-makeup'").iterrows()]
    rasters, extractors, cases = {}, {}, []
    for i, (dataset, row) in enumerate(rows):
        size = int(row["uv_size"])
        raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
        spec = recorded_spec(dataset, row["extractor"])
        if spec not in extractors:
            extractors[spec] = load_extractor(spec)
        albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
        made = [apply_makeup(albedo, sample_spec(np.random.default_rng(1000 + i + 100_000 * j)), raster) for j in range(looks)]
        cases.append({"id": row["id"], "raster": raster, "extractor": extractors[spec], "albedo": albedo, "looks": made})
    return cases


def with_settings(case: dict, settings, lip_stats=None):
    from mkdata.makeup.prior_extractor import PriorExtractor

    base = case["extractor"]
    extractor = PriorExtractor(settings, base.bare_subspace)
    extractor._subspaces = base._subspaces  # the resampled subspace, made once
    if lip_stats is not None:
        extractor.lip_stats = lip_stats
    return extractor


def lips_found(cases, settings) -> dict:
    found_full = missed = 0
    found_cov, true_cov, bare_max = [], [], 0.0
    for case in cases:
        raster = case["raster"]
        lips = raster.masks["lips"]
        extractor = with_settings(case, settings)
        bare_max = max(bare_max, float((1 - extractor.extract(case["albedo"], raster).alpha[0])[lips].mean()))
        for made in case["looks"]:
            if made.spec.lipstick is None:
                continue
            prior, noise = extractor.bare_prior(made.albedo, raster)
            evidence = float(extractor.evidence(made.albedo, prior, noise, raster)[0][lips].mean())
            found_full += evidence > 0.8
            missed += evidence < 0.5
            if evidence > 0.8:
                found_cov.append(float((1 - extractor.extract(made.albedo, raster).alpha[0])[lips].mean()))
                true_cov.append(float((1 - made.alpha[0])[lips].mean()))
    return {"lipsticks": sum(m.spec.lipstick is not None for c in cases for m in c["looks"]), "found_in_full": found_full,
            "missed": missed, "found_mean_coverage": float(np.mean(found_cov)), "true_mean_coverage": float(np.mean(true_cov)),
            "bare_lips_max_coverage": bare_max}


def medians(cases, extractors, oracle=()) -> dict:
    """The medians of eval_extractor_dataset.py over the looks, and the bare faces' false makeup."""
    from mkdata.metrics import rmse

    looks, false, bare_lips = [], [], []
    for case, extractor in zip(cases, extractors):
        raster = case["raster"]
        skin, lips = raster.masks["skin"], raster.masks["lips"]
        bare = extractor.extract(case["albedo"], raster)
        false.append(float((1 - bare.alpha[0])[skin].mean()))
        bare_lips.append(float((1 - bare.alpha[0])[lips].mean()))
        for made in case["looks"]:
            got = extractor.extract(made.albedo, raster)
            blend = got.makeup_blend.clone()
            for region in oracle:
                blend[:, raster.masks[region]] = made.makeup_blend[:, raster.masks[region]]
            looks.append({"blend": rmse(blend, made.makeup_blend, skin), "bare": rmse(got.bare, made.bare, skin),
                          "alpha": float((got.alpha - made.alpha)[0][skin].abs().mean())})
    out = {f"{k}_median": statistics.median(r[k] for r in looks) for k in ("blend", "alpha", "bare")}
    return {**out, "false_makeup_max": max(false), "false_makeup_over_0.02": sum(f > 0.02 for f in false),
            "bare_lips_coverage_top": sorted(bare_lips)[-3:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--looks", type=int, default=3)
    parser.add_argument("--thresholds", nargs="*", default=["3,4.5", "2.5,4", "2,4", "2.5,3.5"])
    parser.add_argument("--oracle", action="store_true")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from mkdata.makeup.prior_extractor import PriorExtractorSettings, lip_log_ratio

    cases = load_cases(args.datasets, args.looks)
    on = PriorExtractorSettings()
    off = replace(on, lip_test=False)
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "bare_faces": len(cases), "looks": args.looks,
              "lips": {"lip_test_off": lips_found(cases, off), "lip_test_on": lips_found(cases, on)}}
    print(json.dumps(result["lips"], indent=1), flush=True)

    ratios = np.array([lip_log_ratio(c["albedo"], c["extractor"].bare_prior(c["albedo"], c["raster"])[0], c["raster"]).double().numpy()
                       for c in cases])
    held_out_stats, distances = [], []
    for k, case in enumerate(cases):
        others = np.delete(ratios, k, 0)
        stats = (tuple(others.mean(0)), tuple(map(tuple, np.cov(others.T))))
        held_out_stats.append(stats)
        extractor = with_settings(case, on, stats)
        prior = extractor.bare_prior(case["albedo"], case["raster"])[0]
        distances.append(float(extractor.lip_distance(case["albedo"], prior, case["raster"])))
    held_out = {"distance_median": float(np.median(distances)), "distance_p90": float(np.percentile(distances, 90)),
                "distance_max": max(distances), "thresholds": {}}
    for pair in args.thresholds:
        low, high = (float(v) for v in pair.split(","))
        settings = replace(on, lip_test_low=low, lip_test_high=high)
        held_out["thresholds"][pair] = medians(cases, [with_settings(c, settings, s) for c, s in zip(cases, held_out_stats)])
        print(pair, json.dumps(held_out["thresholds"][pair]), flush=True)
    result["held_out"] = held_out
    if args.oracle:
        plain = [with_settings(c, off) for c in cases]
        result["oracle_lip_test_off"] = {"none": medians(cases, plain)["blend_median"]}
        for regions in ORACLE_REGIONS:
            result["oracle_lip_test_off"]["+".join(regions)] = medians(cases, plain, regions)["blend_median"]
        print(json.dumps(result["oracle_lip_test_off"]), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
