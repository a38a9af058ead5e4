"""Real makeup: how much of the lips and eye surrounds the extractor finds made up on the makeup
faces of built datasets (mean 1 - A over each region), with sheets of the ten strongest and the
ten weakest faces.

Usage: python benchmarks/real_makeup_coverage.py DATASET [DATASET ...] [--extractor prior] [--out
FILE.json]

Each makeup face's stored albedo is extracted again with ``--extractor`` (default ``prior``, what a
single portrait gets; the visibility of the EXR is passed), so datasets built with another
extractor can be compared. Sheets go beside ``--out``.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
import torch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--extractor", default="prior")
    parser.add_argument("--out", type=Path, default=Path("bench-results/real_makeup_coverage.json"))
    args = parser.parse_args()
    from mkdata.dataset.catalog import read_catalog
    from mkdata.io.exr import read_exr
    from mkdata.io.sheets import Panel, over_checker, save_sheet
    from mkdata.steps.extract import load_extractor
    from mkdata.uv.layout import load_layout, rasterize_layout

    extractor = load_extractor(args.extractor)
    rows, rasters = [], {}
    for dataset in args.datasets:
        for _, row in read_catalog(dataset, "status == 'ok' and label == 'makeup'").iterrows():
            exr = read_exr(dataset / row["exr_path"])
            albedo = torch.from_numpy(exr.layer("albedo").transpose(2, 0, 1).copy())
            visibility = (
                torch.from_numpy(exr.layer("visibility")[..., 0].copy())
                if "visibility" in exr.layers
                else None
            )
            key = (row["uv_layout"], albedo.shape[-1])
            raster = rasters.setdefault(
                key, rasterize_layout(load_layout(row["uv_layout"]), albedo.shape[-1])
            )
            made = extractor.extract(albedo, raster, visibility=visibility)
            cover = 1 - made.alpha[0]
            rows.append(
                {
                    "dataset": str(dataset),
                    "id": row["id"],
                    "source_path": row["source_path"],
                    "lips": float(cover[raster.masks["lips"]].mean()),
                    "eye_surrounds": float(cover[raster.masks["eye_surrounds"]].mean()),
                    "skin": float(cover[raster.masks["skin"]].mean()),
                    "_panels": (albedo, made, raster),
                }
            )
    for row in rows:
        row["lips_and_eyes"] = (row["lips"] + row["eye_surrounds"]) / 2
    ranked = sorted(rows, key=lambda r: r["lips_and_eyes"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    hwc = lambda t: t.permute(1, 2, 0).numpy()  # noqa: E731
    for name, chosen in (("strongest", ranked[::-1][:10]), ("weakest", ranked[:10])):
        panels = []
        for r in chosen:
            albedo, made, raster = r["_panels"]
            face = raster.covered.float().numpy()
            panels += [
                Panel(over_checker(hwc(albedo), face), f"{Path(r['source_path']).name[:18]} D"),
                Panel(over_checker(hwc(made.bare), face), "bare B"),
                Panel(
                    made.alpha[0].numpy(),
                    f"A: lips {r['lips']:.2f} eyes {r['eye_surrounds']:.2f}",
                    data=True,
                ),
            ]
        save_sheet(args.out.with_name(f"{args.out.stem}_{name}.png"), panels, height=160, columns=6)
    for r in rows:
        del r["_panels"]
    summary = {
        k: {
            "median": statistics.median(r[k] for r in rows),
            "mean": float(np.mean([r[k] for r in rows])),
        }
        for k in ("lips", "eye_surrounds", "skin")
    }
    report = {
        "extractor": args.extractor,
        "datasets": [str(d) for d in args.datasets],
        "faces": len(rows),
        "summary": summary,
        "cases": rows,
    }
    args.out.write_text(json.dumps(report, indent=1))
    print(json.dumps({"faces": len(rows), **summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
