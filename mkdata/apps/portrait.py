"""A decomposed portrait loaded back from the folder of ``mkdata run`` / ``decompose`` +
``extract``:
its UV layers, its photo and face geometry, so that edited textures render over the photo."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mkdata.errors import ConfigError, SchemaError
from mkdata.geometry.face import FaceGeometry
from mkdata.io.exr import read_exr
from mkdata.io.images import LoadedImage, load_image
from mkdata.render.mesh_view import FaceView, face_view
from mkdata.render.render_back import render_back
from mkdata.uv.layout import UVRaster, load_layout, rasterize_layout

MAKEUP_LAYERS = ("bare", "makeup", "alpha", "makeup_blend")


@dataclass(frozen=True, eq=False)
class DecomposedPortrait:
    """Attributes:
    folder: where it was read from.
    layers: name -> (C, N, N) float32 tensor (every layer of materials.exr).
    attributes: the EXR header's mkdata attributes.
    image: the portrait.
    geometry: its face.
    view: the face mesh in the image.
    raster: the UV layout at the texture size.
    lighting: lighting.json.
    """

    folder: Path
    layers: dict
    attributes: dict
    image: LoadedImage
    geometry: FaceGeometry
    view: FaceView
    raster: UVRaster
    lighting: dict

    def layer(self, name: str) -> torch.Tensor:
        if name not in self.layers:
            raise SchemaError(
                f"materials.exr has no {name!r} layer (run mkdata run, or mkdata extract)",
                self.folder / "materials.exr",
            )
        return self.layers[name]

    def photo(self) -> torch.Tensor:
        return torch.from_numpy(self.image.linear).permute(2, 0, 1).contiguous()

    def render(self, texture: torch.Tensor) -> np.ndarray:
        """(H, W, 3) linear photo with ``texture`` rendered over the face."""
        out = render_back(texture.clamp(0, 1), self.view, self.photo()).image
        return out.permute(1, 2, 0).numpy()

    def composite(
        self, edited: torch.Tensor, original: torch.Tensor, mode: str = "auto"
    ) -> tuple[np.ndarray, np.ndarray]:
        """The photo with the change from texture ``original`` to ``edited`` applied
        (:func:`~mkdata.render.composite.composite_edit`): the (H, W, 3) linear image and the
        (H, W) bool mask of the pixels that differ from the photo."""
        return self.composite_steps([(edited, original, mode)])

    def composite_steps(self, steps: list) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`composite` of several changes, one after the other
        (:func:`~mkdata.render.composite.composite_steps`)."""
        from mkdata.render.composite import composite_steps

        result = composite_steps(self.photo(), steps, self.view)
        return result.image.permute(1, 2, 0).numpy(), result.changed.numpy()


def _read_record(path: Path) -> dict:
    """A JSON object of a run folder, or a one-line ``SchemaError`` naming the file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise SchemaError(f"not readable JSON ({exc})", path) from None
    if not isinstance(data, dict):
        raise SchemaError(f"not a JSON object (a {type(data).__name__})", path)
    return data


def _face_geometry(record: dict, path: Path, layout) -> FaceGeometry:
    """The face of ``geometry.json``: its fields present, vertices and normals (V, 3), finite and
    at least as many as ``layout`` has, ``subdivision`` 0-3."""
    try:
        geometry = FaceGeometry.from_dict(record)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        reason = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise SchemaError(f"not a face record of mkdata ({reason})", path) from None
    v, n = geometry.vertices, geometry.normals
    if v.ndim != 2 or v.shape[1] != 3 or n.shape != v.shape:
        raise SchemaError(
            f"vertices and normals must be (V, 3) alike, got {v.shape} and {n.shape}", path
        )
    if not (np.isfinite(v).all() and np.isfinite(n).all()):
        raise SchemaError("vertices or normals hold NaN or infinite values", path)
    if len(v) < layout.n_vertices:
        raise SchemaError(
            f"{len(v)} vertices, where the UV layout {layout.name} has {layout.n_vertices}", path
        )
    if record.get("subdivision", 0) not in (0, 1, 2, 3):
        raise SchemaError(f"subdivision must be 0-3, got {record['subdivision']!r}", path)
    return geometry


def sample_version_folder(folder: Path) -> Path:
    """A dataset's sample folder (``DATASET/samples/ID``) holds its build in a version folder
    (``DATASET/samples/ID/BUILD-HASH``): that folder when it is the one there; ``folder`` itself
    otherwise (a run folder, or one the caller then refuses)."""
    if (folder / "materials.exr").is_file() or not folder.is_dir():
        return folder
    versions = sorted(p.parent for p in folder.glob("*/materials.exr"))
    if len(versions) == 1:
        return versions[0]
    if len(versions) > 1:
        raise SchemaError(
            f"{len(versions)} builds of this sample here ({', '.join(v.name for v in versions)}):"
            " give one of their folders",
            folder,
        )
    return folder


def load_portrait(folder: str | Path, *, require_makeup: bool = True) -> DecomposedPortrait:
    """Read a folder written by ``mkdata run`` (or ``decompose`` then ``extract``)."""
    folder = sample_version_folder(Path(folder))
    exr_path = folder / "materials.exr"
    if not exr_path.is_file():
        raise SchemaError("no materials.exr here (give an image or a folder of mkdata run)", folder)
    exr = read_exr(exr_path)
    if require_makeup:
        missing = [n for n in MAKEUP_LAYERS if n not in exr.layers]
        if missing:
            raise SchemaError(
                f"materials.exr lacks the makeup layers {missing}: run mkdata extract on it",
                exr_path,
            )
    for name, values in exr.layers.items():
        if not np.isfinite(values).all():
            raise SchemaError(f"layer {name!r} holds NaN or infinite values", exr_path)
    geometry_path = folder / "geometry.json"
    if not geometry_path.is_file():
        raise SchemaError("no geometry.json here (written by mkdata run / decompose)", folder)
    record = _read_record(geometry_path)
    layout = load_layout(exr.attributes.get("mkdata:uv_layout", "mp468-v1"))
    geometry = _face_geometry(record, geometry_path, layout)
    lighting_path = folder / "lighting.json"
    lighting = _read_record(lighting_path) if lighting_path.is_file() else {}
    # the folder's own files are checked; then the photo is read
    source = exr.attributes.get("mkdata:source")
    recorded = record.get("image")
    if (
        recorded
        and source
        and Path(recorded).is_absolute()  # folders written before recorded relative paths
        and Path(source).is_absolute()
        and Path(recorded).resolve() != Path(source).resolve()
    ):
        raise SchemaError(
            f"geometry.json is of {recorded}, materials.exr of {source}: the folder mixes "
            "two photos' results (run mkdata run into a folder of its own)",
            folder,
        )
    image_path = Path(record.get("image") or source or "")
    if not image_path.is_file():
        where = (
            ""
            if image_path.is_absolute()
            else " (a relative path, as folders written before mkdata recorded absolute ones "
            "have: it is read from the directory mkdata runs in)"
        )
        raise ConfigError(f"the portrait {image_path} of this folder is gone{where}", folder)
    image = load_image(image_path)
    layers = {
        k: torch.from_numpy(np.ascontiguousarray(v.transpose(2, 0, 1)))
        for k, v in exr.layers.items()
    }
    size = next(iter(layers.values())).shape[-1]
    view = face_view(geometry, layout, subdivision=record.get("subdivision", 0))
    raster = rasterize_layout(view.layout, size)
    return DecomposedPortrait(
        folder, layers, dict(exr.attributes), image, geometry, view, raster, lighting
    )


def ensure_decomposed(
    path: str | Path, workdir: Path, *, pipeline: str = "preview", extractor: str = "prior"
) -> DecomposedPortrait:
    """``path`` is a folder of mkdata run, or an image that is run into ``workdir`` first."""
    path = Path(path)
    if path.is_dir():
        return load_portrait(path)
    from mkdata.config import load_pipeline
    from mkdata.pipeline import run_portrait, write_run

    config = load_pipeline(pipeline)
    write_run(
        run_portrait(path, config=config, extractor=extractor),
        workdir,
        config=config,
        extractor=extractor,
    )
    return load_portrait(workdir)
