"""Makeup extractors on the albedos of built datasets (no pipeline work: reads the EXRs).

- false makeup: the extractor on every non-makeup sample's refined albedo; mean (1 - A) over the
  UV skin (target <= 0.02 on every face);
- synthetic looks over real bare bases: each non-makeup albedo wears a random look
  (mkdata.makeup.synthetic.sample_spec, seed 1000 + i; ``--looks N``: N looks per face); makeup-blend RMSE, alpha MAE and bare RMSE
  over the skin against the generator's exact layers (targets 0.03 / 0.05 / 0.03);
- recall on real makeup samples: mean (1 - A) over lips, eye surrounds and cheeks.

With ``--extractor as-built``, each sample gets the extractor its catalog row records: for a
dataset of ``mkdata build`` (default ``prior:dataset``) a non-makeup face gets the subspace fitted
without its fold, which never saw it (mkdata.dataset.bare_subspaces), so this evaluates the
build's default extractor on held-out bare bases.

With ``--cross-fit K`` (two datasets), the prior extractor gets a bare-skin subspace for each
dataset fitted on the *other* dataset's non-makeup faces (``fit_dataset(kind="albedo",
where="label == 'non-makeup'")``, the API behind ``mkdata model fit``), so every face is held out.

Usage: python benchmarks/eval_extractor_dataset.py DATASET [DATASET ...] [--extractor prior|prior:BARE.npz|CKPT|as-built]
       [--cross-fit K] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--extractor", default="prior")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--looks", type=int, default=1, help="synthetic looks per bare face (the first is seed 1000 + i)")
    parser.add_argument("--cross-fit", type=int, default=None, metavar="K",
                        help="two datasets: a K-component bare-skin subspace per dataset, fitted on the other one")
    args = parser.parse_args(argv)
    if args.cross_fit and len(args.datasets) != 2:
        parser.error("--cross-fit needs exactly two datasets")
    result = evaluate(args.datasets, args.extractor, args.limit, cross_fit=args.cross_fit, looks=args.looks)
    text = json.dumps(result, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(json.dumps(result["summary"], indent=1))
    return 0


def evaluate(datasets, extractor_spec="prior", limit=None, cross_fit=None, looks=1) -> dict:
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.metrics import rmse
    from mkdata.steps.extract import load_extractor
    from mkdata.uv.layout import load_layout, rasterize_layout

    from mkdata.dataset.bare_subspaces import recorded_spec

    as_built = extractor_spec == "as-built"
    extractor = None if as_built else load_extractor(extractor_spec)
    extractors = {d: extractor for d in datasets}
    loaded = {}

    def extractor_of(dataset, row):
        if not as_built:
            return extractors[dataset]
        spec = recorded_spec(dataset, row["extractor"])
        if spec not in loaded:
            loaded[spec] = load_extractor(spec)
        return loaded[spec]
    if cross_fit:
        from mkdata.makeup.bare_subspace import BareSubspace
        from mkdata.makeup.prior_extractor import PriorExtractor
        from mkdata.model.makeup_model import fit_dataset

        for d, other in zip(datasets, datasets[::-1]):
            model = fit_dataset(other, kind="albedo", n_components=cross_fit, where="label == 'non-makeup'", holdout=0)
            extractors[d] = PriorExtractor(bare_subspace=BareSubspace.from_model(model, f"{Path(other).name}-bare-k{cross_fit}"))
        extractor_spec = f"prior with a bare-skin subspace (K={cross_fit}) fitted on the other dataset"
    rasters = {}
    bare_rows, makeup_rows = [], []
    for dataset in datasets:
        frame = read_catalog(dataset, "status == 'ok'")
        for _, row in frame.iterrows():
            (bare_rows if row["label"] == "non-makeup" else makeup_rows).append((dataset, row))
    if limit:
        bare_rows, makeup_rows = bare_rows[:limit], makeup_rows[:limit]
    per_face, synthetic, recall = [], [], []
    for i, (dataset, row) in enumerate(bare_rows):
        size = int(row["uv_size"])
        raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
        skin = raster.masks["skin"]
        albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
        extractor = extractor_of(dataset, row)
        out = extractor.extract(albedo, raster)
        per_face.append({"id": row["id"], "source": row["source_path"], "extractor": row["extractor"],
                         "false_makeup": float((1 - out.alpha[0])[skin].mean())})
        for j in range(looks):
            made = apply_makeup(albedo, sample_spec(np.random.default_rng(1000 + i + 100_000 * j)), raster)
            got = extractor.extract(made.albedo, raster)
            synthetic.append({
                "id": row["id"], "look": j, "foundation": made.spec.foundation is not None,
                "blend_rmse": rmse(got.makeup_blend, made.makeup_blend, skin),
                "alpha_mae": float((got.alpha - made.alpha)[0][skin].abs().mean()),
                "bare_rmse": rmse(got.bare, made.bare, skin),
                "true_mean_makeup": float((1 - made.alpha[0])[skin].mean()),
                "found_mean_makeup": float((1 - got.alpha[0])[skin].mean()),
            })
    for dataset, row in makeup_rows:
        size = int(row["uv_size"])
        raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
        albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
        out = extractor_of(dataset, row).extract(albedo, raster)
        masks = raster.masks
        recall.append({"id": row["id"], "source": row["source_path"],
                       **{f"{r}_makeup": float((1 - out.alpha[0])[masks[r]].mean()) for r in ("lips", "eye_surrounds", "cheeks")}})

    def med(rows, key):
        return statistics.median(r[key] for r in rows) if rows else None

    false = [r["false_makeup"] for r in per_face]
    summary = {
        "extractor": extractor_spec, "non_makeup_faces": len(per_face), "makeup_faces": len(recall),
        "false_makeup_median": statistics.median(false) if false else None, "false_makeup_max": max(false) if false else None,
        "false_makeup_over_0.02": sum(f > 0.02 for f in false),
        "synthetic_blend_rmse_median": med(synthetic, "blend_rmse"), "synthetic_alpha_mae_median": med(synthetic, "alpha_mae"),
        "synthetic_bare_rmse_median": med(synthetic, "bare_rmse"),
        "synthetic_looks": len(synthetic), "synthetic_looks_with_foundation": sum(r["foundation"] for r in synthetic),
        **{f"synthetic_{k}_median_{name}": med([r for r in synthetic if r["foundation"] == flag], k)
           for name, flag in (("with_foundation", True), ("without_foundation", False)) for k in ("blend_rmse", "alpha_mae", "bare_rmse")},
        "synthetic_blend_rmse_p90": float(np.percentile([r["blend_rmse"] for r in synthetic], 90)) if synthetic else None,
        "real_makeup_lips_median": med(recall, "lips_makeup"), "real_makeup_eyes_median": med(recall, "eye_surrounds_makeup"),
        "real_makeup_cheeks_median": med(recall, "cheeks_makeup"),
    }
    return {"command": " ".join([Path(sys.executable).name, *sys.argv]), "summary": summary,
            "false_makeup": per_face, "synthetic": synthetic, "real_makeup": recall}


if __name__ == "__main__":
    raise SystemExit(main())
