"""FLAME fitting on generated FLAME-format files (mkdata.geometry.flame.testing): landmark-fit
accuracy on a synthetic face, and the photometric refinement against noisy landmarks on a
synthetic render (the scenarios of tests/geometry/test_flame.py), with seconds.

Usage: python benchmarks/bench_flame.py [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from mkdata.geometry.face import FaceGeometry, HeadPose
    from mkdata.geometry.flame.fit import FlameFitSettings, fit_landmarks, project
    from mkdata.geometry.flame.layout import corner_vertices, flame_layout
    from mkdata.geometry.flame.model import FlameLayer, landmarks_3d, load_flame
    from mkdata.geometry.flame.photometric import PhotometricSettings, refine_photometric
    from mkdata.geometry.flame.testing import write_fake_flame
    from mkdata.geometry.mesh import vertex_normals
    from mkdata.render.mesh_view import face_view
    from mkdata.render.render_back import render_back
    from mkdata.shading.sh import sh_shading
    from mkdata.synthetic import directional_sh, skin_albedo
    from mkdata.uv.layout import rasterize_layout

    model = load_flame(write_fake_flame(Path(tempfile.mkdtemp()) / "flame"))
    layout, layer = flame_layout(model), FlameLayer(model)
    out = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "vertices": model.n_vertices}

    # 1. landmark fit, exact landmarks (as in test_landmark_fit_recovers_a_synthetic_face)
    g = torch.Generator().manual_seed(3)
    shape, expression = torch.randn(1, 300, generator=g), 0.5 * torch.randn(1, 100, generator=g)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.1, 0.35, -0.05])
    vertices, _ = layer(shape, expression, pose)
    scale, shift = torch.tensor(2400.0), torch.tensor([260.0, 300.0])
    truth = project(vertices[0], scale, shift).numpy()
    start = time.perf_counter()
    fit = fit_landmarks(model, project(landmarks_3d(model, vertices)[0], scale, shift)[:, :2].numpy(),
                        FlameFitSettings(iterations=250), layer=layer)
    out["landmark_fit"] = {"seconds": time.perf_counter() - start, "face_width_px": float(np.ptp(truth[:, 0])),
                           "landmark_error_px": fit.landmark_error,
                           "vertex_error_px": float(np.abs(fit.vertices[:, :2] - truth[:, :2]).mean())}

    # 2. photometric refinement (as in test_photometric_refinement_improves_a_noisy_landmark_fit)
    g = torch.Generator().manual_seed(5)
    shape, expression = torch.randn(1, 300, generator=g), 0.5 * torch.randn(1, 100, generator=g)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.05, 0.25, 0.0])
    vertices, _ = layer(shape, expression, pose)
    scale, shift = torch.tensor(2400.0), torch.tensor([256.0, 280.0])
    truth_t = project(vertices[0], scale, shift)
    split = truth_t[torch.as_tensor(corner_vertices(model))].numpy().astype(np.float32)
    tris = torch.as_tensor(layout.triangles)
    normals = vertex_normals(torch.from_numpy(split).double(), tris).float().numpy()
    geometry = FaceGeometry(vertices=split, normals=normals, topology="flame2020", pose=HeadPose(np.eye(3), np.zeros(3), 1.0),
                            score=1.0, box=(0, 0, 1, 1), faces_found=1, image_size=(512, 512), backend="flame")
    view = face_view(geometry, layout)
    raster = rasterize_layout(view.layout, 256)
    texel_normals = F.normalize(raster.fragments.interpolate(torch.as_tensor(normals), tris), dim=-1).permute(2, 0, 1)
    light = directional_sh(torch.tensor([0.3, -0.4, -0.85]), 0.8, 0.35, torch.ones(3))
    texture = (skin_albedo(raster, np.random.default_rng(0)) * sh_shading(texel_normals[None], light[None])[0]).clamp(0, 1) * raster.covered
    photo = render_back(texture, view, torch.full((3, 512, 512), 0.2)).image
    landmarks = project(landmarks_3d(model, vertices)[0], scale, shift)[:, :2].numpy()
    noisy = landmarks + np.random.default_rng(1).normal(0, 4, landmarks.shape)
    first = fit_landmarks(model, noisy, FlameFitSettings(iterations=200), layer=layer)
    start = time.perf_counter()
    refined = refine_photometric(model, layout, first, photo, noisy, settings=PhotometricSettings(uv_size=256, iterations=80), layer=layer)
    error = lambda f: float(np.abs(f.vertices[:, :2] - truth_t.numpy()[:, :2]).mean())  # noqa: E731
    out["photometric"] = {"landmark_noise_px": 4.0, "vertex_error_landmarks_px": error(first),
                          "vertex_error_photometric_px": error(refined), "seconds": time.perf_counter() - start,
                          "uv_size": 256, "iterations": 80}
    text = json.dumps(out, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
