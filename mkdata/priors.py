"""Albedo and specular priors of the coarse step (paper Eq. 2-3): mean + basis in our UV space.

D_c = (D_mean + B_d gamma) (.) C_gain + C_bias and S_c = S_mean + B_s delta.

- :func:`builtin_prior`: no data needed; a mean skin albedo per UV region (skin, lips, brows,
  eye surrounds), softened at region borders, with no basis: the skin-tone terms C_gain, C_bias
  adapt it to each face.
- :func:`load_albedo_prior`: a PCA model fitted by mkdata (``mkdata model fit --kind albedo``)
  stored as ``.npz`` with ``mean`` (3, N, N), ``components`` (K, 3, N, N), ``explained_variance``
  (K,) and ``meta`` (JSON); see ``schemas/model-v1.json``.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError
from mkdata.render.filters import gaussian_blur2d
from mkdata.uv.layout import UVRaster

#: Linear-RGB diffuse albedo of the built-in prior per region (typical measured values for light
#: skin; the skin-tone gain and bias move them to each face's tone).
REGION_ALBEDO = {
    "skin": (0.56, 0.38, 0.30),
    "lips": (0.48, 0.22, 0.21),
    "brows": (0.20, 0.14, 0.11),
    "eye_surrounds": (0.50, 0.34, 0.28),
}
#: Specular albedo (grey) per region: oily T-zone higher, brows lower.
REGION_SPECULAR = {
    "skin": 0.30,
    "forehead": 0.38,
    "nose": 0.40,
    "lips": 0.30,
    "brows": 0.08,
    "eye_surrounds": 0.22,
}


@dataclass(frozen=True)
class AlbedoPrior:
    """Albedo and specular statistical prior at one UV size.

    Attributes:
        name: "builtin" or the model file.
        mean: (3, N, N) mean diffuse albedo D, linear RGB.
        basis: (K, 3, N, N) albedo basis B_d scaled by the standard deviations (K may be 0).
        specular_mean: (3, N, N) mean specular albedo S.
        specular_basis: (Ks, 3, N, N) specular basis B_s (Ks may be 0).
    """

    name: str
    mean: torch.Tensor
    basis: torch.Tensor
    specular_mean: torch.Tensor
    specular_basis: torch.Tensor

    @property
    def size(self) -> int:
        return int(self.mean.shape[-1])

    def resized(self, size: int) -> AlbedoPrior:
        """The prior resampled (area / bilinear) to another texture size."""
        if size == self.size:
            return self

        def r(x: torch.Tensor) -> torch.Tensor:
            if x.shape[0] == 0:
                return x.new_zeros(0, x.shape[1], size, size)
            return F.interpolate(
                x, size=(size, size), mode="bilinear", align_corners=False, antialias=True
            )

        return AlbedoPrior(
            self.name,
            r(self.mean[None])[0],
            r(self.basis),
            r(self.specular_mean[None])[0],
            r(self.specular_basis),
        )

    def to(self, device) -> AlbedoPrior:
        return AlbedoPrior(
            self.name,
            *(
                t.to(device)
                for t in (self.mean, self.basis, self.specular_mean, self.specular_basis)
            ),
        )


def builtin_prior(raster: UVRaster) -> AlbedoPrior:
    """The default prior: per-region mean albedo, softened at region borders, no basis."""
    masks = raster.masks
    size = raster.size
    device = raster.device
    albedo = torch.zeros(3, size, size, device=device)
    specular = torch.zeros(1, size, size, device=device)
    for region, colour in REGION_ALBEDO.items():
        albedo[:, masks[region]] = torch.tensor(colour, device=device)[:, None]
    for region, value in REGION_SPECULAR.items():
        specular[:, masks[region]] = value
    sigma = size / 256
    albedo = _soft(albedo, raster.covered, sigma)
    specular = _soft(specular, raster.covered, sigma).expand(3, -1, -1).contiguous()
    empty = albedo.new_zeros(0, 3, size, size)
    return AlbedoPrior("builtin", albedo, empty, specular, empty)


def _soft(values: torch.Tensor, covered: torch.Tensor, sigma: float) -> torch.Tensor:
    w = covered.float()[None, None]
    num = gaussian_blur2d(values[None] * w, sigma)
    den = gaussian_blur2d(w, sigma).clamp(min=1e-6)
    return torch.where(covered, (num / den)[0], values)


def load_albedo_prior(path: str | Path, raster: UVRaster) -> AlbedoPrior:
    """Load a PCA albedo prior (``--albedo-prior FILE``), resampled to the raster's size."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
        mean = torch.from_numpy(np.asarray(data["mean"], np.float32))
        components = torch.from_numpy(np.asarray(data["components"], np.float32))
        variance = torch.from_numpy(np.asarray(data["explained_variance"], np.float32))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(
            f"not an albedo prior model, or a truncated one ({str(exc) or type(exc).__name__})",
            path,
        ) from None
    for name, values in (("mean", mean), ("components", components), ("variance", variance)):
        if not bool(torch.isfinite(values).all()):
            raise ConfigError(f"cannot use the prior: its {name} holds NaN or infinities", path)
    if meta.get("uv_layout", raster.layout.name) != raster.layout.name:
        raise ConfigError(
            f"prior is in UV layout {meta.get('uv_layout')!r}, the pipeline uses "
            f"{raster.layout.name!r}",
            path,
        )
    if mean.ndim != 3 or mean.shape[0] != 3 or components.shape[1:] != mean.shape:
        raise ConfigError(
            f"prior arrays have shapes {tuple(mean.shape)} / {tuple(components.shape)}", path
        )
    basis = components * variance.clamp(min=0).sqrt()[:, None, None, None]
    builtin = builtin_prior(raster)
    prior = AlbedoPrior(
        path.name, mean, basis, builtin.specular_mean.cpu(), builtin.specular_basis.cpu()
    )
    return prior.resized(raster.size).to(raster.device)
