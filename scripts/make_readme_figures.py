"""Regenerate the README's makeup pictures from the public-domain portraits (no research data).

For each portrait: decompose it (preview), put a synthetic look (mkdata.makeup.synthetic) on its
refined albedo, render the made-up albedo back under the portrait's own shading and specular into
the photo, then run the whole pipeline (unwrap, decompose, extract) on that synthetic portrait and
save its teaser sheet to docs/images/<name>_makeup_teaser_<prior|learned>.png.

Usage: python scripts/make_readme_figures.py [--out docs/images]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mkdata.config import load_pipeline
from mkdata.demo import demo_portraits
from mkdata.io.images import save_png_srgb
from mkdata.io.sheets import save_sheet
from mkdata.makeup.synthetic import Blush, Eyeliner, Eyeshadow, Lipstick, MakeupSpec, apply_makeup
from mkdata.pipeline import run_portrait, teaser_panels
from mkdata.render.render_back import render_back
from mkdata.steps.decompose import decompose
from mkdata.steps.unwrap import to_hwc, unwrap_portrait

LOOKS = {
    "grace_hopper": MakeupSpec(lipstick=Lipstick((0.72, 0.08, 0.16), 0.85), eyeshadow=Eyeshadow((0.40, 0.22, 0.45), 0.6),
                               blush=Blush((0.85, 0.38, 0.40), 0.35), eyeliner=Eyeliner()),
    "astronaut": MakeupSpec(lipstick=Lipstick((0.85, 0.30, 0.35), 0.7), eyeshadow=Eyeshadow((0.55, 0.38, 0.25), 0.5),
                            blush=Blush((0.90, 0.45, 0.45), 0.3)),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--extractor", default="prior", help="'prior' or a checkpoint of mkdata train extractor")
    args = parser.parse_args()
    config = load_pipeline("preview")
    for name, path in demo_portraits().items():
        unwrapped = unwrap_portrait(path, config=config)
        d = decompose(unwrapped, config)
        made = apply_makeup(d.refined.albedo, LOOKS[name], unwrapped.raster)
        texture = made.albedo * d.refined.diffuse_shading + d.refined.specular
        portrait = render_back(texture.clamp(0, 1), unwrapped.view, unwrapped.image_tensor()).image
        synthetic_path = args.out / f"{name}_synthetic_makeup.png"
        save_png_srgb(synthetic_path, to_hwc(portrait))
        result = run_portrait(synthetic_path, config=config, extractor=args.extractor)
        tag = "prior" if args.extractor == "prior" else "learned"
        save_sheet(args.out / f"{name}_makeup_teaser_{tag}.png", teaser_panels(result), columns=6, height=200)
        synthetic_path.unlink()
        print(args.out / f"{name}_makeup_teaser_{tag}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
