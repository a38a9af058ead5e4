"""Train the extractor E on the shared data and compare it with the default prior extractor.

1. Decompose (preview preset) every image of ../shared/data mt-sample and ladn-sample into
   DIR/albedos/<folder>/<makeup|non-makeup>/<name>/ (skipped when already there).
2. Train E (``mkdata train extractor``) at 128x128 on the makeup albedos and on half of the bare
   ones (the other half is held out), with synthetic makeup.
3. Evaluate both extractors on synthetic makeup over the held-out bare albedos (blend RMSE,
   alpha MAE, bare RMSE over the skin) and on false makeup (mean 1 - A over the skin of the
   held-out bare albedos). Seconds per image for each extractor; training seconds per step.

Usage: python benchmarks/train_eval_extractor.py [--steps 300] [--dir bench-results/extractor]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.config import load_pipeline
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.synthetic import apply_makeup, sample_spec
from mkdata.makeup.training import AlbedoSet, LearnedExtractor, TrainSettings, load_albedo_folders, train_extractor
from mkdata.metrics import rmse
from mkdata.steps.decompose import decompose, write_decomposition
from mkdata.steps.unwrap import unwrap_portrait
from mkdata.uv.layout import load_layout, rasterize_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def decompose_all(root: Path) -> None:
    config, layout, detector = load_pipeline("preview"), load_layout(), MediaPipeFaceMesh()
    for folder in ("mt-sample", "ladn-sample"):
        for path in sorted((SHARED / folder / "images").rglob("*")):
            if not path.is_file():
                continue
            label = path.parent.name
            out = root / folder / label / path.stem
            if (out / "materials.exr").is_file():
                continue
            seg = (SHARED / folder / "segs" / label / path.name).with_suffix(".png")
            unwrapped = unwrap_portrait(path, config=config, detector=detector, layout=layout, mask_path=seg if seg.exists() else None)
            write_decomposition(decompose(unwrapped, config), out, config=config)
            print(f"decomposed {path}", flush=True)


def evaluate(extractor, bases, raster, rng_seed: int = 7) -> dict:
    skin = raster.masks["skin"]
    rng = np.random.default_rng(rng_seed)
    blend, alpha, bare, false, seconds = [], [], [], [], []
    for base in bases:
        made = apply_makeup(base, sample_spec(rng), raster)
        start = time.perf_counter()
        out = extractor.extract(made.albedo, raster)
        seconds.append(time.perf_counter() - start)
        blend.append(rmse(out.makeup_blend, made.makeup_blend, skin))
        alpha.append(float((out.alpha - made.alpha)[0][skin].abs().mean()))
        bare.append(rmse(out.bare, made.bare, skin))
        false.append(float((1 - extractor.extract(base, raster).alpha[0])[skin].mean()))
    med = statistics.median
    return {"blend_rmse": med(blend), "alpha_mae": med(alpha), "bare_rmse": med(bare),
            "false_makeup_median": med(false), "false_makeup_max": max(false), "seconds_per_image": med(seconds)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--dir", type=Path, default=Path("bench-results/extractor"))
    args = parser.parse_args()
    if not SHARED.is_dir():
        print(f"{SHARED} not found", file=sys.stderr)
        return 1
    decompose_all(args.dir / "albedos")
    raster = rasterize_layout(load_layout(), 128)
    data = load_albedo_folders([args.dir / "albedos"], raster)
    held_out, train_bare = data.bare[::2], data.bare[1::2]
    settings = TrainSettings(uv_size=128, steps=args.steps, checkpoint_every=100)
    start = time.perf_counter()
    train_extractor(AlbedoSet(makeup=data.makeup, bare=train_bare), raster, settings, args.dir / "extractor.ckpt", resume=True)
    train_seconds = time.perf_counter() - start
    result = {
        "command": " ".join(sys.argv),
        "data": f"{len(data.makeup)} makeup and {len(data.bare)} non-makeup albedos (preview decomposition of mt-sample + ladn-sample); {len(held_out)} bare held out",
        "train_steps": args.steps, "train_seconds_per_step": train_seconds / max(args.steps, 1),
        "prior": evaluate(PriorExtractor(), held_out, raster),
        "learned": evaluate(LearnedExtractor(args.dir / "extractor.ckpt"), held_out, raster),
        "targets": {"blend_rmse": 0.03, "alpha_mae": 0.05, "bare_rmse": 0.03, "false_makeup": 0.02},
    }
    (args.dir / "comparison.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
