"""Quality of the label-free image mask (mesh + colour outliers) against the shared label maps:
the share of occluder pixels (hair, glasses, hat) inside the mesh that it rejects, and the share of
face-surface pixels it wrongly rejects."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.io.images import load_image, load_label_map
from mkdata.masks import load_label_order, mask_from_mesh, resize_nearest
from mkdata.render.mesh_view import face_view
from mkdata.uv.layout import load_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def run(*, repeats: int, device: str, timed) -> dict:
    if not SHARED.is_dir():
        return {"skipped": f"{SHARED} not found"}
    detector, layout = MediaPipeFaceMesh(), load_layout()
    order = load_label_order("celebamask19")
    occluders = [order.classes.index(c) for c in order.occluders]
    rejected, wrongly, n = [], [], 0
    for folder in ("mt-sample", "ladn-sample"):
        root = SHARED / folder
        for path in sorted((root / "images").rglob("*")):
            seg = (root / "segs" / path.relative_to(root / "images")).with_suffix(".png")
            if not seg.exists():
                continue
            image = load_image(path)
            view = face_view(detector.detect(image.srgb8), layout)
            labels = resize_nearest(load_label_map(seg), image.height, image.width)
            mask = (
                mask_from_mesh(torch.from_numpy(image.linear).permute(2, 0, 1), view).numpy() > 0.5
            )
            covered = view.full_size(view.fragments.covered.float()).numpy() > 0.5
            occ = covered & np.isin(labels, occluders)
            face = covered & np.isin(labels, order.texture_ids())
            n += 1
            if occ.sum() > 20:
                rejected.append(float((~mask[occ]).mean()))
            wrongly.append(float((~mask[face]).mean()))
    detector.close()
    return {
        "data": "../shared/data mt-sample + ladn-sample images that have 19-class label maps",
        "n_images": n,
        "n_with_occluders": len(rejected),
        "occluder_pixels_rejected_median": float(np.median(rejected)),
        "occluder_pixels_rejected_mean": float(np.mean(rejected)),
        "face_pixels_wrongly_rejected_median": float(np.median(wrongly)),
        "face_pixels_wrongly_rejected_p90": float(np.percentile(wrongly, 90)),
    }
