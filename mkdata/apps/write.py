"""Writing the results of the applications: EXR of the edited layers, the composite and a sheet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from mkdata.apps.portrait import DecomposedPortrait
from mkdata.color import to_uint8_srgb
from mkdata.io.exr import write_exr
from mkdata.io.images import write_png
from mkdata.io.sheets import Panel, over_checker, photo_window, save_sheet


def _hwc(t) -> np.ndarray:
    return t.detach().cpu().permute(1, 2, 0).numpy()


def save_edited_png(
    path: Path, portrait: DecomposedPortrait, image: np.ndarray, changed: np.ndarray | None
) -> Path:
    """Write an edited photo as sRGB PNG; the pixels the edit did not change keep the source's
    own 8-bit values (no decode-encode round trip)."""
    encoded = to_uint8_srgb(image)
    if changed is not None and portrait.image.bit_depth == 8:
        encoded = np.where(changed[..., None], encoded, portrait.image.srgb8)
    return write_png(Image.fromarray(encoded), path, compress_level=6)  # PIL's default level


def write_edit(
    portrait: DecomposedPortrait,
    result,
    output: str | Path,
    *,
    name: str,
    reference: DecomposedPortrait | None = None,
) -> dict[str, Path]:
    """``output/<name>.png`` (the photo with the edit), ``<name>.exr`` and ``<name>_sheet.png``."""
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    face = _hwc(portrait.raster.covered.float()[None])[..., 0]
    shading = getattr(result, "diffuse_shading", portrait.layer("diffuse_shading"))
    layers = {
        "albedo": _hwc(result.albedo),
        "bare": _hwc(portrait.layer("bare")),
        "makeup": _hwc(result.makeup),
        "alpha": _hwc(result.alpha),
        "makeup_blend": _hwc((1 - result.alpha) * result.makeup),
        "diffuse_shading": _hwc(shading),
        "specular": _hwc(portrait.layer("specular")),
        "normal": _hwc(portrait.layer("normal")),
        "reconstruction": _hwc(result.texture),
    }
    paths = {
        f"{name}.exr": write_exr(
            output / f"{name}.exr",
            layers,
            kind="materials",
            attributes={
                "mkdata:uv_layout": portrait.attributes.get("mkdata:uv_layout", ""),
                "mkdata:source": str(portrait.folder),
                "mkdata:application": name,
            },
        )
    }
    save_edited_png(
        output / f"{name}.png", portrait, result.image, getattr(result, "changed", None)
    )
    paths[f"{name}.png"] = output / f"{name}.png"
    window = photo_window(portrait)
    panels = [Panel(portrait.image.linear, "source", window=window)]
    if reference is not None:
        panels.append(Panel(reference.image.linear, "reference", window=photo_window(reference)))
    panels += [
        Panel(over_checker(_hwc(portrait.layer("albedo")), face), "albedo before"),
        Panel(over_checker(layers["albedo"], face), "albedo after"),
        Panel(layers["alpha"][..., 0], "alpha after", data=True),
        Panel(over_checker(layers["diffuse_shading"] * 0.5, face), "shading (x0.5)"),
        Panel(result.image, name, window=window),
    ]
    paths[f"{name}_sheet.png"] = save_sheet(output / f"{name}_sheet.png", panels)
    return paths


def write_sequence(
    portrait: DecomposedPortrait, frames: list[tuple[float, np.ndarray]], path: str | Path
) -> Path:
    window = photo_window(portrait)
    panels = [Panel(image, f"sigma = {sigma:.2f}", window=window) for sigma, image in frames]
    return save_sheet(path, panels)
