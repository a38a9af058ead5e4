"""Where an extractor's errors on synthetic looks come from: per look, the share of the squared
makeup-blend and bare-skin error that lies in each UV region, and the blend error of looks with
and without each layer. The looks are those of eval_extractor_dataset.py (seed 1000 + i + 100000 j
for the i-th non-makeup face and its j-th look), so the two scripts see the same cases.

Usage: python benchmarks/extractor_error_breakdown.py DATASET [DATASET ...] [--looks N]
       [--extractor prior|prior:BARE.npz|CKPT] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

REGIONS = ("lips", "eye_surrounds", "cheeks", "brows", "forehead", "nose", "chin", "other_skin")
LAYERS = ("foundation", "blush", "eyeshadow", "eyeliner", "brow_tint", "lipstick")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--looks", type=int, default=3)
    parser.add_argument("--extractor", default="prior")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.steps.extract import load_extractor
    from mkdata.uv.layout import load_layout, rasterize_layout

    extractor = load_extractor(args.extractor)
    rasters, rows, i = {}, [], 0
    for dataset in args.datasets:
        for _, row in read_catalog(dataset, "status == 'ok' and label == 'non-makeup'").iterrows():
            size = int(row["uv_size"])
            raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
            skin = raster.masks["skin"]
            albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
            for j in range(args.looks):
                made = apply_makeup(albedo, sample_spec(np.random.default_rng(1000 + i + 100_000 * j)), raster)
                got = extractor.extract(made.albedo, raster)
                blend = ((got.makeup_blend - made.makeup_blend) ** 2).mean(0)
                bare = ((got.bare - made.bare) ** 2).mean(0)
                out = {"id": row["id"], "look": j, "layers": [k for k, v in made.spec.to_dict().items() if v is not None],
                       "blend_rmse": float(blend[skin].mean().sqrt()), "bare_rmse": float(bare[skin].mean().sqrt())}
                for region in REGIONS:
                    inside = raster.masks[region] & skin
                    out[f"blend_share_{region}"] = float(blend[inside].sum() / blend[skin].sum().clamp(min=1e-12))
                    out[f"bare_share_{region}"] = float(bare[inside].sum() / bare[skin].sum().clamp(min=1e-12))
                if "blush" in out["layers"]:
                    cheeks = raster.masks["cheeks"]
                    out["cheek_coverage_true"] = float((1 - made.alpha[0])[cheeks].mean())
                    out["cheek_coverage_found"] = float((1 - got.alpha[0])[cheeks].mean())
                rows.append(out)
            i += 1
    plain = [r for r in rows if "foundation" not in r["layers"]]
    summary = {
        "extractor": args.extractor, "looks": len(rows), "looks_without_foundation": len(plain),
        "mean_share_without_foundation": {
            kind: {region: float(np.mean([r[f"{kind}_share_{region}"] for r in plain])) for region in REGIONS}
            for kind in ("blend", "bare")},
        "blend_rmse_median_with_and_without_layer (looks without foundation)": {
            layer: [statistics.median([r["blend_rmse"] for r in plain if (layer in r["layers"]) == flag] or [float("nan")])
                    for flag in (True, False)] for layer in LAYERS if layer != "foundation"},
        "blush_cheek_coverage_median_true_found": [
            statistics.median([r[k] for r in rows if k in r] or [float("nan")]) for k in ("cheek_coverage_true", "cheek_coverage_found")],
    }
    print(json.dumps(summary, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"command": " ".join(sys.argv), "summary": summary, "looks": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
