"""A geometry backend that fits FLAME to MediaPipe's landmarks and returns the face in FLAME's UV
layout (``flame2020``): the rest of the pipeline runs on it unchanged."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from mkdata.errors import ConfigError
from mkdata.geometry.face import FaceGeometry, HeadPose
from mkdata.geometry.flame.fit import FlameFitSettings, fit_landmarks, mediapipe_landmarks
from mkdata.geometry.flame.layout import LAYOUT_NAME, corner_vertices, flame_layout
from mkdata.geometry.flame.model import FlameLayer, FlameModel, load_flame, rodrigues
from mkdata.geometry.flame.photometric import PhotometricSettings, refine_photometric
from mkdata.geometry.mesh import vertex_normals


@lru_cache(maxsize=2)
def cached_flame(folder: str) -> tuple[FlameModel, object]:
    model = load_flame(folder)
    return model, flame_layout(model)


def flame_dir(folder: str | Path | None) -> str:
    if not folder:
        raise ConfigError(
            f"the {LAYOUT_NAME} UV layout needs the FLAME files: pass --flame-dir DIR"
        )
    return str(Path(folder).resolve())


def register_flame_layout(folder: str | Path, *, load: bool = True):
    """Register FLAME's UV layout (``flame2020``) of ``folder`` with
    :func:`mkdata.uv.layout.load_layout`
    for this process and return it (``load=False``: register only, loaded on first use)."""
    from mkdata.uv.layout import register_layout

    folder = flame_dir(folder)
    register_layout(LAYOUT_NAME, lambda: cached_flame(folder)[1])
    return cached_flame(folder)[1] if load else None


class FlameBackend:
    """``detect`` = MediaPipe FaceMesh landmarks -> FLAME landmark fit -> :class:`FaceGeometry`
    whose vertices are the ``flame2020`` layout's (FLAME's UV vertices)."""

    name = "flame"
    topology = LAYOUT_NAME

    def __init__(
        self,
        folder: str | Path | None = None,
        *,
        settings: FlameFitSettings = FlameFitSettings(),
        photometric: PhotometricSettings | None = PhotometricSettings(uv_size=256, iterations=60),
        mediapipe=None,
        **mediapipe_options,
    ) -> None:
        from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh

        self.folder = flame_dir(folder)
        self.model, self.layout = cached_flame(self.folder)
        register_flame_layout(self.folder, load=False)
        if self.model.landmarks is None:
            raise ConfigError(
                "fitting FLAME needs its landmark embedding (landmark_embedding.npy)", self.folder
            )
        self.settings = settings
        self.photometric = photometric
        self.mediapipe = mediapipe or MediaPipeFaceMesh(**mediapipe_options)
        self._vt2v = corner_vertices(self.model)
        self._layer = FlameLayer(self.model)  # the model's tensors, built once for every image
        self._prior = None

    def close(self) -> None:
        self.mediapipe.close()

    def detect(self, srgb8: np.ndarray, *, source: str = "<image>") -> FaceGeometry:
        found = self.mediapipe.detect(srgb8, source=source)
        target = mediapipe_landmarks(self.model, found.vertices)
        fit = fit_landmarks(self.model, target[:, :2], self.settings, layer=self._layer)
        if self.photometric is not None and self.photometric.iterations > 0:
            from mkdata.color import srgb_to_linear

            photo = (
                torch.from_numpy(srgb_to_linear(srgb8.astype(np.float32) / 255.0))
                .permute(2, 0, 1)
                .contiguous()
            )
            if self._prior is None:
                self._prior = flame_albedo_prior_for(
                    self.model, self.layout, self.photometric.uv_size
                )
            fit = refine_photometric(
                self.model,
                self.layout,
                fit,
                photo,
                target[:, :2],
                prior=self._prior,
                settings=self.photometric,
                layer=self._layer,
            )
        vertices = fit.vertices[self._vt2v].astype(np.float32)
        normals = (
            vertex_normals(
                torch.from_numpy(vertices).double(), torch.from_numpy(self.layout.triangles)
            )
            .float()
            .numpy()
        )
        rotation = rodrigues(torch.as_tensor(fit.pose[0])).numpy()
        flip = np.diag([1.0, -1.0, -1.0])
        pose = HeadPose(
            rotation=flip @ rotation,
            translation=np.array([*fit.translation, float(vertices[:, 2].mean())]),
            scale=fit.scale / 100.0,
        )
        box = (
            float(vertices[:, 0].min()),
            float(vertices[:, 1].min()),
            float(vertices[:, 0].max()),
            float(vertices[:, 1].max()),
        )
        return FaceGeometry(
            vertices=vertices,
            normals=normals,
            topology=LAYOUT_NAME,
            pose=pose,
            score=found.score,
            box=box,
            faces_found=found.faces_found,
            image_size=found.image_size,
            iris=None,
            backend=self.name,
            extra={
                "landmark_error_px": fit.landmark_error,
                "flame_shape": fit.shape.tolist()[:10],
                "mediapipe_box": list(found.box),
            },
        )


def flame_albedo_prior_for(model: FlameModel, layout, size: int):
    """FLAME's albedo prior at ``size`` for the photometric fit (None without AlbedoMM)."""
    from mkdata.uv.layout import rasterize_layout

    if model.albedo is None:
        return None
    return _albedo_prior(model, rasterize_layout(layout, size))


def flame_albedo_prior(raster, folder: str | Path):
    """AlbedoMM's FLAME albedo (diffuse and specular mean and PCA) as the coarse step's prior, at
    the raster's size (FLAME texture images: row 0 at v = 1, as mkdata's). None when the FLAME
    folder has no albedo model."""
    model, _ = cached_flame(flame_dir(folder))
    if model.albedo is None:
        return None
    return _albedo_prior(model, raster)


def _albedo_prior(model: FlameModel, raster):
    import torch.nn.functional as F

    from mkdata.priors import AlbedoPrior

    size = raster.size

    def chw(image):  # (N, N, 3[, K]) -> (K, 3, size, size)
        t = torch.as_tensor(np.asarray(image, np.float32))
        t = t[..., None] if t.ndim == 3 else t
        t = t.permute(3, 2, 0, 1)
        return F.interpolate(
            t, size=(size, size), mode="bilinear", align_corners=False, antialias=True
        )

    cover = raster.covered.float().cpu()
    a = model.albedo
    mean, basis = chw(a["mean"])[0] * cover, chw(a["basis"]) * cover
    spec_mean, spec_basis = chw(a["spec_mean"])[0] * cover, chw(a["spec_basis"]) * cover
    return AlbedoPrior(f"flame:{a['file']}", mean, basis, spec_mean, spec_basis).to(raster.device)
