"""A bare-skin subspace for the default extractor: mean and basis of non-makeup albedos.

Fitted by ``mkdata model fit DATASET --kind albedo --where "label == 'non-makeup'"`` (a PCA of
the refined albedos of a dataset's non-makeup faces) and given to the prior extractor as
``--extractor prior:MODEL.npz``. The bare-skin estimate B_p of a face is then the robust MAP
projection of its albedo onto the subspace: the coefficients are fitted on the texels that look
like bare skin, so the subspace supplies the natural colour of the lips, eye sockets and cheeks
under makeup, which a smooth skin-tone field cannot know.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError


@dataclass(frozen=True)
class BareSubspace:
    """Attributes:
    name: where it came from (file name).
    uv_layout: the layout its textures are in.
    mean: (3, N, N) mean bare albedo, linear RGB.
    basis: (K, 3, N, N) principal directions scaled by their standard deviations, so that
        coefficients are N(0, 1) a priori.
    """

    name: str
    uv_layout: str
    mean: torch.Tensor
    basis: torch.Tensor

    @property
    def size(self) -> int:
        return int(self.mean.shape[-1])

    @classmethod
    def from_model(cls, model, name: str = "model") -> "BareSubspace":
        """From an ``albedo``-kind :class:`~mkdata.model.makeup_model.MakeupModel`."""
        if model.kind != "albedo":
            raise ConfigError(
                f"a bare-skin subspace needs an 'albedo' model, this one is {model.kind!r}", name
            )
        return cls._from_pca(model.pca, name, str(model.meta.get("uv_layout", "mp468-v1")))

    @classmethod
    def _from_pca(cls, pca, name: str, uv_layout: str) -> "BareSubspace":
        """The mean and the components scaled by their standard deviations of a fitted
        :class:`~mkdata.model.pca.TexturePCA`, 0 outside its mask."""
        mask = torch.from_numpy(np.asarray(pca.mask, bool))
        mean = torch.from_numpy(np.asarray(pca.mean_, np.float32)) * mask
        std = torch.from_numpy(
            np.sqrt(np.clip(pca.explained_variance_, 0, None)).astype(np.float32)
        )
        basis = (
            torch.from_numpy(np.asarray(pca.components_, np.float32))
            * std[:, None, None, None]
            * mask
        )
        return cls(name, uv_layout, mean, basis)

    @classmethod
    def from_albedos(
        cls,
        albedos: np.ndarray,
        mask: np.ndarray,
        components: int,
        *,
        name: str,
        uv_layout: str,
    ) -> "BareSubspace":
        """Fit the PCA of ``albedos`` (n, 3, N, N) over the texels of ``mask`` (N, N) with at most
        ``components`` components and at most half as many as there are albedos (as
        ``mkdata build`` fits its subspaces)."""
        from mkdata.model.pca import TexturePCA

        k = max(1, min(int(components), len(albedos) // 2))
        pca = TexturePCA(n_components=k, mask=np.asarray(mask, bool)).fit(
            np.asarray(albedos, np.float32)
        )
        return cls._from_pca(pca, name, uv_layout)

    def to_dict(self) -> dict:
        """Tensors and names for a checkpoint (``torch.save``; read back by :meth:`from_dict`);
        the basis is stored in float16, enough for a prior, at half the size."""
        return {
            "name": self.name,
            "uv_layout": self.uv_layout,
            "mean": self.mean.clone(),
            "basis": self.basis.to(torch.float16),
        }

    @classmethod
    def from_dict(cls, data, where: str | Path | None = None) -> "BareSubspace":
        """The subspace of :meth:`to_dict`; a one-line :class:`ConfigError` naming ``where`` when
        it is malformed."""
        try:
            mean = torch.as_tensor(data["mean"], dtype=torch.float32)
            basis = torch.as_tensor(data["basis"]).to(torch.float32)
            if mean.ndim != 3 or mean.shape[0] != 3 or mean.shape[1] != mean.shape[2]:
                raise ValueError(f"mean is {tuple(mean.shape)}, not (3, N, N)")
            if basis.ndim != 4 or basis.shape[1:] != mean.shape:
                raise ValueError(f"basis is {tuple(basis.shape)}, not (K, 3, N, N)")
            if not (torch.isfinite(mean).all() and torch.isfinite(basis).all()):
                raise ValueError("values that are not finite")
            return cls(str(data["name"]), str(data["uv_layout"]), mean, basis)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ConfigError(f"bad bare-skin subspace ({exc})", where) from None

    @classmethod
    def load(cls, path: str | Path) -> "BareSubspace":
        from mkdata.model.makeup_model import MakeupModel

        path = Path(path)
        if not path.is_file():
            raise ConfigError(
                "no such bare-skin model (make one with mkdata model fit --kind albedo)", path
            )
        return cls.from_model(MakeupModel.load(path), path.name)

    def resized(self, size: int) -> "BareSubspace":
        if size == self.size:
            return self
        r = lambda x: F.interpolate(
            x, size=(size, size), mode="bilinear", align_corners=False, antialias=True
        )  # noqa: E731
        return BareSubspace(self.name, self.uv_layout, r(self.mean[None])[0], r(self.basis))

    def project(self, albedo: torch.Tensor, weight: torch.Tensor, noise: float) -> torch.Tensor:
        """MAP estimate mean + basis c of the bare skin of ``albedo`` (3, N, N).

        Minimises sum(weight * |albedo - mean - basis c|^2) / noise^2 + |c|^2, with ``weight``
        (1 or 3, N, N) the confidence that a texel shows bare skin and ``noise`` the per-texel
        spread of bare skin around the subspace (linear albedo units).
        """
        if self.size != albedo.shape[-1]:
            raise ValueError(
                f"subspace is {self.size}x{self.size}, the albedo {tuple(albedo.shape[-2:])}: use "
                "resized()"
            )
        basis = self.basis.to(albedo).flatten(1)  # (K, 3N^2)
        mean = self.mean.to(albedo).flatten()
        w = weight.expand_as(albedo).flatten()
        gram = (basis * w) @ basis.T / noise**2 + torch.eye(
            len(basis), device=albedo.device, dtype=albedo.dtype
        )
        coeff = torch.linalg.solve(gram, (basis * w) @ (albedo.flatten() - mean) / noise**2)
        return (mean + coeff @ basis).view_as(albedo)
