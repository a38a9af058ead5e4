"""Step 0 of every pipeline: portrait file -> face geometry, image mask and UV texture T_u."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mkdata.color import LINEAR_COLORSPACE
from mkdata.config import PipelineConfig, load_pipeline
from mkdata.geometry.face import FaceGeometry, GeometryBackend
from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
from mkdata.io.exr import write_exr
from mkdata.io.images import (
    DEFAULT_MAX_PIXELS,
    LoadedImage,
    load_image,
    load_label_map,
    save_png_srgb,
    to_hwc,
)
from mkdata.io.sheets import Panel, draw_wireframe, over_checker, photo_window, save_sheet
from mkdata.masks import load_label_order, mask_from_labels, mask_from_mesh
from mkdata.render.mesh_view import FaceView, face_view
from mkdata.render.unwrap import UVTexture, unwrap
from mkdata.uv.layout import UVLayout, UVRaster, load_layout, rasterize_layout


@dataclass(frozen=True)
class MaskSource:
    """Where the image mask came from: ``labels`` (a label map and its order) or ``mesh``."""

    kind: str
    path: str | None = None
    labels: str | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "path": self.path, "labels": self.labels}


@dataclass(frozen=True, eq=False)
class UnwrapResult:
    """Everything step 0 produces for one portrait.

    Attributes:
        image: the decoded portrait.
        geometry: the detected face.
        view: the face mesh rasterized in the image.
        raster: the UV layout rasterized at the configured size.
        mask: (H, W) float32 image mask (1 = face surface).
        mask_source: how the mask was made.
        texture: the unwrapped texture T_u and its visibility.
    """

    image: LoadedImage
    geometry: FaceGeometry
    view: FaceView
    raster: UVRaster
    mask: torch.Tensor
    mask_source: MaskSource
    texture: UVTexture

    @property
    def layout(self) -> UVLayout:
        return self.raster.layout

    def image_tensor(self) -> torch.Tensor:
        return torch.from_numpy(self.image.linear).permute(2, 0, 1).to(self.raster.device)


def image_mask(
    image: LoadedImage,
    view: FaceView,
    config: PipelineConfig,
    *,
    mask_path: str | Path | None = None,
    labels: str = "celebamask19",
    device="cpu",
) -> tuple[torch.Tensor, MaskSource]:
    """The face-surface mask of a portrait: from a label map when given, else from the mesh."""
    tensor = torch.from_numpy(image.linear).permute(2, 0, 1).to(device)
    if mask_path is not None:
        order = load_label_order(labels)
        label_map = load_label_map(mask_path)
        mask = torch.from_numpy(
            mask_from_labels(label_map, (image.height, image.width), order, source=str(mask_path))
        )
        source = MaskSource("labels", str(mask_path), order.name)
    else:
        mask = mask_from_mesh(tensor, view, config.mask)
        source = MaskSource("mesh")
    mask = mask.to(device)
    if image.alpha is not None:
        mask = mask * (torch.from_numpy(image.alpha).to(device) >= 0.5)
    return mask, source


def unwrap_portrait(
    path: str | Path,
    *,
    setup=None,
    config: PipelineConfig | None = None,
    detector: GeometryBackend | None = None,
    layout: UVLayout | None = None,
    raster: UVRaster | None = None,
    mask_path: str | Path | None = None,
    labels: str = "celebamask19",
    max_pixels: int = DEFAULT_MAX_PIXELS,
    device: str | torch.device = "cpu",
) -> UnwrapResult:
    """Load a portrait, detect its face and unwrap it into UV space.

    ``setup`` (a :class:`~mkdata.face_setup.FaceSetup`) gives the config, the layout and the
    geometry backend; without it ``config`` (default ``preview``), ``layout`` (default
    ``mp468-v1``) and ``detector`` (default MediaPipe FaceMesh) do. Pass ``detector`` and
    ``raster`` when processing many images so they are built once.

    Raises:
        MkdataError subclasses naming the file: unreadable image, no / small / cut face, bad mask.
    """
    if setup is not None:
        config, layout = setup.config, setup.layout
    config = config or load_pipeline("preview")
    layout = layout or load_layout()
    own_detector = detector is None
    if detector is None and setup is not None:
        detector = setup.detector()
    elif detector is None:
        detector = MediaPipeFaceMesh(
            canonical_vertices=layout.vertices,
            triangles=layout.triangles,
            min_face_px=config.detect.min_face_px,
            max_faces=config.detect.max_faces,
            max_outside=config.detect.max_outside,
        )
    try:
        image = load_image(path, max_pixels=max_pixels)
        geometry = detector.detect(image.srgb8, source=str(path))
    finally:
        if own_detector:
            detector.close()  # type: ignore[union-attr]
    return unwrap_loaded(
        image,
        geometry,
        config=config,
        layout=layout,
        raster=raster,
        mask_path=mask_path,
        labels=labels,
        device=device,
    )


def unwrap_loaded(
    image: LoadedImage,
    geometry: FaceGeometry,
    *,
    config: PipelineConfig,
    layout: UVLayout,
    raster: UVRaster | None = None,
    mask_path: str | Path | None = None,
    labels: str = "celebamask19",
    device: str | torch.device = "cpu",
) -> UnwrapResult:
    """Unwrap a decoded image whose face geometry is known (detected, or given by a scene)."""
    view = face_view(geometry, layout, subdivision=config.subdivision, device=device)
    if (
        raster is None
        or raster.size != config.uv_size
        or raster.layout.n_vertices != view.layout.n_vertices
    ):
        raster = rasterize_layout(view.layout, config.uv_size, device=device)
    mask, source = image_mask(
        image, view, config, mask_path=mask_path, labels=labels, device=device
    )
    tensor = torch.from_numpy(image.linear).permute(2, 0, 1).to(device)
    texture = unwrap(tensor, view, raster, mask=mask, settings=config.unwrap)
    if source.kind != "labels":
        # without a segmentation nothing vouches for the texels at the mesh silhouette (a slightly
        # wide mesh samples the background there): they are completed, not kept
        texture = dataclasses.replace(texture, sampled=None)
    return UnwrapResult(
        image=image,
        geometry=geometry,
        view=view,
        raster=raster,
        mask=mask,
        mask_source=source,
        texture=texture,
    )


def loaded_from_linear(linear: torch.Tensor | np.ndarray, name: str = "<synthetic>") -> LoadedImage:
    """Wrap an in-memory (3, H, W) or (H, W, 3) linear image as a :class:`LoadedImage`."""
    from mkdata.color import linear_to_srgb

    a = linear.detach().cpu().numpy() if isinstance(linear, torch.Tensor) else np.asarray(linear)
    if a.shape[0] == 3 and a.ndim == 3 and a.shape[-1] != 3:
        a = np.transpose(a, (1, 2, 0))
    a = np.clip(a.astype(np.float32), 0, 1)
    srgb8 = np.round(linear_to_srgb(a) * 255).astype(np.uint8)
    return LoadedImage(
        path=name,
        linear=np.ascontiguousarray(a),
        srgb8=srgb8,
        alpha=None,
        bit_depth=32,
        source_mode="linear",
        exif_orientation=1,
    )


def geometry_record(result: UnwrapResult) -> dict:
    """The content of ``geometry.json`` (schema ``schemas/geometry-v1.schema.json``)."""
    return {
        "schema": "geometry-v1",
        "image": result.image.path,
        "uv_layout": result.layout.name,
        **result.geometry.to_dict(),
        "mask": result.mask_source.to_dict(),
        "exif_orientation": result.image.exif_orientation,
        "colour_profile": result.image.colour_profile,
        "colorspace": LINEAR_COLORSPACE,
    }


def write_unwrap(result: UnwrapResult, outdir: str | Path) -> dict[str, Path]:
    """Write ``uv.exr``, ``uv.png`` (sRGB, alpha = visibility), ``sheet.png`` and
    ``geometry.json``."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    observed = to_hwc(result.texture.observed)
    visibility = to_hwc(result.texture.visibility)
    paths = {
        "uv.exr": write_exr(
            outdir / "uv.exr",
            {"observed": observed, "visibility": visibility},
            kind="uv",
            attributes={"mkdata:uv_layout": result.layout.name, "mkdata:source": result.image.path},
        ),
        "uv.png": outdir / "uv.png",
        "geometry.json": outdir / "geometry.json",
        "sheet.png": outdir / "sheet.png",
    }
    save_png_srgb(paths["uv.png"], observed, alpha=np.clip(visibility * 4, 0, 1))
    save_sheet(paths["sheet.png"], unwrap_panels(result))
    tmp = paths["geometry.json"].with_suffix(".json.tmp")
    tmp.write_text(json.dumps(geometry_record(result), indent=1))
    tmp.replace(paths["geometry.json"])
    return paths


def unwrap_panels(result: UnwrapResult) -> list[Panel]:
    """The pictures of step 0: the photo with the mesh, the image mask, T_u and its visibility."""
    image = result.image.linear
    mesh = draw_wireframe(image, result.view.vertices.cpu().numpy(), result.view.layout.triangles)
    mask = to_hwc(result.mask)
    tinted = image * (0.08 + 0.92 * mask[..., None])
    observed = to_hwc(result.texture.observed)
    visibility = to_hwc(result.texture.visibility)
    window = photo_window(result)
    return [
        Panel(mesh, "input + mesh", window=window),
        Panel(tinted, f"image mask ({result.mask_source.kind})", window=window),
        Panel(over_checker(observed, visibility > 0), "T_u observed"),
        Panel(visibility, "visibility", data=True),
    ]
