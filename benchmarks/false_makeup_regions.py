"""Where the false makeup of bare faces lies: mean 1 - A over the UV skin of each bare run that
``mkdata eval removal`` leaves in its cases folder (``CASES/NAME-bare/materials.exr``), split by
region (lips, eye surrounds, cheeks, brows, the rest of the face), in the units of the removal
report's ``false_makeup`` (each part is its share of the whole-skin mean).

Usage: python benchmarks/false_makeup_regions.py CASES [CASES ...] [--top 6] [--out FILE.json]
(e.g. the ``r-cases/`` folder of ``mkdata eval removal ../shared/data/ladn-sample --pipeline
preview -o r.json``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REGIONS = ("lips", "eye_surrounds", "cheeks", "brows")


def face_parts(run: Path) -> dict:
    from mkdata.io.exr import read_exr
    from mkdata.uv.layout import load_layout, rasterize_layout

    exr = read_exr(run / "materials.exr")
    coverage = 1 - exr.layer("alpha")[..., 0]
    masks = {
        k: v.numpy() for k, v in rasterize_layout(load_layout(), coverage.shape[0]).masks.items()
    }
    skin = masks["skin"]
    total = float(coverage[skin].mean())
    parts = {k: float(coverage[skin & masks[k]].sum() / skin.sum()) for k in REGIONS}
    parts["other"] = total - sum(parts.values())
    return {"face": run.name.removesuffix("-bare"), "false_makeup": total, "parts": parts}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="+", type=Path)
    parser.add_argument("--top", type=int, default=6)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    result = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "collections": {}}
    for folder in args.cases:
        rows = sorted(
            (face_parts(run) for run in sorted(folder.glob("*-bare")) if run.is_dir()),
            key=lambda row: -row["false_makeup"],
        )
        values = [row["false_makeup"] for row in rows]
        result["collections"][str(folder)] = {
            "faces": len(rows),
            "median": statistics.median(values) if values else None,
            "max": max(values, default=None),
            "over_0.02": sum(v > 0.02 for v in values),
            "strongest": rows[: args.top],
        }
    from run import write_json

    text = write_json(result, args.out, indent=1)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
