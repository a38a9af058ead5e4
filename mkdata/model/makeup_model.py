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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError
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
    return {
        "residual": ["makeup_blend"],
        "alpha": ["makeup_blend", "alpha"],
        "albedo": ["bare", "albedo"],
    }[kind]


def resize_chw(x: np.ndarray, size: int) -> np.ndarray:
    """Area-resample (C, N, N) or (n, C, N, N) to ``size``."""
    if x.shape[-1] == size:
        return x
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    squeeze = t.ndim == 3
    t = t[None] if squeeze else t
    mode = "area" if size < t.shape[-1] else "bilinear"
    out = F.interpolate(
        t, size=(size, size), mode=mode, **({} if mode == "area" else {"align_corners": False})
    )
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
        """Albedos (n, 3, N, N) of model textures over ``base`` (default: the model's mean bare
        skin)."""
        base = self.base_albedo if base is None else base
        if self.kind == "albedo":
            return np.clip(textures, 0, 1)
        return np.stack([np.clip(compose(self.kind, base, t), 0, 1) for t in textures])

    def save(self, path: str | Path) -> Path:
        return save_npz(
            path,
            {**self.pca.arrays(), "base_albedo": self.base_albedo},
            {
                **self.meta,
                "kind": self.kind,
                "uv_size": self.uv_size,
                "n_components": self.n_components,
            },
        )

    @classmethod
    def load(cls, path: str | Path) -> "MakeupModel":
        arrays, meta = load_npz(path)
        if meta.get("schema") != MODEL_SCHEMA or meta.get("kind") not in KINDS:
            raise ConfigError(
                f"not an mkdata makeup model (schema {meta.get('schema')!r}, kind "
                f"{meta.get('kind')!r})",
                path,
            )
        missing = [
            k
            for k in (
                "mean",
                "components",
                "explained_variance",
                "explained_variance_ratio",
                "mask",
            )
            if k not in arrays
        ]
        if missing:
            raise ConfigError(f"model file lacks arrays {missing}", path)
        pca = TexturePCA.from_arrays(arrays)
        base = arrays.get("base_albedo", np.zeros((3, *pca.mask.shape), np.float32))
        return cls(meta["kind"], pca, base, meta)

    def info(self) -> dict:
        ratio = self.pca.explained_variance_ratio_
        return {
            "kind": self.kind,
            "uv_size": self.uv_size,
            "n_components": self.n_components,
            "uv_layout": self.meta.get("uv_layout"),
            "dataset": self.meta.get("dataset"),
            "samples": len(self.meta.get("sample_ids", [])),
            "holdout": len(self.meta.get("holdout_ids", [])),
            "explained_variance_ratio": [round(float(r), 5) for r in ratio],
            "cumulative": [round(float(c), 5) for c in np.cumsum(ratio)],
            "holdout_rmse_by_k": self.meta.get("holdout_rmse_by_k"),
            "fit_seconds": self.meta.get("fit_seconds"),
            "peak_memory_bound_mib": self.meta.get("peak_memory_bound_mib"),
        }


def peak_memory_bound_mib(dims: int, batch_size: int, n_components: int) -> float:
    """Working memory of the incremental fit: scikit-learn stacks the components, a batch and a
    float64 mean-correction row into one float64 (K + B + 1) x D matrix and takes its SVD: about 56
    bytes per entry of it, whatever the number of samples (benchmarks/bench_model.py measures the
    peak with tracemalloc: 688 MiB for 400 textures at 256x256 with B = 64, K = 40; bound 787)."""
    return 56.0 * dims * (batch_size + n_components + 1) / 2**20


def is_holdout(sample_id: str, fraction: float) -> bool:
    return (
        fraction > 0
        and int(hashlib.sha256(sample_id.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF < fraction
    )
