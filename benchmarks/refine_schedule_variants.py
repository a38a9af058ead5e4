"""eg2023 refinement schedules against the literal 500-iteration one (eg2023-plain), on the
completed textures of the decomposition benchmark's portraits (two public-domain, two MT).

The completed textures, coarse materials and literal-schedule results are computed once and
cached (``--cache``, a torch file; they hold research-only data, keep them out of the repository).
Each variant is a JSON object of ``[refine]`` overrides on the eg2023 preset; for each portrait it
reports the final loss relative to the literal schedule's, its terms, the parts of the prior
(albedo, normal, specular, SH), the share of the albedo-prior gap that lies in the 4-texel band
along the face mask's edge, and how many of its iterations the literal schedule needs to reach the
variant's final loss (with its own loss, relative to its final one, every 50 iterations).

Usage: python benchmarks/refine_schedule_variants.py [VARIANT_JSON ...] [--cache FILE] [--out FILE]
  e.g. '{}' (the preset as it is) '{"masked_pyramid": false, "scale_tv_normal": false,
  "stages": [[64, 150], [128, 100], [256, 50], [512, 55]]}' (the schedule before 2026-12-15)
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_decompose import images  # noqa: E402

from mkdata.config import load_pipeline  # noqa: E402
from mkdata.losses import masked_l1  # noqa: E402
from mkdata.render.filters import dilate, gaussian_blur2d  # noqa: E402
from mkdata.runtime import allocator_setting, keep_freed_memory  # noqa: E402
from mkdata.steps.refine import _targets, refine  # noqa: E402


def cached_inputs(cache: Path) -> list[dict]:
    if cache.exists():
        return torch.load(cache, weights_only=False)
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
    from mkdata.steps.decompose import decompose
    from mkdata.steps.unwrap import unwrap_portrait
    from mkdata.uv.layout import load_layout

    fast, plain = load_pipeline("eg2023"), load_pipeline("eg2023-plain")
    layout, detector = load_layout(), MediaPipeFaceMesh()
    items = []
    for path, seg in images():
        u = unwrap_portrait(path, config=fast, detector=detector, layout=layout, mask_path=seg)
        d = decompose(u, fast)
        literal = refine(d.completion.texture, u.raster.covered, d.coarse, plain.refine)
        items.append({"name": Path(path).stem, "target": d.completion.texture, "face": u.raster.covered,
                      "coarse": d.coarse, "plain": literal})
        history = literal.history
        print(f"{items[-1]['name']}: literal schedule loss {literal.loss:.4f} in {literal.seconds:.0f} s; "
              f"its last 100 iterations lowered it by {100 * (1 - history[-1] / history[-101]):.1f}%", flush=True)
    detector.close()
    cache.parent.mkdir(parents=True, exist_ok=True)
    torch.save(items, cache)
    return items


def prior_parts(result, item, settings) -> tuple[dict, torch.Tensor]:
    """The weighted prior terms at the output size, and the per-texel albedo-prior map."""
    t = _targets(item["target"], item["face"], item["coarse"], settings.size)
    maps = torch.cat([result.albedo, result.normal, result.specular], 0)[None]
    blurred = gaussian_blur2d(maps, settings.blur_sigma, kernel_size=settings.blur_kernel)
    albedo, normal, specular = blurred.split([3, 3, 1], 1)
    w = t.weight
    parts = {
        "albedo": settings.w_albedo * float(masked_l1(albedo, t.albedo, w)),
        "normal": settings.w_normal * float(masked_l1(normal, t.normal, w)),
        "specular": settings.w_specular * float(masked_l1(specular, t.specular, w)),
        "sh": settings.w_sh * float((result.sh[None] - t.sh).pow(2).mean()),
    }
    return parts, (albedo - t.albedo)[0].abs().mean(0) * w[0, 0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variants", nargs="*", default=["{}"])
    parser.add_argument("--cache", type=Path, default=Path("bench-results/refine_inputs.pt"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--default-allocator", action="store_true", help="leave glibc's malloc as it is (mkdata.runtime)")
    args = parser.parse_args()
    if not args.default_allocator:
        keep_freed_memory()
    items = cached_inputs(args.cache)
    preset = load_pipeline("eg2023").refine
    report = []
    for text in args.variants:
        overrides = json.loads(text)
        if "stages" in overrides:
            overrides["stages"] = tuple(tuple(s) for s in overrides["stages"])
        if "stage_lr" in overrides:
            overrides["stage_lr"] = tuple(overrides["stage_lr"])
        settings = replace(preset, **overrides)
        rows = []
        for item in items:
            result = refine(item["target"], item["face"], item["coarse"], settings)
            plain = item["plain"]
            parts, gap_map = prior_parts(result, item, settings)
            plain_parts, plain_map = prior_parts(plain, item, settings)
            face = item["face"]
            band = face & dilate(~face, 4)
            gap = gap_map - plain_map
            # how many iterations the literal schedule needs to reach this variant's final loss
            # (history[i] is its loss after i steps)
            matched = next((i for i, value in enumerate(plain.history) if value <= result.loss), None)
            rows.append({
                "image": item["name"], "loss_vs_plain": result.loss / plain.loss - 1, "seconds": result.seconds,
                "literal_iterations_to_match": matched,
                "literal_loss_vs_final_after": {str(i): plain.history[i] / plain.loss - 1
                                                for i in range(50, len(plain.history), 50)},
                "terms": result.terms, "plain_terms": plain.terms, "prior_parts": parts, "plain_prior_parts": plain_parts,
                "edge_band_share_of_albedo_prior_gap": float(gap[band].sum() / gap[face].sum()),
            })
            reached = (f"the literal schedule's loss after {matched} of its {len(plain.history)} iterations" if matched is not None
                       else "below every iterate of the literal schedule")
            print(f"{text}  {item['name']}: {100 * rows[-1]['loss_vs_plain']:+.1f}% in {result.seconds:.1f} s ({reached}), "
                  f"prior parts {json.dumps({k: round(v, 4) for k, v in parts.items()})} "
                  f"(literal {json.dumps({k: round(v, 4) for k, v in plain_parts.items()})}), "
                  f"edge band {rows[-1]['edge_band_share_of_albedo_prior_gap']:.2f}", flush=True)
        report.append({"overrides": text, "rows": rows})
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"command": " ".join(sys.argv), "allocator": allocator_setting(), "variants": report}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
