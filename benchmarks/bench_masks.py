"""Quality of the label-free image mask (mesh + colour outliers, optionally + texture outliers)
against the shared label maps, with the texture threshold fitted on one collection and measured
on the other.

For each labelled portrait of mt-sample and ladn-sample (19-class label maps) and each texture
threshold (``0`` is the colour test alone), over the pixels the mesh covers:

- ``occluder_rejected``: the share of occluder pixels (hair, glasses, hat, earrings) the mask
  rejects (faces with over 20 such pixels);
- ``face_rejected``: the share of face-surface pixels (skin, brows, nose, lips) it wrongly rejects;
- ``occluder_in_mask``: the share of the mask that is occluder.

``fits`` picks, on each collection, the threshold with the largest mean occluder rejection less
mean face rejection, and reports the other collection at it: the held-out figures. LADN's label
maps mark few occluders inside the mesh (some of them brows labelled as hair), so the split
fitted on ladn-sample and measured on mt-sample is the one that shows what the test does.

``--sheet`` writes the masks of wild-sample (no label maps: judged by eye) with the colour test
alone and with the threshold fitted on mt-sample: rejected pixels blue.

Usage: python benchmarks/bench_masks.py [--thresholds 0 1 1.25 1.5 2] [--out FILE.json]
       [--sheet FILE.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
SHARED = REPO.parent / "shared" / "data"

from run import machine, write_json  # noqa: E402


def _portraits(folder: Path, labelled: bool):
    """(name, image, view, labels or None) of every portrait whose face is found."""
    from mkdata.errors import MkdataError
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
    from mkdata.io.images import load_image, load_label_map
    from mkdata.masks import resize_nearest
    from mkdata.render.mesh_view import face_view
    from mkdata.uv.layout import load_layout

    detector, layout = MediaPipeFaceMesh(), load_layout()
    try:
        for path in sorted((folder / "images").rglob("*")):
            if path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
                continue
            seg = (folder / "segs" / path.relative_to(folder / "images")).with_suffix(".png")
            if labelled and not seg.exists():
                continue
            image = load_image(path)
            try:
                view = face_view(detector.detect(image.srgb8), layout)
            except MkdataError:
                continue
            labels = None
            if labelled:
                labels = resize_nearest(load_label_map(seg), image.height, image.width)
            yield str(path.relative_to(folder)), image, view, labels
    finally:
        detector.close()


def _mask(image, view, threshold: float) -> np.ndarray:
    from mkdata.masks import mask_from_mesh
    from mkdata.settings import MeshMaskSettings

    settings = dataclasses.replace(MeshMaskSettings(), texture_threshold=threshold)
    linear = torch.from_numpy(image.linear).permute(2, 0, 1)
    return mask_from_mesh(linear, view, settings).numpy() > 0.5


def score_collection(folder: Path, thresholds: list[float]) -> dict:
    """Per threshold, the collection's medians and means of the three shares (module docstring)."""
    from mkdata.masks import load_label_order

    order = load_label_order("celebamask19")
    occluders = [order.classes.index(c) for c in order.occluders]
    keys = ("occluder_rejected", "face_rejected", "occluder_in_mask")
    per = {t: {key: [] for key in keys} for t in thresholds}
    n = 0
    for _, image, view, labels in _portraits(folder, labelled=True):
        n += 1
        covered = view.full_size(view.fragments.covered.float()).numpy() > 0.5
        occ = covered & np.isin(labels, occluders)
        face = covered & np.isin(labels, order.texture_ids())
        for t in thresholds:
            mask = _mask(image, view, t)
            if occ.sum() > 20:
                per[t]["occluder_rejected"].append(float((~mask[occ]).mean()))
            per[t]["face_rejected"].append(float((~mask[face]).mean()))
            per[t]["occluder_in_mask"].append(float((mask & occ).sum() / max(mask.sum(), 1)))
    rows = []
    for t in thresholds:
        row = {"texture_threshold": t}
        for key, values in per[t].items():
            row[f"{key}_mean"] = round(statistics.fmean(values), 4)
            row[f"{key}_median"] = round(statistics.median(values), 4)
        row["face_rejected_p90"] = round(float(np.percentile(per[t]["face_rejected"], 90)), 4)
        row["occluder_in_mask_max"] = round(max(per[t]["occluder_in_mask"]), 4)
        rows.append(row)
    return {
        "folder": str(folder),
        "n_images": n,
        "n_with_occluders": len(per[thresholds[0]]["occluder_rejected"]),
        "rows": rows,
    }


def _gain(row: dict) -> float:
    return row["occluder_rejected_mean"] - row["face_rejected_mean"]


def fits(collections: dict) -> list[dict]:
    """Each collection's best threshold (by :func:`_gain`), and the others measured at it."""
    out = []
    for fitted, result in collections.items():
        best = max(result["rows"], key=_gain)
        t = best["texture_threshold"]
        for measured, other in collections.items():
            if measured == fitted:
                continue
            at = next(r for r in other["rows"] if r["texture_threshold"] == t)
            off = next(r for r in other["rows"] if r["texture_threshold"] == 0)
            out.append(
                {
                    "fitted_on": fitted,
                    "texture_threshold": t,
                    "measured_on": measured,
                    "colour_test_alone": off,
                    "with_texture_test": at,
                }
            )
    return out


def sheet(path: Path, threshold: float, height: int = 220) -> None:
    """wild-sample's masks, the colour test alone (middle) and with ``threshold`` (right)."""
    from PIL import Image

    from mkdata.color import linear_to_srgb

    rows = []
    for _, image, view, _ in _portraits(SHARED / "wild-sample", labelled=False):
        covered = view.full_size(view.fragments.covered.float()).numpy() > 0.5
        ys, xs = np.nonzero(covered)
        box = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
        srgb = np.clip(linear_to_srgb(image.linear[box]), 0, 1)
        tiles = [srgb]
        for t in (0.0, threshold):
            tile = srgb.copy()
            rejected = (covered & ~_mask(image, view, t))[box]
            tile[rejected] = 0.4 * tile[rejected] + 0.6 * np.array([0.0, 0.0, 1.0])
            tile[~covered[box]] *= 0.35
            tiles.append(tile)
        row = Image.fromarray((np.concatenate(tiles, 1) * 255).astype(np.uint8))
        rows.append(row.resize((round(row.width * height / row.height), height)))
    width = max(r.width for r in rows)
    canvas = Image.new("RGB", (width, height * len(rows)))
    for i, row in enumerate(rows):
        canvas.paste(row, (0, i * height))
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)


def run(*, repeats: int, device: str, timed) -> dict:
    """For ``benchmarks/run.py``: the two collections at the shipped threshold and without."""
    if not SHARED.is_dir():
        return {"skipped": f"{SHARED} not found"}
    from mkdata.settings import MeshMaskSettings

    thresholds = sorted({0.0, MeshMaskSettings().texture_threshold})
    return {
        name: score_collection(SHARED / name, thresholds) for name in ("mt-sample", "ladn-sample")
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0, 1, 1.25, 1.5, 2])
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--sheet", type=Path, default=None)
    args = parser.parse_args()
    if not SHARED.is_dir():
        print(f"skipped: {SHARED} not found")
        return 0
    thresholds = sorted({0.0, *args.thresholds})
    collections = {
        name: score_collection(SHARED / name, thresholds) for name in ("mt-sample", "ladn-sample")
    }
    result = {
        "benchmark": "masks",
        "command": "python benchmarks/bench_masks.py " + " ".join(sys.argv[1:]),
        "machine": machine("cpu"),
        "collections": collections,
        "fits": fits(collections),
    }
    if args.sheet:
        fitted = next(f for f in result["fits"] if f["fitted_on"] == "mt-sample")
        sheet(args.sheet, fitted["texture_threshold"])
        result["sheet"] = str(args.sheet)
    print(write_json(result, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
