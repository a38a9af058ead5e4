"""Textured-mesh export of a decomposed portrait (OBJ + MTL + PNG, or binary glTF) via trimesh.

The mesh is the detected face (the layout's triangles on the detected vertices), converted from
the image frame (pixels; x right, y down, z away) to a right-handed, y-up, metre-ish frame
(x right, y up, z towards the viewer; the face is scaled to about 0.15 units wide, as a head).
Textures: the chosen albedo variant as sRGB PNG (``albedo``: with makeup; ``bare``; ``makeup``:
the makeup blend over black), the refined normal map in *object space* (the same frame, mapped to
[0, 1]) and the specular map. glTF keeps the base colour texture; object-space normals have no
glTF slot, so the normal PNG is written beside the .glb.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mkdata.apps.portrait import DecomposedPortrait
from mkdata.color import linear_to_srgb
from mkdata.errors import ConfigError
from mkdata.io.files import write_bytes_atomic
from mkdata.io.images import write_png

VARIANTS = ("albedo", "bare", "makeup")


def _png(array: np.ndarray, srgb: bool = True):
    from PIL import Image

    a = np.clip(array, 0, 1)
    if srgb:
        a = linear_to_srgb(a)
    return Image.fromarray(np.round(a * 255).astype(np.uint8))


def mesh_frame(vertices_px: np.ndarray) -> np.ndarray:
    """Image-frame vertices (pixels) -> y-up, z-towards-viewer, face about 0.15 wide, centred."""
    v = np.asarray(vertices_px, np.float64).copy()
    v = v - v.mean(axis=0)
    width = np.ptp(v[:, 0]) or 1.0
    v *= 0.15 / width
    return np.stack([v[:, 0], -v[:, 1], -v[:, 2]], axis=1)


def export_mesh(
    portrait: DecomposedPortrait,
    output: str | Path,
    *,
    file_format: str | None = None,
    variant: str = "albedo",
) -> list[Path]:
    """Write the textured face; returns the files written."""
    import trimesh

    output = Path(output)
    named = output.suffix.lstrip(".").lower()
    if file_format and named in ("obj", "glb") and file_format.lower() != named:
        # an OBJ's text in a .glb (or the reverse) is a file no DCC tool opens
        raise ConfigError(f"--format {file_format} does not match the file's extension", output)
    file_format = (file_format or named).lower()
    if file_format not in ("obj", "glb"):
        if not file_format:
            raise ConfigError("name a .obj or .glb file, or give --format obj|glb", output)
        raise ConfigError(f"--format must be obj or glb, got {file_format!r}")
    if variant not in VARIANTS:
        raise ConfigError(f"--variant must be one of {', '.join(VARIANTS)}")
    layout = portrait.view.layout  # the mesh that was rendered (subdivided when the preset says so)
    vertices = mesh_frame(portrait.view.vertices.cpu().numpy())
    faces = np.asarray(layout.triangles)
    layer = {"albedo": "albedo", "bare": "bare", "makeup": "makeup_blend"}[variant]
    colour = portrait.layer(layer).permute(1, 2, 0).numpy()
    image = _png(colour)
    normal = portrait.layer("normal").permute(1, 2, 0).numpy()
    normal_obj = np.stack([normal[..., 0], -normal[..., 1], -normal[..., 2]], axis=2) * 0.5 + 0.5
    specular = np.repeat(portrait.layer("specular").permute(1, 2, 0).numpy(), 3, axis=2)
    output.parent.mkdir(parents=True, exist_ok=True)
    stem = output.with_suffix("")
    extra = {
        f"{stem}_normal_object.png": _png(normal_obj, srgb=False),
        f"{stem}_specular.png": _png(np.clip(specular * 4, 0, 1), srgb=False),
    }
    material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=(255, 255, 255, 255))
    if file_format == "glb":
        material = trimesh.visual.material.PBRMaterial(
            baseColorTexture=image, metallicFactor=0.0, roughnessFactor=0.6
        )
    mesh = trimesh.Trimesh(
        vertices=vertices,
        faces=faces,
        process=False,
        visual=trimesh.visual.TextureVisuals(
            uv=np.asarray(layout.uv, np.float64), material=material
        ),
    )
    written = [output]
    if file_format == "obj":
        export = mesh.export(
            file_type="obj", mtl_name=f"{stem.name}.mtl", include_texture=True, return_texture=True
        )
        text, textures = export if isinstance(export, tuple) else (export, {})
        write_bytes_atomic(output, text.encode())
        for name, data in textures.items():
            written.append(write_bytes_atomic(output.parent / name, data))
    else:
        write_bytes_atomic(output, mesh.export(file_type="glb"))
    for path, png in extra.items():
        written.append(write_png(png, path, compress_level=6))  # PIL's default level
    return written
