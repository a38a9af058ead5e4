"""Does lipstick smooth the lips' texture in the refined albedo? A measurement behind the README's
makeup section (a cue that was tried for the prior extractor and not adopted).

Over an even product colour the alpha blend keeps A of the bare detail (D = A B + (1 - A) M), so
the synthetic generator's lipstick of opacity a leaves (1 - a) of the lips' fine texture. The cue:
per face, log(texture(lips) / texture(skin)), where texture is the spread of the albedo minus its
Gaussian blur (sigma 1.5 texels at 256) taken over the region alone, on the region's core (2
texels inside its edge at 256). Reported in standard deviations of the cue over the bare faces
(z > 0: smoother lips than natural), for the non-makeup and the makeup samples of each dataset,
and for every bare face wearing a synthetic lipstick of opacity 0.4 / 0.7 / 0.9 (colours from
mkdata.makeup.synthetic.sample_spec).

Usage: python benchmarks/lip_texture.py DATASET [DATASET ...] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

OPACITIES = (0.4, 0.7, 0.9)


def texture(albedo: torch.Tensor, region: torch.Tensor) -> float:
    """Spread of the fine detail of (3, N, N) ``albedo`` over the core of the bool ``region``."""
    from mkdata.makeup.prior_extractor import _normalised_blur
    from mkdata.render.filters import dilate

    n = albedo.shape[-1]
    core = region & ~dilate(~region, max(1, round(2 * n / 256)))
    weight = core.to(albedo.dtype)[None]
    detail = (albedo - _normalised_blur(albedo, weight, 1.5 * n / 256)).mean(0)
    return float(detail[core].std())


def lip_texture(albedo: torch.Tensor, raster) -> float:
    return math.log(texture(albedo, raster.masks["lips"]) / texture(albedo, raster.masks["skin_only"]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.makeup.synthetic import Lipstick, MakeupSpec, apply_makeup, sample_spec
    from mkdata.uv.layout import load_layout, rasterize_layout

    rasters, cue, synthetic = {}, {}, {a: [] for a in OPACITIES}
    i = 0
    for dataset in args.datasets:
        for _, row in read_catalog(dataset, "status == 'ok' and label != 'unknown'").iterrows():
            size = int(row["uv_size"])
            raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
            albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
            cue.setdefault((dataset.name, row["label"]), []).append(lip_texture(albedo, raster))
            if row["label"] == "non-makeup":
                colour = (sample_spec(np.random.default_rng(1000 + i)).lipstick or Lipstick()).colour
                for a in OPACITIES:
                    made = apply_makeup(albedo, MakeupSpec(lipstick=replace(Lipstick(), colour=colour, opacity=a)), raster)
                    synthetic[a].append(lip_texture(made.albedo, raster))
                i += 1
    bare = np.concatenate([v for (_, label), v in cue.items() if label == "non-makeup"])
    mean, sd = float(bare.mean()), float(bare.std())

    def z(values):
        return (mean - np.asarray(values)) / sd  # > 0: smoother than natural lips

    out = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "natural_log_ratio_mean": mean, "natural_log_ratio_sd": sd, "bare_faces": int(len(bare)),
        "bare_z_max": float(z(bare).max()),
        "samples": {f"{name} {label}": {"faces": len(v), "z_median": float(np.median(z(v))), "z_max": float(z(v).max()),
                                        "over_bare_z_max": int((z(v) > z(bare).max()).sum())}
                    for (name, label), v in sorted(cue.items())},
        "synthetic_lipstick": {str(a): {"z_median": float(np.median(z(v))), "expected_z": float(-math.log(1 - a) / sd),
                                        "over_bare_z_max": int((z(v) > z(bare).max()).sum()), "faces": len(v)}
                               for a, v in synthetic.items()},
    }
    print(json.dumps(out, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
