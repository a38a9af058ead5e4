"""Writing ``mkdata reconstruct`` results: textures, the makeup code, renders and the comparison."""

from __future__ import annotations

import json
from pathlib import Path

from mkdata.io.exr import write_exr
from mkdata.io.images import save_png_srgb, to_hwc
from mkdata.io.sheets import Panel, over_checker, photo_window, save_sheet
from mkdata.render.render_back import render_back


def write_reconstruction(
    unwrapped, with_model, without, output: str | Path, *, model, model_path
) -> tuple[dict, dict]:
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    photo = unwrapped.image_tensor()
    face = to_hwc(unwrapped.raster.covered.float())  # (N, N)
    layers = {
        "observed": to_hwc(unwrapped.texture.observed),
        "visibility": to_hwc(unwrapped.texture.visibility),
        "albedo": to_hwc(with_model.albedo),
        "albedo_coarse": to_hwc(without.albedo),
        "bare": to_hwc(with_model.bare),
        "diffuse_shading": to_hwc(with_model.diffuse_shading),
        "specular": to_hwc(with_model.specular.mean(0, keepdim=True)),
        "reconstruction": to_hwc(with_model.reconstruction),
    }
    if with_model.makeup_texture is not None:
        texture = with_model.makeup_texture
        layers["makeup_blend"] = to_hwc(texture[:3] if model.kind == "alpha" else texture)
        if model.kind == "alpha":
            layers["alpha"] = to_hwc(1 - texture[3:4].clamp(0, 1))
    paths = {
        "materials.exr": write_exr(
            output / "materials.exr",
            layers,
            kind="materials",
            attributes={
                "mkdata:uv_layout": unwrapped.layout.name,
                "mkdata:source": unwrapped.image.path,
                "mkdata:makeup_model": str(model_path),
            },
        )
    }
    renders = {}
    for tag, fit in (("with_model", with_model), ("without_model", without)):
        image = to_hwc(render_back(fit.reconstruction.clamp(0, 1), unwrapped.view, photo).image)
        save_png_srgb(output / f"render_{tag}.png", image)
        paths[f"render_{tag}.png"] = output / f"render_{tag}.png"
        renders[tag] = image
    comparison = {
        region: {
            "with_model": with_model.region_errors[region],
            "without_model": without.region_errors[region],
        }
        for region in with_model.region_errors
    }
    record = {
        "model": str(model_path),
        "kind": model.kind,
        "makeup_code": with_model.codes.tolist(),
        "albedo_coefficients": with_model.albedo_coefficients.tolist(),
        "sh": with_model.sh.tolist(),
        "loss": {"with_model": with_model.loss, "without_model": without.loss},
        "photometric_error_by_region": comparison,
        "colorspace": "lin_srgb",
        "note": "mean |R - T_u| (linear RGB) over the texels the photo shows",
    }
    (output / "code.json").write_text(json.dumps(record, indent=1))
    paths["code.json"] = output / "code.json"
    err = lambda tag: (
        f"lips {comparison['lips'][tag]:.3f} eyes {comparison['eye_surrounds'][tag]:.3f}"
    )  # noqa: E731
    window = photo_window(unwrapped)
    panels = [
        Panel(unwrapped.image.linear, "input", window=window),
        Panel(
            over_checker(layers["observed"], layers["visibility"].reshape(face.shape[:2]) > 0),
            "T_u",
        ),
        Panel(over_checker(layers["albedo_coarse"], face), "albedo, no makeup model"),
        Panel(renders["without_model"], f"render: {err('without_model')}", window=window),
        Panel(over_checker(layers["albedo"], face), "albedo D + D^m"),
        Panel(renders["with_model"], f"render: {err('with_model')}", window=window),
    ]
    paths["sheet.png"] = save_sheet(output / "sheet.png", panels)
    return paths, comparison


def sample_layers(model, texture, albedo) -> dict:
    """The materials EXR layers of one drawn sample: the made-up ``albedo`` D' and, by kind, the
    model's texture as ``makeup_blend`` ((1 - A) M), ``alpha`` A and ``makeup`` M. Arrays are
    (C, N, N); layers (N, N, C)."""
    import numpy as np

    layers = {"albedo": albedo.transpose(1, 2, 0)}
    if model.kind == "residual":
        layers["makeup_blend"] = texture.transpose(1, 2, 0)
    elif model.kind == "alpha":
        coverage = np.clip(texture[3:4], 0, 1)
        layers["makeup_blend"] = texture[:3].transpose(1, 2, 0)
        layers["alpha"] = (1 - coverage).transpose(1, 2, 0)
        layers["makeup"] = np.clip(texture[:3] / np.clip(texture[3:4], 1e-4, 1), 0, 1).transpose(
            1, 2, 0
        )
    return layers


def write_samples(
    model,
    output: str | Path,
    *,
    n: int = 16,
    seed: int = 0,
    scale: float = 1.0,
    model_name: str = "",
) -> dict[str, Path]:
    """``mkdata model sample``: ``n`` textures drawn from ``model`` (codes ~ N(0, scale^2) per
    component), one materials EXR each (``sample_000.exr``, ...), the samples' sheet and the
    sheet of the first components at -2..2 standard deviations."""
    from mkdata.model.sheets import save_components_sheet, save_samples_sheet

    output = Path(output)
    textures = model.sample(n, random_state=seed, scale=scale)
    albedos = model.made_up(textures)
    output.mkdir(parents=True, exist_ok=True)
    paths = {}
    for i, (texture, albedo) in enumerate(zip(textures, albedos)):
        paths[f"sample_{i:03d}.exr"] = write_exr(
            output / f"sample_{i:03d}.exr",
            sample_layers(model, texture, albedo),
            kind="materials",
            attributes={
                "mkdata:uv_layout": model.meta.get("uv_layout", ""),
                "mkdata:model": model_name,
            },
        )
    paths["samples.png"] = save_samples_sheet(model, textures, output / "samples.png")
    paths["components.png"] = save_components_sheet(model, output / "components.png")
    return paths
