"""A dataset written from UV textures directly (no portraits): synthetic makeup datasets for tests,
figures and model experiments, readable by everything that reads ``mkdata build`` datasets."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


def write_texture_dataset(
    root: str | Path, items: list[dict], *, uv_layout: str = "mp468-v1", name: str = "synthetic"
) -> Path:
    """Write ``items`` as a dataset at ``root``.

    Each item: ``key`` (unique string, hashed into the id), ``label`` (makeup / non-makeup),
    ``layers`` (name -> (N, N, C) float arrays of the materials EXR schema).
    """
    from mkdata.dataset.build import sample_row_base
    from mkdata.dataset.catalog import commit_catalog, write_json_atomic
    from mkdata.io.exr import write_exr

    root = Path(root)
    rows = []
    for item in items:
        layers = item["layers"]
        size = next(iter(layers.values())).shape[0]
        sample_id = hashlib.sha256(f"{name}:{item['key']}".encode()).hexdigest()[:16]
        rel = Path("samples") / sample_id / "v1" / "materials.exr"
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        write_exr(
            root / rel,
            {k: np.asarray(v, np.float32) for k, v in layers.items()},
            kind="materials",
            attributes={"mkdata:uv_layout": uv_layout, "mkdata:source": str(item["key"])},
        )
        common = {
            "uv_layout": uv_layout,
            "uv_size": size,
            "pipeline_name": name,
            "config_hash": name,
            "build_hash": name,
            "extractor_id": "truth",
            "git_commit": None,
            "dependencies": {},
            "device": "cpu",
        }
        sample = {
            "id": sample_id,
            "source_path": str(item["key"]),
            "duplicate_paths": [],
            "label": item["label"],
            "split": item.get("split", "all"),
            "mask_path": None,
            "mask_labels": None,
            "file_bytes": 0,
            "input_sha256": hashlib.sha256(str(item["key"]).encode()).hexdigest(),
        }
        row = sample_row_base(sample, common)
        alpha = np.asarray(layers["alpha"]) if "alpha" in layers else None
        row.update(
            status="ok",
            exr_path=rel.as_posix(),
            mean_makeup=None if alpha is None else float(1 - alpha.mean()),
        )
        rows.append(row)
    commit_catalog(root, rows)
    write_json_atomic(
        root / "dataset.json",
        {
            "schema": "mkdata-dataset-v1",
            "id": hashlib.sha256(name.encode()).hexdigest()[:16],
            "source": f"synthetic:{name}",
            "uv_layout": uv_layout,
            "pipeline": name,
        },
    )
    return root


def synthetic_makeup_items(
    bases: dict, raster, looks_per_base: int, seed: int = 0, bare_copies: int = 1
) -> list[dict]:
    """Items of random looks (``mkdata.makeup.synthetic.sample_spec``) over each bare albedo."""
    from mkdata.makeup.synthetic import MakeupSpec, apply_makeup, sample_spec

    hwc = lambda t: t.detach().cpu().permute(1, 2, 0).numpy()  # noqa: E731
    items = []
    for name, bare in bases.items():
        for k in range(looks_per_base):
            made = apply_makeup(
                bare,
                sample_spec(
                    np.random.default_rng(
                        seed + 7919 * k + int(hashlib.sha256(name.encode()).hexdigest()[:6], 16)
                    )
                ),
                raster,
            )
            items.append(
                {
                    "key": f"{name}/look{k}",
                    "label": "makeup",
                    "layers": {
                        "albedo": hwc(made.albedo),
                        "bare": hwc(made.bare),
                        "makeup": hwc(made.makeup),
                        "alpha": hwc(made.alpha),
                        "makeup_blend": hwc(made.makeup_blend),
                    },
                }
            )
        for k in range(bare_copies):
            made = apply_makeup(bare, MakeupSpec(), raster)
            items.append(
                {
                    "key": f"{name}/bare{k}",
                    "label": "non-makeup",
                    "layers": {
                        "albedo": hwc(made.albedo),
                        "bare": hwc(made.bare),
                        "makeup": hwc(made.makeup),
                        "alpha": hwc(made.alpha),
                        "makeup_blend": hwc(made.makeup_blend),
                    },
                }
            )
    return items


def load_albedo_folders(paths: list[str | Path], raster):
    """Albedos of datasets of ``mkdata build`` (labels from the catalog) or of ``mkdata decompose``
    outputs (every ``materials.exr`` below ``paths``; a path containing a ``non-makeup`` folder
    counts as bare skin, one containing ``makeup`` as made up, other files are skipped).
    """
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.io.exr import read_exr
    from mkdata.makeup.training import AlbedoSet

    makeup, bare = [], []
    for root in paths:
        root = Path(root)
        if (root / "catalog").exists():
            for _, row in read_catalog(root, "status == 'ok' and label != 'unknown'").iterrows():
                albedo = (
                    torch.from_numpy(load_textures(root, row, ["albedo"])["albedo"])
                    .permute(2, 0, 1)
                    .contiguous()
                )
                if albedo.shape[-1] != raster.size:
                    albedo = F.interpolate(albedo[None], size=(raster.size,) * 2, mode="area")[0]
                (makeup if row["label"] == "makeup" else bare).append(albedo)
            continue
        files = [root] if root.suffix == ".exr" else sorted(root.rglob("materials.exr"))
        for file in files:
            parts = {p.lower() for p in file.parts}
            albedo = torch.from_numpy(read_exr(file).layer("albedo")).permute(2, 0, 1).contiguous()
            if albedo.shape[-1] != raster.size:
                albedo = F.interpolate(albedo[None], size=(raster.size,) * 2, mode="area")[0]
            if "non-makeup" in parts or "nonmakeup" in parts:
                bare.append(albedo)
            elif "makeup" in parts:
                makeup.append(albedo)
    return AlbedoSet(makeup=makeup, bare=bare)


def bare_face_albedos(paths, *, where: str = "label == 'non-makeup'"):
    """What :func:`mkdata.makeup.training.measure_natural_colours` takes, from the sources of
    ``mkdata train prior``: ``(albedo (3, N, N), raster, visibility (N, N) or None)`` of each bare
    face of :func:`mkdata.dataset.catalog.bare_face_textures` (one raster per layout and size)."""
    from mkdata.dataset.catalog import bare_face_textures
    from mkdata.uv.layout import load_layout, rasterize_layout

    rasters = {}
    for _, albedo, visibility, layout in bare_face_textures(paths, where=where):
        key = (layout, albedo.shape[0])
        if key not in rasters:
            rasters[key] = rasterize_layout(load_layout(layout), albedo.shape[0])
        vis = None if visibility is None else torch.from_numpy(visibility.copy())
        yield torch.from_numpy(albedo.transpose(2, 0, 1).copy()), rasters[key], vis
