"""Train the extractor E on the shared data and compare it with the default prior extractor.

1. Decompose (preview preset) every image of ../shared/data mt-sample and ladn-sample into
   DIR/albedos/<folder>/<makeup|non-makeup>/<name>/ (skipped when already there).
2. Split the bare (non-makeup) albedos in two halves: every other one is held out (``--fold 0``
   holds out the even-numbered ones, ``--fold 1`` the odd-numbered ones, so two runs together
   evaluate every bare face once on models that never saw it; ``--pool`` merges their JSONs).
3. Train E (``mkdata train extractor``) at 128x128 on the makeup albedos and on the training half
   of the bare ones, with synthetic makeup (resumed when the checkpoint is there).
4. Fit a bare-skin subspace (the ``albedo`` PCA of ``mkdata model fit``, K components) on the
   training half: the prior extractor's ``prior:MODEL.npz`` mode.
5. Evaluate the three extractors at 256x256 on the held-out half: synthetic makeup over each held-
   out bare albedo (mkdata.makeup.synthetic.sample_spec, three fixed sequences of looks), makeup-blend
   RMSE, alpha MAE and bare RMSE over the skin (targets 0.03 / 0.05 / 0.03), medians, also split
   into looks with and without foundation; false makeup (mean 1 - A over the skin of each held-out
   bare albedo, target <= 0.02 on every face). Seconds per image; training seconds per step.

Usage: python benchmarks/train_eval_extractor.py [--steps 1600] [--dir bench-results/extractor]
       [--checkpoint FILE] [--components 20] [--fold 0|1] [--augment-bare] [--out FILE]
       python benchmarks/train_eval_extractor.py --pool FOLD0.json FOLD1.json [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from mkdata.config import load_pipeline
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.synthetic import apply_makeup, sample_spec
from mkdata.makeup.training import AlbedoSet, LearnedExtractor, TrainSettings, load_albedo_folders, train_extractor
from mkdata.metrics import rmse
from mkdata.model.makeup_model import MakeupModel
from mkdata.model.pca import TexturePCA
from mkdata.steps.decompose import decompose, write_decomposition
from mkdata.steps.unwrap import unwrap_portrait
from mkdata.uv.layout import load_layout, rasterize_layout

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def decompose_all(root: Path) -> None:
    config, layout, detector = load_pipeline("preview"), load_layout(), MediaPipeFaceMesh()
    for folder in ("mt-sample", "ladn-sample"):
        for path in sorted((SHARED / folder / "images").rglob("*")):
            if not path.is_file():
                continue
            label = path.parent.name
            out = root / folder / label / path.stem
            if (out / "materials.exr").is_file():
                continue
            seg = (SHARED / folder / "segs" / label / path.name).with_suffix(".png")
            unwrapped = unwrap_portrait(path, config=config, detector=detector, layout=layout, mask_path=seg if seg.exists() else None)
            write_decomposition(decompose(unwrapped, config), out, config=config)
            print(f"decomposed {path}", flush=True)


def evaluate(extractor, bases, raster, seeds=(7, 8, 9)) -> dict:
    """Each bare base wears one look per seed (the same looks for every extractor); the per-look
    rows and per-face false-makeup values are kept for pooling folds."""
    skin = raster.masks["skin"]
    rows, false, seconds = [], [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        for base in bases:
            made = apply_makeup(base, sample_spec(rng), raster)
            start = time.perf_counter()
            out = extractor.extract(made.albedo, raster)
            seconds.append(time.perf_counter() - start)
            rows.append({"foundation": made.spec.foundation is not None,
                         "blend_rmse": rmse(out.makeup_blend, made.makeup_blend, skin),
                         "alpha_mae": float((out.alpha - made.alpha)[0][skin].abs().mean()),
                         "bare_rmse": rmse(out.bare, made.bare, skin)})
    for base in bases:
        false.append(float((1 - extractor.extract(base, raster).alpha[0])[skin].mean()))
    return summarise(rows, false, seconds)


def summarise(rows: list, false: list, seconds: list) -> dict:
    med = statistics.median
    keys = ("blend_rmse", "alpha_mae", "bare_rmse")
    result = {"looks": len(rows), **{k: med(r[k] for r in rows) for k in keys},
              "p90": {k: float(np.percentile([r[k] for r in rows], 90)) for k in keys}}
    for name, subset in (("with_foundation", [r for r in rows if r["foundation"]]), ("without_foundation", [r for r in rows if not r["foundation"]])):
        result[name] = {"looks": len(subset), **({k: med(r[k] for r in subset) for k in keys} if subset else {})}
    result.update({"false_makeup_median": med(false), "false_makeup_max": max(false),
                   "false_makeup_over_0.02": sum(f > 0.02 for f in false), "seconds_per_image": med(seconds),
                   "rows": rows, "false_makeup": false, "seconds": seconds})
    return result


def pool(paths: list) -> dict:
    """One summary per extractor over the looks and faces of several folds' JSONs."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    pooled = {"command": " ".join(sys.argv), "pooled": [r["command"] for r in runs],
              "data": [r["data"] for r in runs], "targets": runs[0]["targets"]}
    for name, first in runs[0].items():
        if isinstance(first, dict) and "rows" in first:
            parts = [r[name] for r in runs]
            pooled[name] = summarise(sum((p["rows"] for p in parts), []), sum((p["false_makeup"] for p in parts), []),
                                     sum((p["seconds"] for p in parts), []))
    return pooled


def brief(result: dict) -> dict:
    """The result without its per-look rows (for the terminal)."""
    drop = ("rows", "false_makeup", "seconds")
    return {k: ({m: x for m, x in v.items() if m not in drop} if isinstance(v, dict) else v) for k, v in result.items()}


def halves(bare: list, fold: int) -> tuple[list, list]:
    """(held out, training): fold 0 holds out the even-numbered albedos, fold 1 the odd ones."""
    even, odd = bare[::2], bare[1::2]
    return (even, odd) if fold == 0 else (odd, even)


def fit_bare_subspace(albedos, raster, n_components: int) -> BareSubspace:
    """The ``albedo`` model of mkdata model fit, fitted in memory on bare albedos (3, N, N)."""
    pca = TexturePCA(n_components=n_components, mask=raster.covered.numpy()).fit(torch.stack(albedos).numpy())
    model = MakeupModel("albedo", pca, pca.mean_.astype(np.float32), {"uv_layout": raster.layout.name})
    return BareSubspace.from_model(model, f"bare-pca-{n_components}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1600)
    parser.add_argument("--components", type=int, default=20, help="K of the bare-skin subspace")
    parser.add_argument("--out", type=Path, default=None, help="default: DIR/comparison.json")
    parser.add_argument("--dir", type=Path, default=Path("bench-results/extractor"))
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: DIR/extractor[_foldN].ckpt (resumed when there)")
    parser.add_argument("--fold", type=int, choices=(0, 1), default=0, help="which half of the bare albedos is held out")
    parser.add_argument("--pool", type=Path, nargs="+", default=None, help="merge these fold JSONs and exit")
    parser.add_argument("--augment-bare", action="store_true", help="train E with mirrored and re-toned bare faces")
    args = parser.parse_args()
    if args.pool:
        result = pool(args.pool)
        out = args.out or args.dir / "comparison_pooled.json"
        out.write_text(json.dumps(result, indent=1))
        print(json.dumps(brief(result), indent=1))
        return 0
    suffix = f"_fold{args.fold}" if args.fold else ""
    checkpoint = args.checkpoint or args.dir / f"extractor{suffix}.ckpt"
    if not SHARED.is_dir():
        print(f"{SHARED} not found", file=sys.stderr)
        return 1
    decompose_all(args.dir / "albedos")
    train_raster, raster = rasterize_layout(load_layout(), 128), rasterize_layout(load_layout(), 256)
    data = load_albedo_folders([args.dir / "albedos"], train_raster)
    held_out, train_bare = halves(data.bare, args.fold)
    settings = TrainSettings(uv_size=128, steps=args.steps, checkpoint_every=100, augment_bare=args.augment_bare)
    done_before = int(torch.load(checkpoint, weights_only=False)["step"]) if checkpoint.is_file() else 0
    start = time.perf_counter()
    train_extractor(AlbedoSet(makeup=data.makeup, bare=train_bare), train_raster, settings, checkpoint, resume=True)
    train_seconds = time.perf_counter() - start
    trained_now = max(args.steps - done_before, 0)
    full = load_albedo_folders([args.dir / "albedos"], raster)
    held_out, train_bare = halves(full.bare, args.fold)
    subspace = fit_bare_subspace(train_bare, raster, args.components)
    result = {
        "command": " ".join(sys.argv),
        "data": f"{len(data.makeup)} makeup and {len(data.bare)} non-makeup albedos (preview decomposition of mt-sample + ladn-sample); "
                f"{len(held_out)} bare held out, {len(train_bare)} for training and the bare-skin subspace",
        "eval_uv_size": raster.size, "train_uv_size": settings.uv_size, "train_steps": args.steps,
        "train_seconds_per_step": train_seconds / trained_now if trained_now else None,
        "prior": evaluate(PriorExtractor(), held_out, raster),
        f"prior_with_bare_subspace_k{args.components}": evaluate(PriorExtractor(bare_subspace=subspace), held_out, raster),
        "learned": evaluate(LearnedExtractor(checkpoint), held_out, raster),
        "targets": {"blend_rmse": 0.03, "alpha_mae": 0.05, "bare_rmse": 0.03, "false_makeup": 0.02},
    }
    out = args.out or args.dir / f"comparison{suffix}.json"
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(brief(result), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
