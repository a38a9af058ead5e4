"""Measure the lip test's statistics with a dataset's bare-skin subspace
(mkdata.makeup.prior_extractor.SUBSPACE_LIP_TEST_STATS, the "subspace" part below) from the
non-makeup samples of built datasets, and the prior's statistics on the makeup samples for
comparison. The prior's own statistics without a subspace are made by ``mkdata train prior``
(mkdata.makeup.natural_colours); the "ratio" part here is the same measurement.

Lips: per face, the median over the lip texels of log(albedo / skin field), with the field of the
extractor's bare-skin prior; mean and spread across faces. Eye surrounds: the same log-ratio with
its luminance removed (chromaticity), per-texel spread sqrt(between-face^2 + within-face^2).
The lip test: per face, the mean over the lip texels of log(albedo / B_p), with B_p the whole
bare-skin prior (natural lip colour included); mean and covariance across faces, once for the
prior without a subspace ("ratio") and once with the subspace each row of the dataset records
("subspace": for ``mkdata build``'s default, fitted without the face's fold, so held out).

Usage: python benchmarks/measure_natural_colours.py DATASET [DATASET ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="+")
    args = parser.parse_args()
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.makeup import prior_extractor as pe
    from mkdata.render.filters import gaussian_blur2d
    from mkdata.uv.layout import load_layout, rasterize_layout

    from mkdata.dataset.bare_subspaces import recorded_spec
    from mkdata.steps.extract import load_extractor

    extractor = pe.PriorExtractor()
    as_built = {}
    rasters = {}
    stats = {"non-makeup": {"lips": [], "eyes": [], "eyes_within": []}, "makeup": {"lips": [], "eyes": [], "eyes_within": []}}
    lip_test = {"ratio": [], "subspace": []}
    for dataset in args.datasets:
        for _, row in read_catalog(dataset, "status == 'ok' and label != 'unknown'").iterrows():
            size = int(row["uv_size"])
            raster = rasters.setdefault(size, rasterize_layout(load_layout(row["uv_layout"]), size))
            masks = raster.masks
            albedo = torch.from_numpy(load_textures(dataset, row, ["albedo"])["albedo"].transpose(2, 0, 1).copy())
            field, _ = extractor.bare_prior(albedo, raster)
            if row["label"] == "non-makeup":
                lip_test["ratio"].append(pe.lip_log_ratio(albedo, field, raster).numpy())
                spec = recorded_spec(dataset, row["extractor"])
                if spec != "prior":
                    own = as_built.setdefault(spec, load_extractor(spec))
                    lip_test["subspace"].append(pe.lip_log_ratio(albedo, own.bare_prior(albedo, raster)[0], raster).numpy())
            field[:, masks["lips"]] /= torch.tensor(extractor.natural.lip_ratio)[:, None]  # the skin tone under the lips
            smooth = gaussian_blur2d(albedo[None], max(size / 256, 0.5))[0]
            lips = torch.log(albedo[:, masks["lips"]].clamp(min=1e-3)) - torch.log(field[:, masks["lips"]].clamp(min=1e-3))
            eye = torch.log(smooth[:, masks["eye_surrounds"]].clamp(min=1e-3)) - torch.log(field[:, masks["eye_surrounds"]].clamp(min=1e-3))
            chroma = eye - eye.mean(0, keepdim=True)
            median = chroma.median(1).values
            group = stats[row["label"]]
            group["lips"].append(lips.median(1).values.numpy())
            group["eyes"].append(median.numpy())
            group["eyes_within"].append(((chroma - median[:, None]).abs().median(1).values * 1.4826).numpy())
    out = {}
    for label, group in stats.items():
        if not group["lips"]:
            continue
        lips, eyes, within = (np.array(group[k]) for k in ("lips", "eyes", "eyes_within"))
        out[label] = {"faces": len(lips), "lip_log_mean": lips.mean(0).round(3).tolist(), "lip_log_sd": lips.std(0).round(3).tolist(),
                      "eye_chroma_mean": eyes.mean(0).round(3).tolist(),
                      "eye_chroma_sd": np.sqrt(eyes.std(0) ** 2 + within.mean(0) ** 2).round(3).tolist()}
    out["lip_test"] = {name: {"faces": len(v), "mean": np.mean(v, 0).round(4).tolist(), "cov": np.cov(np.array(v).T).round(5).tolist()}
                       for name, v in lip_test.items() if len(v) > 3}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
