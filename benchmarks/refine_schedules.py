"""Refinement schedules side by side: for each portrait of a collection the unwrap, coarse fit and
completion run once (the ``--pipeline`` preset), then each schedule refines the same completed
texture. Per schedule and portrait: seconds (one thread), the final loss and its terms at the
output size, the loss over the literal schedule's (``--literal``, the paper's 500 iterations at
512), the Table 1 refined row (sRGB, the dataset's label map), and what the default extractor
(``prior``) finds on the refined albedo: mean 1 - A over the lips, the eye surrounds, the cheeks
and the UV skin, and the lip test's distance (its halves and the whole lips), with their change
from the first schedule's (the reference).

A schedule is ``NAME=SIZExITERATIONS,...``, e.g. ``eg2023=64x100,128x150,256x200,512x150``,
optionally followed by each stage's starting learning rate, ``;lr=0.01,0.01,0.01,0.003`` (the
preset's ``stage_lr``; without it every stage starts at the preset's ``lr``) and by ``;reinit``
(the preset's ``reinit_albedo``: at each carry-up the albedo's high band is re-derived from T_f).

Portraits without a label map (wild-sample) take part with ``--unlabelled``; their Table 1 row is
then over the mesh mask, as ``mkdata run`` scores a portrait.

Usage: python benchmarks/refine_schedules.py [--folder ladn-sample] [--limit 8] [--jobs 2]
       [--unlabelled] [--schedule NAME=SPEC ...] [--literal 512x500] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from eval_table1 import label_map  # benchmarks/ is on the path when run as a script

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
DEFAULT_SCHEDULES = (
    "eg2023=64x100,128x150,256x200,512x150",
    "short512=64x100,128x150,256x200,512x50",
    "fewer=64x100,128x100,256x100,512x60",
    "fastest=64x100,128x100,256x100,512x30",
)
REGIONS = ("lips", "eye_surrounds", "cheeks", "skin")


def parse_schedule(text: str) -> tuple[str, dict]:
    """``NAME=SIZExITS,...[;lr=LR,...][;reinit]`` -> (NAME, the preset's refine settings to
    replace)."""
    name, _, spec = text.partition("=")
    reinit = spec.endswith(";reinit")
    spec = spec.removesuffix(";reinit")
    spec, _, rates = spec.partition(";lr=")
    try:
        stages = tuple(tuple(int(v) for v in stage.split("x")) for stage in spec.split(","))
        stage_lr = tuple(float(v) for v in rates.split(",")) if rates else ()
    except ValueError:
        stages = ()
    if (
        not name
        or not stages
        or any(len(s) != 2 for s in stages)
        or (stage_lr and len(stage_lr) != len(stages))
    ):
        raise SystemExit(f"bad schedule {text!r}: NAME=SIZExITERATIONS,...[;lr=LR,...][;reinit]")
    return name, {"stages": stages, "stage_lr": stage_lr, "reinit_albedo": reinit}


_WORKER: dict = {}  # per worker process: the detector, layout and extractor, made once


def _worker_state() -> dict:
    if not _WORKER:
        import torch

        from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
        from mkdata.steps.extract import load_extractor
        from mkdata.uv.layout import load_layout

        torch.set_num_threads(1)
        _WORKER.update(
            detector=MediaPipeFaceMesh(), layout=load_layout(), extractor=load_extractor("prior")
        )
    return _WORKER


def one_portrait(job: tuple) -> dict:
    """Every schedule on one portrait (runs in a worker process, one thread)."""
    from mkdata.config import load_pipeline
    from mkdata.steps.decompose import decompose, table1_row
    from mkdata.steps.extract import extract_albedo
    from mkdata.steps.refine import refine
    from mkdata.steps.unwrap import unwrap_portrait

    root, image, pipeline, schedules = job
    state = _worker_state()
    config = load_pipeline(pipeline)
    unwrapped = unwrap_portrait(
        image,
        config=config,
        detector=state["detector"],
        layout=state["layout"],
        mask_path=label_map(root, image) if label_map(root, image).exists() else None,
    )
    # steps 1 and 2a once; a one-iteration refinement stands in for the one decompose would run
    once = dataclasses.replace(config.refine, stages=((config.uv_size, 1),))
    base = decompose(unwrapped, dataclasses.replace(config, refine=once))
    extractor, raster = state["extractor"], unwrapped.raster
    row: dict = {"image": str(image.relative_to(root)), "schedules": {}}
    reference = None
    for name, change in schedules:
        settings = dataclasses.replace(config.refine, **change)
        refined = refine(base.completion.texture, raster.covered, base.coarse, settings)
        made = extract_albedo(
            refined.albedo, raster, extractor, visibility=unwrapped.texture.visibility
        )
        coverage = 1 - made.alpha[0]
        prior, _ = extractor.bare_prior(refined.albedo, raster)
        seen = unwrapped.texture.visibility
        lip_test = {
            way: float(extractor.lip_distance(refined.albedo, prior, raster, seen, halves=halves))
            for way, halves in (("halves", True), ("whole", False))
        }
        if reference is None:
            reference = (refined.albedo, coverage)
        face = raster.covered
        row["schedules"][name] = {
            "seconds": refined.seconds,
            "loss": refined.loss,
            "terms": refined.terms,
            "table1": table1_row(refined.reconstruction, unwrapped),
            "coverage": {r: float(coverage[raster.masks[r]].mean()) for r in REGIONS},
            "lip_test_distance": lip_test,
            "albedo_change": float((refined.albedo - reference[0]).abs().mean(0)[face].mean()),
            "coverage_change": float((coverage - reference[1]).abs()[face].mean()),
        }
    return row


def summarise(rows: list[dict], names: list[str], literal: str | None) -> dict:
    first = names[0]
    out = {}
    for name in names:
        cases = [r["schedules"][name] for r in rows]
        refs = [r["schedules"][first] for r in rows]
        item = {
            "median_seconds": statistics.median(c["seconds"] for c in cases),
            "median_rmse": statistics.median(c["table1"]["rmse"] for c in cases),
            "median_ssim": statistics.median(c["table1"]["ssim"] for c in cases),
            "median_rmse_change": statistics.median(
                c["table1"]["rmse"] - r["table1"]["rmse"] for c, r in zip(cases, refs)
            ),
            "median_ssim_change": statistics.median(
                c["table1"]["ssim"] - r["table1"]["ssim"] for c, r in zip(cases, refs)
            ),
            "median_albedo_change": statistics.median(c["albedo_change"] for c in cases),
            "max_coverage_change": max(c["coverage_change"] for c in cases),
            "max_lip_coverage_change": max(
                abs(c["coverage"]["lips"] - r["coverage"]["lips"]) for c, r in zip(cases, refs)
            ),
            "max_lip_distance_change": {
                way: max(
                    abs(c["lip_test_distance"][way] - r["lip_test_distance"][way])
                    for c, r in zip(cases, refs)
                )
                for way in ("halves", "whole")
            },
        }
        if literal is not None:
            ratios = [r["schedules"][name]["loss"] / r["schedules"][literal]["loss"] for r in rows]
            item["loss_over_literal"] = {"min": min(ratios), "max": max(ratios)}
        out[name] = item
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", default="ladn-sample")
    parser.add_argument("--pipeline", default="eg2023")
    parser.add_argument("--limit", type=int, default=8)
    parser.add_argument(
        "--unlabelled",
        action="store_true",
        help="also portraits without a label map (the mesh mask, as mkdata run uses)",
    )
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--schedule", action="append", default=None)
    parser.add_argument("--literal", default="512x500", help="'' for none")
    parser.add_argument("--out", type=Path, default=Path("bench-results/refine_schedules.json"))
    args = parser.parse_args()
    root = SHARED / args.folder
    if not root.is_dir():
        print(f"{root} not found", file=sys.stderr)
        return 1
    schedules = [parse_schedule(s) for s in (args.schedule or DEFAULT_SCHEDULES)]
    literal = None
    if args.literal:
        literal = "literal"
        schedules.append(parse_schedule(f"literal={args.literal}"))
    images = sorted(
        p
        for p in (root / "images").rglob("*")
        if p.is_file()
        and p.suffix.lower() in (".jpg", ".jpeg", ".png")
        and (args.unlabelled or label_map(root, p).exists())
    )
    if args.limit:
        images = images[:: max(1, len(images) // args.limit)][: args.limit]
    jobs = [(root, p, args.pipeline, schedules) for p in images]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(one_portrait, jobs))
    names = [n for n, _ in schedules]
    result = {
        "benchmark": "refine_schedules",
        "command": " ".join(["python", *sys.argv]),
        "data": str(root),
        "pipeline": args.pipeline,
        "schedules": {
            n: {
                "stages": [list(s) for s in c["stages"]],
                "stage_lr": list(c["stage_lr"]),
                "reinit_albedo": c["reinit_albedo"],
            }
            for n, c in schedules
        },
        "reference": names[0],
        "n_images": len(rows),
        "summary": summarise(rows, names, literal),
        "per_image": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    for name, item in result["summary"].items():
        print(name, json.dumps(item))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
