"""The paper's Table 1 protocol on ../shared/data/mt-sample: RMSE and SSIM (sRGB, [0, 1]) between
each portrait and its rendered reconstruction over the image's skin region, for the coarse step
without and with the specular light stage, and for the refined result. Two more rows bound what
any decomposition can reach through the UV round trip (image -> UV -> image): the observed
texture T_u and the completed texture T_f rendered back the same way.

``--labelled-only`` keeps the images that come with the dataset's own label map: the paper's
protocol, whose skin region is the dataset's face parsing. Without it, images with no label map
are evaluated over the mesh mask (mkdata's fallback, which the paper has no counterpart of).

Usage: python benchmarks/eval_table1.py --pipeline preview [--folder mt-sample|ladn-sample]
       [--labelled-only] [--uv-size N] [--limit N] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from mkdata.config import load_pipeline
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.runtime import keep_freed_memory, share_cpus
from mkdata.steps.decompose import decompose, table1_metrics
from mkdata.steps.unwrap import unwrap_portrait
from mkdata.uv.layout import load_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def label_map(root: Path, image: Path) -> Path:
    """Where the dataset keeps the label map of ``image`` (it may not exist)."""
    return (root / "segs" / image.relative_to(root / "images")).with_suffix(".png")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="preview")
    parser.add_argument("--limit", type=int, default=0)
    parser.add_argument("--folder", default="mt-sample")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--uv-size", type=int, default=None, help="override the preset's UV size")
    parser.add_argument(
        "--labelled-only", action="store_true", help="only images with the dataset's label map"
    )
    args = parser.parse_args()
    keep_freed_memory()  # as the mkdata command runs (mkdata.runtime)
    # a seat among the computing mkdata processes, as the commands take: beside another one,
    # each computes with its share of the cores instead of both with all of them (a run beside
    # `mkdata eval removal` it did five eg2023 images in 15 minutes without it)
    share_cpus()
    root = SHARED / args.folder
    if not root.is_dir():
        print(f"{root} not found", file=sys.stderr)
        return 1
    config, layout, detector = load_pipeline(args.pipeline), load_layout(), MediaPipeFaceMesh()
    if args.uv_size:
        config = config.with_overrides(uv_size=args.uv_size)
    images = sorted(p for p in (root / "images").rglob("*") if p.is_file())
    if args.labelled_only:
        images = [p for p in images if label_map(root, p).exists()]
    if args.limit:
        images = images[:: max(1, len(images) // args.limit)][: args.limit]
    rows = []
    for path in images:
        seg = label_map(root, path)
        start = time.perf_counter()
        unwrapped = unwrap_portrait(
            path,
            config=config,
            detector=detector,
            layout=layout,
            mask_path=seg if seg.exists() else None,
        )
        result = decompose(unwrapped, config)
        rows.append(
            {
                "image": str(path.relative_to(root)),
                "mask": "labels" if seg.exists() else "mesh",
                "seconds": time.perf_counter() - start,
                **table1_metrics(
                    result,
                    {
                        "observed_texture": unwrapped.texture.observed,
                        "completed_texture": result.completion.texture,
                    },
                ),
            }
        )
        print(json.dumps({k: rows[-1][k] for k in ("image", "refined")}), flush=True)
    summary = {}
    for row_name in (
        "coarse_no_specular",
        "coarse",
        "refined",
        "observed_texture",
        "completed_texture",
    ):
        summary[row_name] = {
            m: statistics.median(r[row_name][m] for r in rows) for m in ("rmse", "ssim")
        }
    out = {
        "protocol": "sRGB [0,1], image skin region (label map where present, else mesh mask), "
        "medians over images",
        "data": f"../shared/data/{args.folder}",
        "pipeline": config.name,
        "uv_size": config.uv_size,
        "n_images": len(rows),
        "command": " ".join(sys.argv),
        "median": summary,
        "median_seconds_per_image": statistics.median(r["seconds"] for r in rows),
        "paper_table1": {"rmse": [0.053, 0.063], "ssim": [0.951, 0.968]},
        "per_image": rows,
    }
    from run import write_json

    write_json(out, args.out, indent=1)
    print(json.dumps({k: v for k, v in out.items() if k != "per_image"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
