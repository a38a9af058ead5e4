"""FLAME fitting on generated FLAME-format files (tests/flame_files.py): landmark-fit
accuracy on a synthetic face, and the photometric refinement against noisy landmarks on a
synthetic render (the scenarios of tests/geometry/test_flame.py), with seconds.

Usage: python benchmarks/bench_flame.py [--out FILE.json]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from mkdata.geometry.flame.fit import FlameFitSettings, fit_landmarks, project
    from mkdata.geometry.flame.layout import flame_layout
    from mkdata.geometry.flame.model import FlameLayer, landmarks_3d, load_flame
    from mkdata.geometry.flame.photometric import PhotometricSettings, refine_photometric

    sys.path.insert(
        0, str(Path(__file__).resolve().parents[1])
    )  # the generator lives with the tests
    from tests.flame_files import photometric_scene, write_fake_flame

    model = load_flame(write_fake_flame(Path(tempfile.mkdtemp()) / "flame"))
    layout, layer = flame_layout(model), FlameLayer(model)
    out = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "vertices": model.n_vertices,
    }

    # 1. landmark fit, exact landmarks (as in test_landmark_fit_recovers_a_synthetic_face)
    g = torch.Generator().manual_seed(3)
    shape, expression = torch.randn(1, 300, generator=g), 0.5 * torch.randn(1, 100, generator=g)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.1, 0.35, -0.05])
    vertices, _ = layer(shape, expression, pose)
    scale, shift = torch.tensor(2400.0), torch.tensor([260.0, 300.0])
    truth = project(vertices[0], scale, shift).numpy()
    start = time.perf_counter()
    fit = fit_landmarks(
        model,
        project(landmarks_3d(model, vertices)[0], scale, shift)[:, :2].numpy(),
        FlameFitSettings(iterations=250),
        layer=layer,
    )
    out["landmark_fit"] = {
        "seconds": time.perf_counter() - start,
        "face_width_px": float(np.ptp(truth[:, 0])),
        "landmark_error_px": fit.landmark_error,
        "vertex_error_px": float(np.abs(fit.vertices[:, :2] - truth[:, :2]).mean()),
    }

    # 2. photometric refinement (the scene of
    # test_photometric_refinement_improves_a_noisy_landmark_fit)
    scene = photometric_scene(model, layer)
    noisy = scene["landmarks"] + np.random.default_rng(1).normal(0, 4, scene["landmarks"].shape)
    first = fit_landmarks(model, noisy, FlameFitSettings(iterations=200), layer=layer)
    start = time.perf_counter()
    refined = refine_photometric(
        model,
        layout,
        first,
        scene["photo"],
        noisy,
        settings=PhotometricSettings(uv_size=256, iterations=80),
        layer=layer,
    )
    error = lambda f: float(np.abs(f.vertices[:, :2] - scene["truth"][:, :2]).mean())  # noqa: E731
    out["photometric"] = {
        "landmark_noise_px": 4.0,
        "vertex_error_landmarks_px": error(first),
        "vertex_error_photometric_px": error(refined),
        "seconds": time.perf_counter() - start,
        "uv_size": 256,
        "iterations": 80,
    }
    from run import write_json

    text = write_json(out, args.out, indent=1)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
