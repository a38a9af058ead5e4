"""Detect + unwrap seconds per image at each UV size, on the public-domain portraits and, when
present, the shared MT sample (../shared/data)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch

from mkdata.demo import demo_portraits
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.io.images import load_image
from mkdata.render.mesh_view import face_view
from mkdata.render.rasterize import rasterize
from mkdata.render.unwrap import unwrap
from mkdata.uv.layout import load_layout, rasterize_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def run(*, repeats: int, device: str, timed) -> dict:
    layout = load_layout()
    detector = MediaPipeFaceMesh()
    images = list(demo_portraits().values())
    mt = sorted((SHARED / "mt-sample" / "images").rglob("*.png"))[:20] if SHARED.is_dir() else []
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    out: dict = {
        "images": [str(p) for p in images] + [f"{len(mt)} of ../shared/data/mt-sample"],
        "stages": {},
    }
    loaded = [load_image(p) for p in images + mt]
    out["stages"]["detect"] = timed(
        lambda: [detector.detect(im.srgb8) for im in loaded[:2]], repeats, sync=None
    )
    out["stages"]["detect"]["per_image_median_s"] = out["stages"]["detect"]["median_s"] / 2
    geometries = [detector.detect(im.srgb8) for im in loaded]
    for size in (256, 512, 1024):
        for subdivision in (0, 1):
            raster = rasterize_layout(layout.subdivided(subdivision), size, device=device)
            per_image = []
            for image, geometry in zip(loaded, geometries):
                photo = torch.from_numpy(image.linear).permute(2, 0, 1).to(device)

                def step():
                    view = face_view(geometry, layout, subdivision=subdivision, device=device)
                    unwrap(photo, view, raster)

                per_image.append(timed(step, repeats, sync=sync)["median_s"])
            out["stages"][f"unwrap_{size}_sub{subdivision}"] = {
                "median_s": statistics.median(per_image),
                "n_images": len(per_image),
            }
    # detect + unwrap at 512, per image, the figure the README quotes
    raster = rasterize_layout(layout, 512, device=device)
    total = []
    for image in loaded:
        photo = torch.from_numpy(image.linear).permute(2, 0, 1).to(device)

        def both():
            geometry = detector.detect(image.srgb8)
            unwrap(photo, face_view(geometry, layout, device=device), raster)

        total.append(timed(both, repeats, sync=sync)["median_s"])
    out["detect_plus_unwrap_512_median_s"] = statistics.median(total)
    start = time.perf_counter()
    rasterize_layout(layout, 512, device=device)
    out["layout_raster_512_s"] = time.perf_counter() - start
    tex = torch.as_tensor(layout.texel_positions(1024), device=device)
    tris = torch.as_tensor(layout.triangles, device=device)
    out["rasterize_1024_s"] = timed(lambda: rasterize(tex, tris, 1024, 1024), repeats, sync=sync)[
        "median_s"
    ]
    detector.close()
    return out
