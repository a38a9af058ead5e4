"""Fitting a makeup model on a built dataset: the catalog's ok samples are streamed out of core
into :class:`~mkdata.model.pca.TexturePCA` (paper Sec. 6.1). The models themselves
(:mod:`mkdata.model.makeup_model`) know nothing of datasets."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mkdata.dataset.catalog import load_textures, parse_manifest, read_catalog
from mkdata.dataset.store import open_store, read_dataset_file
from mkdata.errors import ConfigError, MkdataError, SchemaError, check_number
from mkdata.model.makeup_model import (
    CHANNELS,
    KINDS,
    MakeupModel,
    features,
    is_holdout,
    layers_needed,
    peak_memory_bound_mib,
    resize_chw,
)
from mkdata.model.pca import TexturePCA
from mkdata.uv.layout import load_layout, rasterize_layout


def _select(frame, kind: str):
    ok = frame[frame["status"] == "ok"]
    if kind in ("residual", "alpha"):
        return ok[ok["label"] != "non-makeup"]
    return ok


def _batches(
    dataset: Path,
    rows,
    kind: str,
    size: int,
    batch: int,
    cache: dict | None = None,
    skipped: dict | None = None,
) -> Iterator[np.ndarray]:
    """Feature blocks of ``rows``; a sample whose files cannot be read is left out and recorded in
    ``skipped`` (id -> reason), or stops the fit when ``skipped`` is None."""
    chunk = []
    for _, row in rows.iterrows():
        key = (row["id"], row["exr_path"], kind, size)
        if cache is not None and key in cache:
            chunk.append(cache[key])
        else:
            try:
                layers = load_textures(dataset, row, layers_needed(kind))
            except (MkdataError, OSError) as exc:
                if skipped is None:
                    raise SchemaError(
                        f"sample {row['id']} cannot be read ({exc}); "
                        "without --strict it is skipped",
                        f"{dataset}/{row['exr_path']}",
                    ) from None
                skipped[row["id"]] = str(exc)
                continue
            chunk.append(resize_chw(features(kind, layers, row["label"]), size))
            if cache is not None:
                cache[key] = chunk[-1]
        if len(chunk) == batch:
            yield np.stack(chunk)
            chunk = []
    if chunk:
        yield np.stack(chunk)


def check_fit_options(
    n_components: int = 20, uv_size: int | None = None, holdout: float = 0.1, batch_size: int = 64
) -> None:
    """A one-line ``ConfigError`` for options of :func:`fit_dataset` out of range (before any
    work): ``n_components`` and ``batch_size`` >= 1, ``uv_size`` 16 to 8192 (or None),
    ``holdout`` in [0, 1)."""
    check_number("--components", n_components, at_least=1)
    check_number("--uv-size", uv_size, at_least=16, at_most=8192)
    check_number("--holdout", holdout, at_least=0, below=1)
    check_number("--batch-size", batch_size, at_least=1)


def fit_dataset(
    dataset: str | Path,
    *,
    kind: str = "residual",
    n_components: int = 20,
    where: str | None = None,
    ids=None,
    uv_size: int | None = None,
    holdout: float = 0.1,
    batch_size: int = 64,
    augment_flip: bool = False,
    with_base: bool = True,
    cache: dict | None = None,
    progress=None,
    strict: bool = False,
) -> MakeupModel:
    """Fit a model of ``kind`` on the ok samples of a built dataset (out of core).

    ``ids``: only the samples with these ids (after ``where``).
    ``holdout``: the fraction of samples (chosen by a hash of the id, so stable) kept out of the
    fit to measure the reconstruction error against the number of components.
    ``augment_flip``: also fit the left-right mirrored textures (the layout is symmetric).
    ``strict``: an unreadable sample stops the fit; by default it is left out and named in
    ``meta["skipped"]``.
    ``with_base``: store the mean bare skin of (up to) 64 samples as the model's base albedo
    (``made_up`` composes onto it); without, the base is zeros. ``cache``: a dict that keeps the
    textures read (for several fits over overlapping samples; it holds them all in memory).
    """
    if kind not in KINDS:
        raise ConfigError(f"unknown model kind {kind!r}; use one of {', '.join(KINDS)}")
    check_fit_options(n_components, uv_size, holdout, batch_size)
    store = open_store(dataset)
    dataset = dataset if store is not None else Path(dataset)
    frame = _select(read_catalog(dataset, where), kind)
    if ids is not None:
        frame = frame[frame["id"].isin(set(ids))]
    if len(frame) == 0:
        raise ConfigError(
            f"no ok samples for a {kind} model{' matching ' + where if where else ''}", dataset
        )
    layouts = set(frame["uv_layout"])
    if len(layouts) != 1:
        raise ConfigError(
            f"samples are in several UV spaces {sorted(layouts)}: refusing to mix them", dataset
        )
    layout_name = layouts.pop()
    size = int(uv_size if uv_size is not None else frame["uv_size"].iloc[0])
    held = frame[[is_holdout(i, holdout) for i in frame["id"]]]
    train = frame.drop(held.index)
    if len(train) < 2:
        raise ConfigError(
            f"{len(train)} training samples ({len(frame)} ok for a {kind} model, {len(held)} of "
            f"them held out by --holdout {holdout:g}): a model needs at least 2"
            + ("; --holdout 0 holds none out" if len(held) and len(frame) >= 2 else ""),
            dataset,
        )
    k = min(n_components, len(train) * (2 if augment_flip else 1) - 1)
    raster = rasterize_layout(load_layout(layout_name), size)
    mask = raster.masks["skin"].cpu().numpy()
    mirror_texel = raster.mirror_texel.cpu().numpy().reshape(-1)

    def mirror(block: np.ndarray) -> np.ndarray:
        """Textures of the mirrored faces (the layout is left/right symmetric)."""
        flat = block.reshape(*block.shape[:2], -1)
        out = np.zeros_like(flat)
        valid = mirror_texel >= 0
        out[..., valid] = flat[..., mirror_texel[valid]]
        return out.reshape(block.shape)

    skipped: dict | None = None if strict else {}

    def stream():
        done = 0
        for block in _batches(dataset, train, kind, size, batch_size, cache, skipped):
            yield block
            if augment_flip:
                yield mirror(block)
            done += len(block)
            if progress is not None:
                progress(done, len(train))

    start = time.perf_counter()
    try:
        pca = TexturePCA(k, mask, batch_size=max(batch_size, k)).fit(stream())
    except ConfigError as error:
        unread = f"; {len(skipped)} left out, unreadable: {', '.join(skipped)}" if skipped else ""
        raise ConfigError(f"{error.reason}{unread}", dataset) from None
    seconds = time.perf_counter() - start
    curve = None
    if len(held):
        blocks = list(_batches(dataset, held, kind, size, batch_size, skipped=skipped))
        curve = (
            {int(n): v for n, v in pca.reconstruction_rmse(np.concatenate(blocks)).items()}
            if blocks
            else None
        )
    base = np.zeros((3, size, size), np.float32)
    bare_rows = frame.head(64) if with_base else frame.head(0)
    bare_rows = bare_rows[~bare_rows["id"].isin(set(skipped or {}))]
    if len(bare_rows):
        base = (
            np.mean(
                [
                    resize_chw(
                        features("albedo", load_textures(dataset, r, ["bare"]), "makeup"), size
                    )
                    for _, r in bare_rows.iterrows()
                ],
                axis=0,
            )
            * mask
        )
    text = read_dataset_file(dataset, "dataset.json")
    manifest = parse_manifest(text, f"{dataset}/dataset.json") if text is not None else {}
    channels = CHANNELS[kind]
    meta = {
        "uv_layout": layout_name,
        "dataset": {
            "path": store.url if store is not None else str(dataset.resolve()),
            "id": manifest.get("id"),
            "build_hash": manifest.get("build_hash"),
            "pipeline": manifest.get("pipeline"),
        },
        "where": where,
        "config_hashes": sorted(set(frame["config_hash"])),
        "sample_ids": [i for i in train["id"] if i not in (skipped or {})],
        "holdout_ids": [i for i in held["id"] if i not in (skipped or {})],
        "augment_flip": augment_flip,
        "skipped": dict(skipped or {}),
        "holdout_rmse_by_k": curve,
        "fit_seconds": seconds,
        "colorspace": "lin_srgb",
        "channels": ["R", "G", "B"] if channels == 3 else ["R", "G", "B", "A"],
        "peak_memory_bound_mib": peak_memory_bound_mib(
            channels * int(mask.sum()), max(batch_size, k), k
        ),
    }
    return MakeupModel(kind, pca, base.astype(np.float32), meta)
