"""Training examples for the learned coverage: looks painted on bare portraits, decomposed.

For every bare portrait of a folder, the bare photo and ``looks`` painted versions of it go through
the real ``mkdata run`` path; each run's refined albedo, with the painted opacity of each product
mapped into its UV space, is a :class:`~mkdata.makeup.coverage.CoverageExample`. Two painters
(both image space, the photo's own shading): ``wide`` (:mod:`mkdata.evaluation.training_looks`,
the default: drawn shapes, colours and opacities far wider than the evaluation's, with eyeliner)
and ``eval`` (the looks ``mkdata eval removal`` paints, :mod:`mkdata.evaluation.removal`). The
work folder has the layout of ``mkdata eval removal``'s cases (``NAME-bare/``, ``NAME-lookK/`` for
``eval``, ``NAME-wideK/`` for ``wide``), and a run already there for the same image file and preset
is reused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mkdata.errors import MkdataError
from mkdata.evaluation.removal import (
    PRODUCTS,
    _run,
    bare_case,
    bare_portraits,
    paint_case,
    preset_detector,
)
from mkdata.evaluation.training_looks import paint_training_case
from mkdata.makeup.coverage import PRODUCTS as COVERAGE_PRODUCTS
from mkdata.makeup.coverage import CoverageExample

PAINTERS = ("wide", "eval")


def uv_map(portrait, image_map: np.ndarray) -> torch.Tensor:
    """An (H, W) map of the photo sampled at every texel of ``portrait``'s UV raster -> (N, N)
    (bilinear; 0 off the face and outside the photo)."""
    from mkdata.render.unwrap import sample_image

    raster = portrait.raster
    tris = torch.as_tensor(raster.layout.triangles)
    xy = raster.fragments.interpolate(portrait.view.vertices, tris)[..., :2]
    values = sample_image(
        torch.from_numpy(np.ascontiguousarray(image_map))[None].float(), xy.float()
    )
    return values[0] * raster.covered


def painted_examples(
    folder: Path,
    work: Path,
    *,
    config,
    looks: int = 3,
    seed: int = 1,
    painter: str = "wide",
    limit: int | None = None,
    device: str = "cpu",
    progress=None,
) -> tuple[list[CoverageExample], dict]:
    """Paint, decompose and map ``looks`` looks on every bare portrait of ``folder`` (see the
    module docstring); returns the examples (the bare face first, then its looks) and a record of
    what they were made from. ``progress(done, total, name)`` after each run."""
    assert tuple(COVERAGE_PRODUCTS) == tuple(PRODUCTS)
    if painter not in PAINTERS:
        raise MkdataError(f"unknown painter {painter!r} (one of {', '.join(PAINTERS)})")
    paths = bare_portraits(folder)[:limit]
    if not paths:
        raise MkdataError("no portraits here", folder)
    work.mkdir(parents=True, exist_ok=True)
    examples, skipped = [], []
    total, done = len(paths) * (looks + 1), 0
    with preset_detector(config) as detector:
        for path in paths:
            try:
                bare, regions, shading, bare_png = bare_case(path, work, detector)
            except (MkdataError, ValueError) as exc:
                skipped.append({"source_path": str(path), "reason": str(exc)})
                done += looks + 1
                continue
            cases = [(f"{path.stem}-bare", bare_png, None)]
            for k in range(looks):
                if painter == "wide":
                    name, opacities = paint_training_case(
                        work, path, bare, regions, shading, seed=seed, look_index=k
                    )
                else:
                    name, _, _, opacities = paint_case(
                        work, path, bare, regions, shading, seed=seed, look_index=k
                    )
                cases.append((name, work / f"{name}.png", opacities))
            for name, png, opacities in cases:
                try:
                    # the decomposition only: a run already there is not extracted again
                    portrait = _run(png, work / name, config, None, device, detector)
                except MkdataError as exc:
                    skipped.append({"source_path": str(path), "case": name, "reason": str(exc)})
                    done += 1
                    continue
                albedo = portrait.layer("albedo")
                if opacities is None:
                    coverage = torch.zeros_like(albedo)
                else:
                    coverage = torch.stack([uv_map(portrait, opacities[p]) for p in PRODUCTS])
                examples.append(
                    CoverageExample(
                        albedo=albedo,
                        visibility=portrait.layer("visibility")[0],
                        coverage=coverage,
                        face=path.stem,
                        painted=opacities is not None,
                    )
                )
                done += 1
                if progress is not None:
                    progress(done, total, name)
    about = {
        "folder": str(folder),
        "pipeline": config.name,
        "looks_per_face": looks,
        "painter": painter,
        "look_seed": seed,
        "skipped": len(skipped),
    }
    return examples, about
