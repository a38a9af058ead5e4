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
from mkdata.demo import LOOKS, demo_portraits, wear_look
from mkdata.io.images import save_png_srgb
from mkdata.io.sheets import save_sheet
from mkdata.pipeline import run_portrait, teaser_panels


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--extractor", default="prior", help="'prior' or a checkpoint of mkdata train extractor")
    args = parser.parse_args()
    config = load_pipeline("preview")
    for name, path in demo_portraits().items():
        portrait, _ = wear_look(path, LOOKS[name][0], config)
        synthetic_path = args.out / f"{name}_synthetic_makeup.png"
        save_png_srgb(synthetic_path, portrait)
        result = run_portrait(synthetic_path, config=config, extractor=args.extractor)
        tag = "prior" if args.extractor == "prior" else "learned"
        save_sheet(args.out / f"{name}_makeup_teaser_{tag}.png", teaser_panels(result), columns=6, height=200)
        synthetic_path.unlink()
        print(args.out / f"{name}_makeup_teaser_{tag}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
