"""Seconds per image of each step (unwrap, coarse, completion, refinement) for the preview and
eg2023 presets, and the eg2023 coarse-to-fine refinement against the literal 500-iteration
schedule (eg2023-plain): time and final loss on the same completed textures."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from mkdata.config import load_pipeline
from mkdata.demo import demo_portraits
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.steps.decompose import decompose
from mkdata.steps.refine import refine
from mkdata.steps.unwrap import unwrap_portrait
from mkdata.uv.layout import load_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def images() -> list[tuple[Path, Path | None]]:
    out = [(p, None) for p in demo_portraits().values()]
    if SHARED.is_dir():
        root = SHARED / "mt-sample"
        for p in sorted((root / "images" / "makeup").glob("*.png"))[:2]:
            seg = root / "segs" / "makeup" / p.name
            out.append((p, seg if seg.exists() else None))
    return out


def run(*, repeats: int, device: str, timed, plain: bool = True) -> dict:
    layout, detector = load_layout(), MediaPipeFaceMesh()
    result: dict = {"images": [str(p) for p, _ in images()], "presets": {}}
    for name, size in (("preview", 256), ("preview", 512), ("eg2023", 256), ("eg2023", 512)):
        config = load_pipeline(name).with_overrides(uv_size=size)
        per_step: dict[str, list[float]] = {
            "unwrap": [],
            "coarse": [],
            "completion": [],
            "refine": [],
        }
        for path, seg in images():
            start = time.perf_counter()
            unwrapped = unwrap_portrait(
                path, config=config, detector=detector, layout=layout, mask_path=seg, device=device
            )
            per_step["unwrap"].append(time.perf_counter() - start)
            d = decompose(unwrapped, config)
            for key in ("coarse", "completion", "refine"):
                per_step[key].append(d.seconds[key])
        result["presets"][f"{name}@{size}"] = {
            "uv_size": config.uv_size,
            "refine_stages": config.refine.stages,
            "median_s": {k: statistics.median(v) for k, v in per_step.items()},
            "median_total_s": statistics.median(
                [sum(v[i] for v in per_step.values()) for i in range(len(per_step["unwrap"]))]
            ),
        }
    if plain:
        fast, literal = load_pipeline("eg2023"), load_pipeline("eg2023-plain")
        comparisons = []
        for path, seg in images()[-2:]:
            unwrapped = unwrap_portrait(
                path, config=fast, detector=detector, layout=layout, mask_path=seg, device=device
            )
            d = decompose(unwrapped, fast)
            reference = refine(
                d.completion.texture, unwrapped.raster.covered, d.coarse, literal.refine
            )
            comparisons.append(
                {
                    "image": str(path),
                    "eg2023_s": d.refined.seconds,
                    "eg2023_loss": d.refined.loss,
                    "plain_s": reference.seconds,
                    "plain_loss": reference.loss,
                    "loss_ratio": d.refined.loss / reference.loss,
                }
            )
        result["eg2023_vs_plain"] = comparisons
        result["eg2023_vs_plain_median_loss_ratio"] = statistics.median(
            c["loss_ratio"] for c in comparisons
        )
    detector.close()
    return result
