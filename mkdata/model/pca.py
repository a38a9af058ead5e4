"""Masked PCA of UV textures, fitted out of core (scikit-learn estimator API).

A texture is a (C, N, N) array; only the texels of ``mask`` (N, N) enter the model, so a sample
is a vector of D = C x mask.sum() values. :class:`TexturePCA` fits with
:class:`sklearn.decomposition.IncrementalPCA` on batches, so the data never has to fit in memory.

Peak memory of ``fit`` does not grow with the number of samples: scikit-learn stacks the
components, one batch and a float64 mean-correction row into a float64 (K + B + 1) x D matrix and
takes its SVD, about 56 bytes per entry in all. At 256x256 with the face mask (46,788 texels,
D = 140k for RGB), 64-sample batches and 40 components that bound is 787 MiB;
benchmarks/bench_model.py
measures 688 MiB for 400 textures
(:func:`mkdata.model.makeup_model.peak_memory_bound_mib`); halve the batch or K to halve it.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mkdata.errors import ConfigError, check_number

MODEL_SCHEMA = "model-v1"


class TexturePCA:
    """PCA of masked (C, N, N) textures.

    Parameters:
        n_components: K, components kept.
        mask: (N, N) bool, the texels modelled.
        batch_size: samples per incremental step (at least ``n_components``).

    Attributes (after fit):
        mean_: (C, N, N) mean texture (0 outside the mask).
        components_: (K, C, N, N) orthonormal components (as vectors over the mask).
        explained_variance_: (K,) variance along each component.
        explained_variance_ratio_: (K,) share of the total variance.
        n_samples_seen_: samples fitted.
    """

    def __init__(
        self, n_components: int = 20, mask: np.ndarray | None = None, batch_size: int = 64
    ) -> None:
        self.n_components = int(n_components)
        self.mask = None if mask is None else np.asarray(mask, dtype=bool)
        self.batch_size = int(batch_size)

    # -------------------------------------------------------------------------------- helpers
    def _vectors(self, textures: np.ndarray) -> np.ndarray:
        textures = np.asarray(textures, dtype=np.float32)
        if textures.ndim == 3:
            textures = textures[None]
        if self.mask is None:
            self.mask = np.ones(textures.shape[-2:], dtype=bool)
        if textures.shape[-2:] != self.mask.shape:
            raise ConfigError(
                f"textures are {textures.shape[-2:]}, the model's mask is {self.mask.shape}"
            )
        if hasattr(self, "channels_") and textures.shape[1] != self.channels_:
            raise ConfigError(
                f"textures have {textures.shape[1]} channels, the model {self.channels_}"
            )
        return textures[:, :, self.mask].reshape(len(textures), -1)

    def _texture(self, vectors: np.ndarray) -> np.ndarray:
        n = len(vectors)
        out = np.zeros((n, self.channels_, *self.mask.shape), dtype=np.float32)
        out[:, :, self.mask] = vectors.reshape(n, self.channels_, -1)
        return out

    # ------------------------------------------------------------------------------------ fit
    def fit(self, X: np.ndarray | Iterable[np.ndarray]) -> "TexturePCA":
        """Fit on an (n, C, N, N) array or an iterable of such batches (out of core)."""
        from sklearn.decomposition import IncrementalPCA

        check_number("n_components", self.n_components, at_least=1)
        check_number("batch_size", self.batch_size, at_least=1)
        batches = [X] if isinstance(X, np.ndarray) else X
        step = max(self.batch_size, self.n_components)
        ipca = IncrementalPCA(n_components=self.n_components)
        buffer = None
        channels = None
        total = 0
        for batch in batches:
            batch = np.asarray(batch, dtype=np.float32)
            if batch.ndim == 3:
                batch = batch[None]
            channels = batch.shape[1] if channels is None else channels
            vectors = self._vectors(batch)
            buffer = vectors if buffer is None else np.concatenate([buffer, vectors])
            # fit a block only while at least K samples stay behind, so the last block is >= K
            while len(buffer) >= step + self.n_components:
                ipca.partial_fit(buffer[:step])
                total += step
                buffer = buffer[step:]
        seen = total + (0 if buffer is None else len(buffer))
        if seen <= self.n_components:
            # n samples span at most n - 1 directions around their mean; with n = K the last
            # component's variance is 0 / 0
            raise ConfigError(
                f"{seen} samples cannot give {self.n_components} components: ask for at most "
                f"{max(seen - 1, 0)}"
            )
        ipca.partial_fit(buffer)
        total += len(buffer)
        self.channels_ = int(channels)
        self.n_samples_seen_ = int(total)
        mean = ipca.mean_.astype(np.float32)
        self.mean_ = self._texture(mean[None])[0]
        self.components_ = self._texture(ipca.components_.astype(np.float32))
        self.explained_variance_ = ipca.explained_variance_.astype(np.float64)
        self.explained_variance_ratio_ = ipca.explained_variance_ratio_.astype(np.float64)
        self._finish()
        return self

    def _finish(self) -> None:
        self._mean_v = self.mean_[:, self.mask].reshape(-1)
        self._comp_v = self.components_[:, :, self.mask].reshape(len(self.components_), -1)

    # ------------------------------------------------------------------------------ transform
    def transform(self, X: np.ndarray, n_components: int | None = None) -> np.ndarray:
        """(n, C, N, N) textures -> (n, K) codes (projections on the components)."""
        k = n_components or len(self._comp_v)
        return (self._vectors(X) - self._mean_v) @ self._comp_v[:k].T

    def transform_observed(
        self, texture: np.ndarray, observed: np.ndarray, ridge: float = 1e-3
    ) -> np.ndarray:
        """Codes (K,) of one (C, N, N) texture seen only where ``observed`` (N, N) is true:
        weighted least squares over the observed texels with a Gaussian prior on the codes
        (``ridge`` / explained variance, scaled by the observed share)."""
        w = (np.asarray(observed, bool) & self.mask)[self.mask]
        weights = np.tile(w, self.channels_).astype(np.float64)
        comp = self._comp_v.astype(np.float64)
        x = self._vectors(texture)[0]
        prior = ridge / np.maximum(self.explained_variance_, 1e-12)
        lhs = (comp * weights) @ comp.T + np.diag(prior * weights.sum() / len(weights))
        rhs = (comp * weights) @ (x - self._mean_v)
        return np.linalg.solve(lhs, rhs)

    def inverse_transform(self, codes: np.ndarray) -> np.ndarray:
        """(n, k) codes (k <= K) -> (n, C, N, N) textures (0 outside the mask)."""
        codes = np.atleast_2d(np.asarray(codes, dtype=np.float32))
        return self._texture(self._mean_v + codes @ self._comp_v[: codes.shape[1]])

    def reconstruct(self, X: np.ndarray, n_components: int | None = None) -> np.ndarray:
        return self.inverse_transform(self.transform(X, n_components))

    def sample(self, n_samples: int = 1, random_state=None, scale: float = 1.0) -> np.ndarray:
        """Textures with codes drawn from N(0, explained_variance_) (``scale`` >= 0 widens it)."""
        check_number("n_samples", n_samples, at_least=1)
        check_number("scale", scale, at_least=0)
        rng = np.random.default_rng(random_state)
        codes = (
            rng.standard_normal((n_samples, len(self._comp_v)))
            * np.sqrt(self.explained_variance_)
            * scale
        )
        return self.inverse_transform(codes)

    def reconstruction_rmse(
        self, X: np.ndarray, ks: Iterable[int] | None = None
    ) -> dict[int, float]:
        """RMSE over the mask of X against its reconstruction with k components, for each k."""
        vectors = self._vectors(X)
        codes = (vectors - self._mean_v) @ self._comp_v.T
        out = {}
        for k in ks or range(0, len(self._comp_v) + 1):
            recon = self._mean_v + codes[:, :k] @ self._comp_v[:k]
            out[int(k)] = float(np.sqrt(np.mean((recon - vectors) ** 2)))
        return out

    def score(self, X: np.ndarray) -> float:
        """Coefficient of determination of the reconstruction (1 = exact, 0 = as good as the
        mean)."""
        vectors = self._vectors(X)
        recon = self._mean_v + ((vectors - self._mean_v) @ self._comp_v.T) @ self._comp_v
        total = float(((vectors - self._mean_v) ** 2).sum())
        return 1.0 - float(((vectors - recon) ** 2).sum()) / max(total, 1e-20)

    # ----------------------------------------------------------------------------- save / load
    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "mean": self.mean_,
            "components": self.components_,
            "explained_variance": self.explained_variance_,
            "explained_variance_ratio": self.explained_variance_ratio_,
            "mask": self.mask,
        }

    @classmethod
    def from_arrays(cls, data) -> "TexturePCA":
        model = cls(n_components=len(data["components"]), mask=np.asarray(data["mask"], bool))
        model.mean_ = np.asarray(data["mean"], np.float32)
        model.components_ = np.asarray(data["components"], np.float32)
        model.explained_variance_ = np.asarray(data["explained_variance"], np.float64)
        model.explained_variance_ratio_ = np.asarray(data["explained_variance_ratio"], np.float64)
        model.channels_ = int(model.mean_.shape[0])
        model.n_samples_seen_ = 0
        model._finish()
        return model


def save_npz(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write a model file (``schemas/model-v1.json``) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(
        tmp, **arrays, meta=np.array(json.dumps({"schema": MODEL_SCHEMA, **meta}, default=str))
    )
    tmp.replace(path)
    return path


def load_npz(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such model file", path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files if k != "meta"}
            meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(
            f"not an mkdata model file, or a truncated one ({str(exc) or type(exc).__name__})", path
        ) from None
    for name, array in arrays.items():
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise ConfigError(f"cannot use the model: {name} holds NaN or infinite values", path)
    return arrays, meta
