"""The statistical makeup models of a dataset (paper Sec. 6.1 and its CVPR 2024 follow-up).

Three kinds, all a :class:`~mkdata.model.pca.TexturePCA` over the UV face mask:

- ``residual`` (the paper): PCA of the makeup blend D^m = (1 - A) (.) M of the makeup samples;
  a made-up albedo is D' = D + D^m. Additive, so under strong makeup it also keeps the bare skin
  that the makeup covers (the form the follow-up replaced).
- ``alpha`` (the follow-up's physically consistent form): PCA of 4 channels, the premultiplied
  makeup colour c = (1 - A) (.) M and its opacity a = 1 - A; composed as
  D' = B (.) (1 - a) + c, which is exactly the extraction's blend A (.) B + (1 - A) (.) M.
- ``albedo``: a bare-skin albedo PCA (bare skin B of makeup samples, albedo D of non-makeup ones);
  the coarse step takes it as its albedo prior (``--albedo-prior``).

The file is ``.npz`` with the arrays of ``schemas/model-v1.json`` and a JSON ``meta``.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError, SchemaError
from mkdata.model.pca import MODEL_SCHEMA, TexturePCA, load_npz, save_npz

KINDS = ("residual", "alpha", "albedo")
CHANNELS = {"residual": 3, "alpha": 4, "albedo": 3}


def features(kind: str, layers: dict[str, np.ndarray], label: str = "makeup") -> np.ndarray:
    """The (C, N, N) vector a sample contributes to a model of ``kind`` (layers are (N, N, c))."""
    if kind == "residual":
        x = layers["makeup_blend"]
    elif kind == "alpha":
        x = np.concatenate([layers["makeup_blend"], 1.0 - layers["alpha"]], axis=2)
    elif kind == "albedo":
        x = layers["bare"] if label == "makeup" else layers["albedo"]
    else:
        raise ConfigError(f"unknown model kind {kind!r}; use one of {', '.join(KINDS)}")
    return np.ascontiguousarray(np.asarray(x, np.float32).transpose(2, 0, 1))


def layers_needed(kind: str) -> list[str]:
    return {"residual": ["makeup_blend"], "alpha": ["makeup_blend", "alpha"], "albedo": ["bare", "albedo"]}[kind]


def resize_chw(x: np.ndarray, size: int) -> np.ndarray:
    """Area-resample (C, N, N) or (n, C, N, N) to ``size``."""
    if x.shape[-1] == size:
        return x
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    squeeze = t.ndim == 3
    t = t[None] if squeeze else t
    mode = "area" if size < t.shape[-1] else "bilinear"
    out = F.interpolate(t, size=(size, size), mode=mode, **({} if mode == "area" else {"align_corners": False}))
    return (out[0] if squeeze else out).numpy()


def compose(kind: str, base: np.ndarray, code_texture: np.ndarray) -> np.ndarray:
    """Made-up albedo (3, N, N) from a bare / base albedo and a model texture of ``kind``."""
    if kind == "residual":
        return base + code_texture
    if kind == "alpha":
        a = np.clip(code_texture[3:4], 0, 1)
        return base * (1 - a) + np.clip(code_texture[:3], 0, None)
    raise ConfigError(f"compose needs a residual or alpha model, not {kind!r}")


@dataclass
class MakeupModel:
    """A fitted model: its kind, the PCA, a base albedo for display and the metadata."""

    kind: str
    pca: TexturePCA
    base_albedo: np.ndarray
    meta: dict

    @property
    def uv_size(self) -> int:
        return int(self.pca.mask.shape[0])

    @property
    def n_components(self) -> int:
        return int(len(self.pca.components_))

    def transform(self, X: np.ndarray, n_components: int | None = None) -> np.ndarray:
        return self.pca.transform(X, n_components)

    def inverse_transform(self, codes: np.ndarray) -> np.ndarray:
        return self.pca.inverse_transform(codes)

    def sample(self, n_samples: int = 1, random_state=None, scale: float = 1.0) -> np.ndarray:
        return self.pca.sample(n_samples, random_state, scale)

    def score(self, X: np.ndarray) -> float:
        return self.pca.score(X)

    def made_up(self, textures: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """Albedos (n, 3, N, N) of model textures over ``base`` (default: the model's mean bare skin)."""
        base = self.base_albedo if base is None else base
        if self.kind == "albedo":
            return np.clip(textures, 0, 1)
        return np.stack([np.clip(compose(self.kind, base, t), 0, 1) for t in textures])

    def save(self, path: str | Path) -> Path:
        return save_npz(path, {**self.pca.arrays(), "base_albedo": self.base_albedo},
                        {**self.meta, "kind": self.kind, "uv_size": self.uv_size, "n_components": self.n_components})

    @classmethod
    def load(cls, path: str | Path) -> "MakeupModel":
        arrays, meta = load_npz(path)
        if meta.get("schema") != MODEL_SCHEMA or meta.get("kind") not in KINDS:
            raise ConfigError(f"not an mkdata makeup model (schema {meta.get('schema')!r}, kind {meta.get('kind')!r})", path)
        missing = [k for k in ("mean", "components", "explained_variance", "explained_variance_ratio", "mask") if k not in arrays]
        if missing:
            raise ConfigError(f"model file lacks arrays {missing}", path)
        pca = TexturePCA.from_arrays(arrays)
        base = arrays.get("base_albedo", np.zeros((3, *pca.mask.shape), np.float32))
        return cls(meta["kind"], pca, base, meta)

    def info(self) -> dict:
        ratio = self.pca.explained_variance_ratio_
        return {"kind": self.kind, "uv_size": self.uv_size, "n_components": self.n_components,
                "uv_layout": self.meta.get("uv_layout"), "dataset": self.meta.get("dataset"),
                "samples": len(self.meta.get("sample_ids", [])), "holdout": len(self.meta.get("holdout_ids", [])),
                "explained_variance_ratio": [round(float(r), 5) for r in ratio],
                "cumulative": [round(float(c), 5) for c in np.cumsum(ratio)],
                "holdout_rmse_by_k": self.meta.get("holdout_rmse_by_k"), "fit_seconds": self.meta.get("fit_seconds"),
                "peak_memory_bound_mib": self.meta.get("peak_memory_bound_mib")}


def peak_memory_bound_mib(dims: int, batch_size: int, n_components: int) -> float:
    """Working memory of the incremental fit: scikit-learn stacks the components, a batch and a
    float64 mean-correction row into one float64 (K + B + 1) x D matrix and takes its SVD: about 56
    bytes per entry of it, whatever the number of samples (benchmarks/bench_model.py measures the
    peak with tracemalloc: 688 MiB for 400 textures at 256x256 with B = 64, K = 40; bound 787)."""
    return 56.0 * dims * (batch_size + n_components + 1) / 2**20


def _is_holdout(sample_id: str, fraction: float) -> bool:
    return fraction > 0 and int(hashlib.sha256(sample_id.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF < fraction


def _select(frame, kind: str):
    ok = frame[frame["status"] == "ok"]
    if kind in ("residual", "alpha"):
        return ok[ok["label"] != "non-makeup"]
    return ok


def _batches(dataset: Path, rows, kind: str, size: int, batch: int, cache: dict | None = None,
             skipped: dict | None = None) -> Iterator[np.ndarray]:
    """Feature blocks of ``rows``; a sample whose files cannot be read is left out and recorded in
    ``skipped`` (id -> reason), or stops the fit when ``skipped`` is None."""
    from mkdata.dataset.catalog import load_textures
    from mkdata.errors import MkdataError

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
                    raise SchemaError(f"sample {row['id']} cannot be read ({exc}); without --strict it is skipped",
                                      Path(dataset) / str(row["exr_path"])) from None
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
    from mkdata.dataset.catalog import load_textures, read_catalog
    from mkdata.uv.layout import load_layout, rasterize_layout

    if kind not in KINDS:
        raise ConfigError(f"unknown model kind {kind!r}; use one of {', '.join(KINDS)}")
    dataset = Path(dataset)
    frame = _select(read_catalog(dataset, where), kind)
    if ids is not None:
        frame = frame[frame["id"].isin(set(ids))]
    if len(frame) == 0:
        raise ConfigError(f"no ok samples for a {kind} model{' matching ' + where if where else ''}", dataset)
    layouts = set(frame["uv_layout"])
    if len(layouts) != 1:
        raise ConfigError(f"samples are in several UV spaces {sorted(layouts)}: refusing to mix them", dataset)
    layout_name = layouts.pop()
    size = int(uv_size or frame["uv_size"].iloc[0])
    held = frame[[_is_holdout(i, holdout) for i in frame["id"]]]
    train = frame.drop(held.index)
    if len(train) < 2:
        raise ConfigError(f"{len(train)} training samples: not enough for a model", dataset)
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
    pca = TexturePCA(k, mask, batch_size=max(batch_size, k)).fit(stream())
    seconds = time.perf_counter() - start
    curve = None
    if len(held):
        blocks = list(_batches(dataset, held, kind, size, batch_size, skipped=skipped))
        curve = {int(n): v for n, v in pca.reconstruction_rmse(np.concatenate(blocks)).items()} if blocks else None
    base = np.zeros((3, size, size), np.float32)
    bare_rows = frame.head(64) if with_base else frame.head(0)
    bare_rows = bare_rows[~bare_rows["id"].isin(set(skipped or {}))]
    if len(bare_rows):
        base = np.mean([resize_chw(features("albedo", load_textures(dataset, r, ["bare"]), "makeup"), size)
                        for _, r in bare_rows.iterrows()], axis=0) * mask
    manifest = json.loads((dataset / "dataset.json").read_text()) if (dataset / "dataset.json").is_file() else {}
    channels = CHANNELS[kind]
    meta = {
        "uv_layout": layout_name, "dataset": {"path": str(dataset.resolve()), "id": manifest.get("id"),
                                              "build_hash": manifest.get("build_hash"), "pipeline": manifest.get("pipeline")},
        "where": where, "config_hashes": sorted(set(frame["config_hash"])),
        "sample_ids": [i for i in train["id"] if i not in (skipped or {})],
        "holdout_ids": [i for i in held["id"] if i not in (skipped or {})], "augment_flip": augment_flip,
        "skipped": dict(skipped or {}),
        "holdout_rmse_by_k": curve, "fit_seconds": seconds, "colorspace": "lin_srgb",
        "channels": ["R", "G", "B"] if channels == 3 else ["R", "G", "B", "A"],
        "peak_memory_bound_mib": peak_memory_bound_mib(channels * int(mask.sum()), max(batch_size, k), k),
    }
    return MakeupModel(kind, pca, base.astype(np.float32), meta)

