"""Seconds per image of each makeup extractor (step 3), at UV 256 and 512.

- ``prior``: the default with no data (``mkdata extract`` with no model);
- ``prior+subspace``: the default with a bare-skin subspace of K = 20 components (what
  ``mkdata build`` gives every face; here fitted on procedural bare albedos, the time does not
  depend on where the faces came from);
- ``coverage`` and ``coverage+subspace``: a checkpoint of ``mkdata train coverage`` (one training
  step on procedural faces: the time does not depend on the weights) without and with the
  bare-skin subspace of its bare faces (15 components, what 30 or more bare faces give);
- ``E``: the learned extractor at its training size 256 (a checkpoint of one training step: the
  time of a forward pass does not depend on the weights), on the albedo resampled to 256 and back.

Inputs are procedural bare albedos wearing random synthetic looks. Run from benchmarks/run.py
(``--only extract``) or alone: python benchmarks/bench_extract.py [--device cpu|cuda]
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _subspace(raster, components: int = 20):
    """A K-component bare-skin subspace made the way ``mkdata model fit --kind albedo`` makes
    one (TexturePCA over the UV skin), here from procedural bare albedos."""
    from mkdata.makeup.bare_subspace import BareSubspace
    from mkdata.model.makeup_model import MakeupModel
    from mkdata.model.pca import TexturePCA
    from mkdata.synthetic import skin_albedo

    faces = np.stack(
        [skin_albedo(raster, np.random.default_rng(100 + i)).numpy() for i in range(2 * components)]
    )
    pca = TexturePCA(components, raster.masks["skin"].numpy(), batch_size=len(faces)).fit(
        iter([faces])
    )
    model = MakeupModel("albedo", pca, faces.mean(0), {"uv_layout": raster.layout.name})
    return BareSubspace.from_model(model, "procedural-k20")


def _learned(raster, device: str):
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.makeup.training import AlbedoSet, LearnedExtractor, TrainSettings, train_extractor
    from mkdata.synthetic import skin_albedo

    bare = [skin_albedo(raster, np.random.default_rng(i)) for i in range(2)]
    made = [
        apply_makeup(b, sample_spec(np.random.default_rng(10 + i)), raster).albedo
        for i, b in enumerate(bare)
    ]
    with tempfile.TemporaryDirectory(prefix="mkdata-bench-extract-") as tmp:
        path = Path(tmp) / "e.pt"
        train_extractor(
            AlbedoSet(makeup=made, bare=bare),
            raster,
            TrainSettings(uv_size=raster.size, steps=1, checkpoint_every=1),
            path,
            device=device,
            resume=False,
        )
        return LearnedExtractor(path, device=device)  # the weights are loaded: the file may go


def _coverages(raster, device: str):
    """Coverage extractors of a one-step checkpoint, without and with its bare-skin subspace."""
    from mkdata.makeup.coverage import CoverageExtractor, CoverageSettings
    from mkdata.makeup.coverage_training import CoverageExample
    from mkdata.makeup.coverage_training import train_coverage as train
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.synthetic import skin_albedo

    ones = torch.ones(raster.size, raster.size)
    examples = []
    for i in range(30):
        bare = skin_albedo(raster, np.random.default_rng(200 + i))
        examples.append(CoverageExample(bare, ones, torch.zeros_like(bare), f"f{i}", False))
        if i < 2:
            made = apply_makeup(bare, sample_spec(np.random.default_rng(300 + i)), raster)
            cover = (1 - made.alpha).expand(3, -1, -1).clone()
            examples.append(CoverageExample(made.albedo, ones, cover, f"f{i}", True))
    state = train(examples, raster, CoverageSettings(steps=1), device=device)
    return (
        CoverageExtractor(dict(state, bare_subspace=None), device=device),
        CoverageExtractor(state, device=device),
    )


def run(*, repeats: int, device: str, timed) -> dict:
    from mkdata.makeup.prior_extractor import PriorExtractor
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.synthetic import skin_albedo
    from mkdata.uv.layout import load_layout, rasterize_layout

    layout = load_layout()
    learned = _learned(rasterize_layout(layout, 256), device)
    coverage, coverage_subspace = _coverages(rasterize_layout(layout, 256), device)
    rows = []
    for size in (256, 512):
        raster = rasterize_layout(layout, size)
        inputs = [
            apply_makeup(
                skin_albedo(raster, np.random.default_rng(i)),
                sample_spec(np.random.default_rng(50 + i)),
                raster,
            ).albedo
            for i in range(3)
        ]
        extractors = {
            "prior": PriorExtractor(),
            "prior+subspace": PriorExtractor(bare_subspace=_subspace(raster)),
            "coverage": coverage,
            "coverage+subspace": coverage_subspace,
            "E": learned,
        }
        for name, extractor in extractors.items():
            seconds = []
            for albedo in inputs:
                extractor.extract(
                    albedo, raster
                )  # warm-up (resampled subspace, first-call allocations)
                for _ in range(max(1, repeats)):
                    start = time.perf_counter()
                    extractor.extract(albedo, raster)
                    if device.startswith("cuda"):
                        torch.cuda.synchronize()
                    seconds.append(time.perf_counter() - start)
            rows.append(
                {
                    "extractor": name,
                    "uv_size": size,
                    "median_s": statistics.median(seconds),
                    "runs": len(seconds),
                }
            )
            print(rows[-1], flush=True)
    return {"extractors": rows}


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    run(repeats=args.repeats, device=args.device, timed=None)
