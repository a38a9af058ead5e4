"""Decomposition against ground truth on synthetic portraits (real geometries, known materials).

For each geometry (the two public-domain portraits and, when present, non-makeup images of
../shared/data/mt-sample) and each lighting seed: refined-albedo RMSE after one gain per colour
channel, light-direction error (the fitted distant light, see mkdata.shading.sh), and the
re-rendered texture against T_f over observed skin. Then one face under three lightings: the
mutual RMSE of the refined albedos (relighting consistency).

Usage: python benchmarks/eval_synthetic.py --pipeline preview [--lightings 3] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

from mkdata.config import load_pipeline
from mkdata.demo import demo_portraits
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.io.images import load_image
from mkdata.metrics import rmse, rmse_after_gain
from mkdata.shading.sh import fit_directional_light
from mkdata.steps.decompose import decompose
from mkdata.steps.unwrap import loaded_from_linear, unwrap_loaded
from mkdata.synthetic import make_scene
from mkdata.uv.layout import load_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"




def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--lightings", type=int, default=3)
    parser.add_argument("--geometries", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    config, layout, detector = load_pipeline(args.pipeline), load_layout(), MediaPipeFaceMesh()
    paths = list(demo_portraits().values())
    if SHARED.is_dir():
        paths += sorted((SHARED / "mt-sample" / "images" / "non-makeup").glob("*.png"))[: max(0, args.geometries - 2)]
    rows, relight = [], []
    for path in paths[: args.geometries]:
        image = load_image(path)
        geometry = detector.detect(image.srgb8, source=str(path))
        photo = torch.from_numpy(image.linear).permute(2, 0, 1)
        albedos, masks, fixed = [], [], None
        for seed in range(args.lightings):
            scene = make_scene(photo, geometry, layout, uv_size=config.uv_size, seed=100 + seed,
                               subdivision=config.subdivision, albedo=fixed)
            fixed = scene.truth.albedo
            unwrapped = unwrap_loaded(loaded_from_linear(scene.image), geometry, config=config, layout=layout)
            result = decompose(unwrapped, config)
            seen = (unwrapped.texture.visibility > 0.5) & unwrapped.raster.covered
            normals = unwrapped.texture.normal.permute(1, 2, 0)[seen][::8]
            fitted, _, _ = fit_directional_light(result.refined.sh, normals)
            angle = math.degrees(math.acos(float((fitted * scene.truth.light_direction).sum().clamp(-1, 1))))
            skin = seen & unwrapped.raster.masks["skin_only"]
            rows.append({
                "geometry": path.name, "seed": 100 + seed,
                "albedo_rmse_gained": rmse_after_gain(result.refined.albedo, scene.truth.albedo, seen),
                "albedo_coarse_rmse_gained": rmse_after_gain(result.coarse.albedo, scene.truth.albedo, seen),
                "light_angle_deg": angle,
                "rerender_vs_completed_rmse_skin": rmse(result.refined.reconstruction, result.completion.texture, skin),
                "rerender_vs_truth_rmse_skin": rmse(result.refined.reconstruction, scene.truth.texture, skin),
            })
            albedos.append(result.refined.albedo)
            masks.append(seen)
            print(json.dumps(rows[-1]), flush=True)
        common = masks[0]
        for m in masks[1:]:
            common = common & m
        mutual = [rmse_after_gain(albedos[i], albedos[j], common) for i in range(len(albedos)) for j in range(i + 1, len(albedos))]
        relight.append({"geometry": path.name, "mutual_albedo_rmse": mutual})
    keys = [k for k in rows[0] if k not in ("geometry", "seed")]
    out = {
        "pipeline": config.name, "command": " ".join(sys.argv), "n_scenes": len(rows),
        "median": {k: statistics.median(r[k] for r in rows) for k in keys},
        "p90": {k: float(np.percentile([r[k] for r in rows], 90)) for k in keys},
        "relighting_mutual_albedo_rmse_median": statistics.median(x for r in relight for x in r["mutual_albedo_rmse"]),
        "relighting": relight, "per_scene": rows,
    }
    text = json.dumps(out, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(json.dumps({k: v for k, v in out.items() if k not in ("per_scene", "relighting")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
