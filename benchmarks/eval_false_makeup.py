"""False makeup: mean coverage 1 - A over the skin that the extractor reports on non-makeup faces
(../shared/data mt-sample and ladn-sample, images/non-makeup), after the preview decomposition.

Usage: python benchmarks/eval_false_makeup.py [--pipeline preview] [--cache DIR] [--out FILE.json]
Refined albedos are cached (``--cache``) so extractor settings can be compared quickly.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

from mkdata.config import load_pipeline
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.steps.decompose import decompose
from mkdata.steps.unwrap import unwrap_portrait
from mkdata.uv.layout import load_layout, rasterize_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def albedos(pipeline: str, cache: Path) -> list[tuple[str, torch.Tensor]]:
    config, layout, detector = load_pipeline(pipeline), load_layout(), MediaPipeFaceMesh()
    out = []
    for folder in ("mt-sample", "ladn-sample"):
        root = SHARED / folder
        for path in sorted((root / "images" / "non-makeup").glob("*")):
            key = cache / f"{folder}_{path.stem}_{config.config_hash}.npy"
            if key.exists():
                out.append((f"{folder}/{path.name}", torch.from_numpy(np.load(key))))
                continue
            seg = (root / "segs" / "non-makeup" / path.name).with_suffix(".png")
            unwrapped = unwrap_portrait(path, config=config, detector=detector, layout=layout, mask_path=seg if seg.exists() else None)
            albedo = decompose(unwrapped, config).refined.albedo
            cache.mkdir(parents=True, exist_ok=True)
            np.save(key, albedo.numpy())
            out.append((f"{folder}/{path.name}", albedo))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--cache", type=Path, default=Path("bench-results/cache"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if not SHARED.is_dir():
        print(f"{SHARED} not found", file=sys.stderr)
        return 1
    items = albedos(args.pipeline, args.cache)
    raster = rasterize_layout(load_layout(), items[0][1].shape[-1])
    skin = raster.masks["skin"]
    extractor = PriorExtractor()
    rows = []
    for name, albedo in items:
        made = extractor.extract(albedo, raster)
        rows.append({"image": name, "mean_coverage": float((1 - made.alpha[0])[skin].mean())})
    values = [r["mean_coverage"] for r in rows]
    out = {"command": " ".join(sys.argv), "pipeline": args.pipeline, "extractor": "prior", "n_images": len(rows),
           "median": statistics.median(values), "mean": float(np.mean(values)), "p90": float(np.percentile(values, 90)),
           "share_at_most_0.02": float(np.mean([v <= 0.02 for v in values])), "target": 0.02, "per_image": rows}
    text = json.dumps(out, indent=1)
    if args.out:
        args.out.write_text(text)
    print(json.dumps({k: v for k, v in out.items() if k != "per_image"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
