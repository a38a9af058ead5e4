"""Can blush be told from natural cheek redness in one albedo? A measurement behind the README's
makeup section.

For each bare (non-makeup) albedo of the shared data, the cue a blush detector would use: the
chromaticity (log-ratio with the luminance removed) at the centre of each cheek, Gaussian-weighted
(sigma 12 texels at 256, the synthetic blush's spread), minus that of a ring around it (sigma 30),
averaged over both cheeks. The same faces then wear synthetic blush (mkdata.makeup.synthetic, its
colours and positions, fixed opacity 0.15 / 0.3 / 0.45). Reported: the cue along the mean blush
shift on bare and blushed faces (mean, sd), and how many blushed faces a detector with no false
alarm on these bare faces (threshold: bare mean + 3 sd) would find.

Usage: python benchmarks/blush_separability.py [ALBEDO_DIR] [--out FILE.json]
  ALBEDO_DIR: decompositions with non-makeup/ folders (default bench-results/extractor/albedos,
  written by benchmarks/train_eval_extractor.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from mkdata.makeup.synthetic import Blush, MakeupSpec, apply_makeup, sample_spec
from mkdata.makeup.training import load_albedo_folders
from mkdata.uv.layout import load_layout, rasterize_layout


def cheek_windows(raster, inner_sigma: float, ring_sigma: float) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per cheek, the Gaussian window at its centre and the ring around it, both over bare skin."""
    masks, n = raster.masks, raster.size
    skin = masks["skin_only"].float()
    rows, cols = torch.arange(n)[:, None].float(), torch.arange(n)[None].float()
    windows = []
    for side in ("left_cheek", "right_cheek"):
        ys, xs = torch.nonzero(masks[side], as_tuple=True)
        d2 = (rows - ys.float().mean()) ** 2 + (cols - xs.float().mean()) ** 2
        inner = torch.exp(-d2 / (2 * inner_sigma**2))
        ring = (torch.exp(-d2 / (2 * ring_sigma**2)) - inner).clamp(min=0) * skin
        windows.append((inner * skin, ring))
    return windows


def cheek_cue(albedo: torch.Tensor, windows) -> torch.Tensor:
    """(3,) centre-minus-ring chromaticity of the cheeks of a (3, N, N) albedo."""
    log = torch.log(albedo.clamp(min=0) + 0.02)
    chroma = log - log.mean(0, keepdim=True)
    cues = [(chroma * inner).sum((1, 2)) / inner.sum() - (chroma * ring).sum((1, 2)) / ring.sum() for inner, ring in windows]
    return torch.stack(cues).mean(0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("albedos", nargs="?", type=Path, default=Path("bench-results/extractor/albedos"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if not args.albedos.is_dir():
        print(f"{args.albedos} not found (run benchmarks/train_eval_extractor.py first)", file=sys.stderr)
        return 1
    raster = rasterize_layout(load_layout(), 256)
    bare = load_albedo_folders([args.albedos], raster).bare
    windows = cheek_windows(raster, 0.047 * raster.size, 0.117 * raster.size)
    natural = torch.stack([cheek_cue(b, windows) for b in bare])
    rng = np.random.default_rng(0)
    result = {"command": " ".join(sys.argv), "bare_faces": len(bare), "uv_size": raster.size,
              "natural_cue_mean": natural.mean(0).tolist(), "natural_cue_sd": natural.std(0).tolist(), "opacities": []}
    for opacity in (0.15, 0.3, 0.45):
        blushed = []
        for b in bare:
            spec = sample_spec(rng)
            while spec.blush is None:
                spec = sample_spec(rng)
            blush = Blush(spec.blush.colour, opacity, spec.blush.position, spec.blush.spread)
            blushed.append(cheek_cue(apply_makeup(b, MakeupSpec(blush=blush), raster).albedo, windows))
        blushed = torch.stack(blushed)
        shift = (blushed - natural).mean(0)
        axis = shift / shift.norm()
        z0, z1 = natural @ axis, blushed @ axis
        threshold = z0.mean() + 3 * z0.std()
        row = {"opacity": opacity, "shift": shift.tolist(), "bare_along_shift": [float(z0.mean()), float(z0.std())],
               "blushed_along_shift": [float(z1.mean()), float(z1.std())],
               "separation_in_bare_sd": float((z1.mean() - z0.mean()) / z0.std()),
               "found_at_no_false_alarm": float((z1 > threshold).float().mean()), "bare_over_threshold": int((z0 > threshold).sum())}
        result["opacities"].append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
