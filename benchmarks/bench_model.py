"""PCA model fit: seconds and peak memory against the number of samples N and the UV size, on
synthetic makeup textures (procedural bare skin + random looks, so any N is available); and
seconds per training step of the extractor E at 128 and 256.

Run from benchmarks/run.py (``--only model`` / ``--only train``), or alone:
python benchmarks/bench_model.py [--device cpu|cuda]
"""

from __future__ import annotations

import resource
import statistics
import time
import tracemalloc

import numpy as np


def _textures(n: int, size: int, seed: int = 0) -> np.ndarray:
    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.synthetic import skin_albedo
    from mkdata.uv.layout import load_layout, rasterize_layout

    raster = rasterize_layout(load_layout(), size)
    rng = np.random.default_rng(seed)
    base = skin_albedo(raster, rng)
    looks = [
        apply_makeup(
            base, sample_spec(np.random.default_rng(seed + i)), raster
        ).makeup_blend.numpy()
        for i in range(32)
    ]
    # N textures: the 32 looks mixed at random (a realistic low-rank-plus-noise family)
    weights = rng.dirichlet(np.ones(32) * 0.3, size=n).astype(np.float32)
    return np.einsum("nl,lchw->nchw", weights, np.stack(looks)), raster.masks["skin"].numpy()


def run(*, repeats: int, device: str, timed) -> dict:
    from mkdata.model.pca import TexturePCA

    rows = []
    for size in (128, 256):
        for n in (100, 400):
            X, mask = _textures(n, size)
            batches = [X[i : i + 64] for i in range(0, n, 64)]
            seconds, peaks = [], []
            for _ in range(max(1, repeats // 2)):
                tracemalloc.start()
                start = time.perf_counter()
                TexturePCA(40, mask, batch_size=64).fit(iter(batches))
                seconds.append(time.perf_counter() - start)
                peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
                tracemalloc.stop()
            d = 3 * int(mask.sum())
            rows.append(
                {
                    "uv_size": size,
                    "n": n,
                    "components": 40,
                    "dims": d,
                    "median_s": statistics.median(seconds),
                    "peak_fit_mib": statistics.median(peaks),
                    "bound_mib": 56 * d * (64 + 40 + 1) / 2**20,
                    "data_mib": X.nbytes / 2**20,
                }
            )
            print(rows[-1], flush=True)
    return {
        "pca_fit": rows,
        "max_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def run_train(*, repeats: int, device: str, timed) -> dict:
    import tempfile
    from pathlib import Path

    from mkdata.makeup.synthetic import apply_makeup, sample_spec
    from mkdata.makeup.training import AlbedoSet, TrainSettings, train_extractor
    from mkdata.synthetic import skin_albedo
    from mkdata.uv.layout import load_layout, rasterize_layout

    out = {}
    for size in (128, 256):
        raster = rasterize_layout(load_layout(), size)
        bare = [skin_albedo(raster, np.random.default_rng(i)) for i in range(4)]
        made = [
            apply_makeup(b, sample_spec(np.random.default_rng(10 + i)), raster).albedo
            for i, b in enumerate(bare)
        ]
        steps = 6
        with tempfile.TemporaryDirectory() as tmp:
            times = []

            def progress(step, total, losses, _t=[time.perf_counter()]):
                now = time.perf_counter()
                times.append(now - _t[0])
                _t[0] = now

            train_extractor(
                AlbedoSet(makeup=made, bare=bare),
                raster,
                TrainSettings(uv_size=size, steps=steps, checkpoint_every=1000),
                Path(tmp) / "e.pt",
                device=device,
                resume=False,
                progress=progress,
            )
        out[str(size)] = {
            "seconds_per_step_median": statistics.median(times[1:]),
            "steps": steps,
            "batch_size": 2,
        }
        print(size, out[str(size)], flush=True)
    return {"extractor_training": out}


def fit_on_dataset(
    dataset, components: int = 40, kinds=("residual", "alpha", "albedo"), augment: bool = False
) -> dict:
    """The three models on a built dataset: seconds, peak traced memory of the fit (the model
    and its batches; the EXR reading included), the bound, and the held-out curves."""
    import sys
    from pathlib import Path

    from mkdata.dataset.model_fit import fit_dataset

    out = {
        "dataset": str(dataset),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "fits": [],
    }
    for kind in kinds:
        tracemalloc.start()
        start = time.perf_counter()
        model = fit_dataset(
            dataset,
            kind=kind,
            n_components=components,
            holdout=0.1,
            augment_flip=augment,
            where=None if kind == "albedo" else "label != 'non-makeup'",
        )
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        curve = model.meta["holdout_rmse_by_k"]
        out["fits"].append(
            {
                "kind": kind,
                "samples": len(model.meta["sample_ids"]),
                "holdout": len(model.meta["holdout_ids"]),
                "augment_flip": augment,
                "seconds": seconds,
                "peak_traced_mib": peak,
                "bound_mib": model.meta["peak_memory_bound_mib"],
                "explained_variance": float(model.pca.explained_variance_ratio_.sum()),
                "holdout_rmse": {
                    k: curve[k]
                    for k in sorted(curve, key=int)
                    if int(k) in (0, 1, 2, 5, 10, 20, 40)
                },
                "holdout_rmse_by_k": curve,
            }
        )
        print({k: v for k, v in out["fits"][-1].items() if k != "holdout_rmse_by_k"}, flush=True)
    return out


if __name__ == "__main__":
    import argparse
    from pathlib import Path

    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--dataset", type=Path, default=None, help="fit the three models on this dataset instead"
    )
    parser.add_argument("--components", type=int, default=40)
    parser.add_argument("--augment-flip", action="store_true")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.dataset:
        result = fit_on_dataset(args.dataset, args.components, augment=args.augment_flip)
    else:
        result = {
            **run(repeats=2, device=args.device, timed=None),
            **run_train(repeats=2, device=args.device, timed=None),
        }
    from run import write_json

    text = write_json(result, args.out, indent=1)
    print(text[:2000])
