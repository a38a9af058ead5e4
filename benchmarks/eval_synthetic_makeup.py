"""The prior extractor on synthetic makeup over procedural bare albedos (no research data):
per look (seeds 0-5, looks from mkdata.makeup.synthetic.sample_spec with seed 50 + s), the
makeup-blend RMSE, alpha MAE and bare RMSE over the skin, whether the look has foundation, and the
false makeup the extractor reports on the bare albedo itself.

Usage: python benchmarks/eval_synthetic_makeup.py [--size 256] [--looks 6]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.synthetic import apply_makeup, sample_spec
from mkdata.metrics import rmse
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import load_layout, rasterize_layout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--looks", type=int, default=6)
    args = parser.parse_args()
    raster = rasterize_layout(load_layout(), args.size)
    skin = raster.masks["skin"]
    extractor = PriorExtractor()
    rows = []
    for seed in range(args.looks):
        bare = skin_albedo(raster, np.random.default_rng(seed))
        made = apply_makeup(bare, sample_spec(np.random.default_rng(50 + seed)), raster)
        out = extractor.extract(made.albedo, raster)
        rows.append({
            "seed": seed, "foundation": made.spec.foundation is not None,
            "blend_rmse": rmse(out.makeup_blend, made.makeup_blend, skin),
            "alpha_mae": float((out.alpha - made.alpha)[0][skin].abs().mean()),
            "bare_rmse": rmse(out.bare, made.bare, skin),
            "false_makeup_on_bare": float((1 - extractor.extract(bare, raster).alpha[0])[skin].mean()),
        })
    print(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
