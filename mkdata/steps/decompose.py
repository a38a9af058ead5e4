"""Steps 1-2 for one portrait: coarse materials, UV completion, refinement, and their outputs.

``decompose(unwrapped, config)`` runs the paper's Sec. 3.1-3.2 on a step-0 result and returns a
:class:`Decomposition`; ``write_decomposition`` writes ``materials.exr``, ``lighting.json``,
``metrics.json``, a PNG preview of every layer and ``sheet.png``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mkdata.color import LINEAR_COLORSPACE, linear_to_srgb
from mkdata.config import PipelineConfig
from mkdata.io.exr import write_exr
from mkdata.io.images import save_png_data, save_png_srgb, to_hwc
from mkdata.io.sheets import Panel, over_checker, photo_window, save_sheet
from mkdata.losses import VGGPerceptual
from mkdata.metrics import rmse, ssim, ssim_statistics
from mkdata.priors import AlbedoPrior, builtin_prior
from mkdata.render.render_back import render_back
from mkdata.shading.sh import dominant_direction, fit_directional_light
from mkdata.steps.coarse import CoarseMaterials, fit_coarse
from mkdata.steps.completion import Completer, Completion, load_completer
from mkdata.steps.refine import RefinedMaterials, refine
from mkdata.steps.unwrap import UnwrapResult


@dataclass(frozen=True, eq=False)
class Decomposition:
    """Everything steps 0-2 produce for one portrait."""

    unwrapped: UnwrapResult
    coarse: CoarseMaterials
    completion: Completion
    refined: RefinedMaterials
    seconds: dict = field(default_factory=dict)

    def metrics(self) -> dict:
        return decomposition_metrics(self)


def decompose(
    unwrapped: UnwrapResult,
    config: PipelineConfig,
    *,
    prior: AlbedoPrior | None = None,
    completer: Completer | None = None,
    perceptual: VGGPerceptual | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> Decomposition:
    """Run coarse fitting, completion and refinement on an unwrapped portrait.

    Args:
        unwrapped: step 0's result.
        config: the preset (its ``coarse`` and ``refine`` settings).
        prior: albedo prior (a :class:`~mkdata.face_setup.FaceSetup`'s, e.g. AlbedoMM's in
            FLAME's UV space); when None, the built-in regional prior.
        completer: UV completer; the preset's (``mirror``) when None.
        perceptual: VGG perceptual loss; the weight-free structural loss when None.
        progress: optional callable(stage, done, total).
    """
    raster = unwrapped.raster
    prior = prior or builtin_prior(raster)
    completer = completer or load_completer(config.completer)
    seconds = {}
    start = time.perf_counter()
    coarse = fit_coarse(
        unwrapped.texture,
        raster,
        prior.resized(raster.size).to(raster.device),
        config.coarse,
        progress=None
        if progress is None
        else (lambda i, loss: progress("coarse", i + 1, config.coarse.iterations)),
    )
    seconds["coarse"] = time.perf_counter() - start
    start = time.perf_counter()
    completion = completer.complete(
        unwrapped.texture.observed,
        unwrapped.texture.visibility,
        raster,
        coarse,
        sampled=unwrapped.texture.sampled,
    )
    seconds["completion"] = time.perf_counter() - start
    start = time.perf_counter()
    refined = refine(
        completion.texture,
        raster.covered,
        coarse,
        config.refine,
        perceptual=perceptual,
        progress=None
        if progress is None
        else (lambda done, total, loss: progress("refine", done, total)),
    )
    seconds["refine"] = time.perf_counter() - start
    return Decomposition(unwrapped, coarse, completion, refined, seconds)


def _srgb(x: torch.Tensor) -> torch.Tensor:
    return linear_to_srgb(x.clamp(0, 1))


def table1_metrics(result: Decomposition, extra: dict | None = None) -> dict:
    """The paper's Table 1 protocol: RMSE and SSIM between the portrait and its rendered
    reconstruction over the skin region of the image, on sRGB values in [0, 1].

    Rows: coarse without specular (R_c^d), coarse with specular (R_c), refined (R_f), and any
    ``extra`` textures (e.g. the final render from bare + makeup + shading + specular).
    The region: pixels of the image mask (face surface) fully inside the rendered face.
    """
    return table1_rows(table1_textures(result, extra), result.unwrapped)[0]


def table1_textures(result: Decomposition, extra: dict | None = None) -> dict:
    """The textures of the Table 1 rows (see :func:`table1_metrics`), name -> (3, N, N)."""
    return {
        "coarse_no_specular": result.coarse.diffuse,
        "coarse": result.coarse.reconstruction,
        "refined": result.refined.reconstruction,
        **(extra or {}),
    }


#: The most elements (channels x pixels) one render-back of :func:`table1_rows` stacks.
STACKED_ELEMENTS = 2**25


def table1_rows(textures: dict, unwrapped: UnwrapResult, *, keep: tuple = ()) -> tuple[dict, dict]:
    """Table 1 rows of several (3, N, N) linear textures (name -> texture), rendered over the
    portrait in one pass: their channels stacked into one texture, so the face's pixel lookup,
    soft edge and bleed are made once, and the portrait's sRGB values and SSIM statistics once.
    Each row is the one :func:`table1_row` gives for its texture alone, bit for bit (every step
    works on each channel by itself).

    Args:
        keep: the names whose composites are returned (the others are dropped as soon as they
            are scored: on a large photo each is a full-size map).

    Returns:
        (name -> {"rmse", "ssim", "pixels"}, name in ``keep`` -> (3, H, W) linear composite over
        the photo).
    """
    u = unwrapped
    if not textures:
        return {}, {}
    photo = u.image_tensor()
    names = list(textures)
    # as many textures per render-back as keep its full-size maps within STACKED_ELEMENTS (a
    # 40-megapixel photo renders one at a time)
    per_pass = max(1, STACKED_ELEMENTS // (3 * photo[0].numel()))
    rows, images, scoring = {}, {}, None
    for start in range(0, len(names), per_pass):
        chunk = names[start : start + per_pass]
        stacked = torch.cat([textures[name] for name in chunk], 0)
        rendered = render_back(stacked, u.view, photo.repeat(len(chunk), 1, 1))
        if scoring is None:
            # the scores need only the region's bounding box and the SSIM window's radius
            # around it (5 pixels of its 11-tap Gaussian): the same values as over the whole
            # photo, at a fraction of the cost on a large one
            region = (rendered.alpha >= 1.0) & (u.mask > 0.5)
            crop = (slice(None), *_region_box(region, margin=5))
            b = _srgb(photo[crop])[None]
            scoring = (crop, region[crop[1:]], b, ssim_statistics(b))
        crop, region, b, b_stats = scoring
        for name, image in zip(chunk, rendered.image.split(3, 0)):
            a = _srgb(image[crop])[None]
            rows[name] = {
                "rmse": rmse(a, b, region),
                "ssim": ssim(a, b, region, b_stats=b_stats),
                "pixels": int(region.sum()),
            }
            if name in keep:
                images[name] = image
        del rendered
    return rows, images


def _region_box(region: torch.Tensor, margin: int) -> tuple[slice, slice]:
    """(rows, columns) of the bounding box of (H, W) bool ``region`` grown by ``margin`` pixels
    (clipped to the image); the whole image when the region is empty."""
    rows, cols = torch.nonzero(region.any(1)), torch.nonzero(region.any(0))
    if len(rows) == 0:
        return slice(None), slice(None)
    h, w = region.shape
    return (
        slice(max(0, int(rows[0]) - margin), min(h, int(rows[-1]) + margin + 1)),
        slice(max(0, int(cols[0]) - margin), min(w, int(cols[-1]) + margin + 1)),
    )


def table1_row(texture: torch.Tensor, unwrapped: UnwrapResult) -> dict:
    """One Table 1 row: the (3, N, N) linear ``texture`` rendered over the portrait; RMSE and SSIM
    against the portrait over the skin region of the image, on sRGB values in [0, 1]."""
    return table1_rows({"texture": texture}, unwrapped)[0]["texture"]


def decomposition_metrics(
    result: Decomposition, extra_renders: dict | None = None, *, table1: dict | None = None
) -> dict:
    """UV errors, the Table 1 rows (plus ``extra_renders``, name -> texture), losses, timings.

    ``table1``: the rows when already computed (:func:`table1_rows` of :func:`table1_textures`);
    ``extra_renders`` is then not used."""
    u, r, c = result.unwrapped, result.refined, result.coarse
    observed = (u.texture.visibility > 0.5) & u.raster.covered
    skin = observed & u.raster.masks["skin_only"]
    return {
        "uv": {
            "refined_vs_completed_rmse_face": rmse(
                r.reconstruction, result.completion.texture, u.raster.covered
            ),
            "refined_vs_observed_rmse": rmse(r.reconstruction, u.texture.observed, observed),
            "refined_vs_observed_rmse_skin": rmse(r.reconstruction, u.texture.observed, skin),
            "coarse_vs_observed_rmse": rmse(c.reconstruction, u.texture.observed, observed),
            "observed_fraction": float(observed.float().sum() / u.raster.covered.float().sum()),
            "filled_fraction": float(
                result.completion.filled.float().sum() / u.raster.covered.float().sum()
            ),
        },
        "image_table1_srgb": table1
        if table1 is not None
        else table1_metrics(result, extra_renders),
        "losses": {"coarse": c.loss, "refine": r.loss, "refine_terms": r.terms},
        "perceptual_loss": r.perceptual,
        "completer": result.completion.method,
        "seconds": result.seconds,
    }


def observed_normals(result: Decomposition, limit: int = 4096) -> torch.Tensor:
    """(M, 3) normals of the well-observed face texels (visibility > 0.5), at most ``limit``
    (a regular stride, so the result is deterministic)."""
    u = result.unwrapped
    sel = (u.texture.visibility > 0.5) & u.raster.covered
    normals = u.texture.normal.permute(1, 2, 0)[sel]
    stride = max(1, len(normals) // limit)
    return normals[::stride]


def lighting_record(result: Decomposition) -> dict:
    c, r = result.coarse, result.refined
    normals = observed_normals(result)
    return {
        "schema": "lighting-v1",
        "frame": "image: x right, y down, z away from the camera",
        "sh_basis": "mkdata.shading.sh (Lambertian-convolved real SH, l <= 2, order 1, x, y, z, "
        "xy, yz, 3z^2-1, xz, x^2-y^2)",
        "sh_coarse": c.sh.tolist(),
        "sh_refined": r.sh.tolist(),
        # the distant light that best explains the shading on the observed normals (the l = 1
        # band alone is not identified on a face: see mkdata.shading.sh.fit_directional_light)
        "light_direction_coarse": fit_directional_light(c.sh, normals)[0].tolist(),
        "light_direction_refined": fit_directional_light(r.sh, normals)[0].tolist(),
        "sh_band1_direction_refined": dominant_direction(r.sh[None])[0].tolist(),
        "light_stage": c.light_stage.to_dict(),
        "skin_gain": c.skin_gain.tolist(),
        "skin_bias": c.skin_bias.tolist(),
        "colorspace": LINEAR_COLORSPACE,
    }


def material_layers(result: Decomposition) -> dict[str, np.ndarray]:
    u, c, comp, r = result.unwrapped, result.coarse, result.completion, result.refined
    return {
        "observed": to_hwc(u.texture.observed),
        "visibility": to_hwc(u.texture.visibility),
        "completed": to_hwc(comp.texture),
        "filled": to_hwc(comp.filled.float()),
        "albedo_coarse": to_hwc(c.albedo),
        "albedo": to_hwc(r.albedo),
        "normal": to_hwc(r.normal),
        "diffuse_shading": to_hwc(r.diffuse_shading),
        "specular": to_hwc(r.specular[0]),
        "reconstruction": to_hwc(r.reconstruction),
        "specular_coarse": to_hwc(c.specular),
        "diffuse_shading_coarse": to_hwc(c.diffuse_shading),
    }


def json_safe(value):
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_previews(folder: str | Path, layers: dict[str, np.ndarray]) -> dict[str, Path]:
    """One PNG per layer in ``folder``: sRGB for colours, raw data for normals, masks and alpha."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, values in layers.items():
        path = folder / f"{name}.png"
        if name == "normal":
            save_png_data(path, values * 0.5 + 0.5)
        elif name in ("visibility", "filled", "alpha"):
            save_png_data(path, values[..., 0])
        else:
            save_png_srgb(path, values[..., 0] if values.shape[-1] == 1 else values)
        paths[f"previews/{name}.png"] = path
    return paths


def write_decomposition(
    result: Decomposition,
    outdir: str | Path,
    *,
    config: PipelineConfig,
    extra_layers: dict[str, np.ndarray] | None = None,
    attributes: dict | None = None,
) -> dict[str, Path]:
    """Write materials.exr (with ``extra_layers``, e.g. the makeup ones), lighting.json,
    metrics.json, previews/ and sheet.png."""
    outdir = Path(outdir)
    layers = {**material_layers(result), **(extra_layers or {})}
    paths = {
        "materials.exr": write_exr(
            outdir / "materials.exr",
            layers,
            kind="materials",
            attributes={
                "mkdata:uv_layout": result.unwrapped.layout.name,
                "mkdata:source": result.unwrapped.image.path,
                "mkdata:pipeline": config.name,
                "mkdata:config_hash": config.config_hash,
                **(attributes or {}),
            },
        )
    }
    write_previews(outdir / "previews", layers)
    # the sheet's render of R_f over the photo is the Table 1 row "refined"'s composite
    table1, images = table1_rows(table1_textures(result), result.unwrapped, keep=("refined",))
    metrics = {
        "pipeline": config.name,
        "config_hash": config.config_hash,
        **decomposition_metrics(result, table1=table1),
    }
    from mkdata.steps.unwrap import geometry_record

    geometry = {**geometry_record(result.unwrapped), "subdivision": config.subdivision}
    for name, record in (
        ("lighting.json", lighting_record(result)),
        ("metrics.json", json_safe(metrics)),
        ("geometry.json", geometry),
    ):
        tmp = outdir / f".{name}.tmp"
        tmp.write_text(json.dumps(record, indent=1))
        tmp.replace(outdir / name)
        paths[name] = outdir / name
    paths["sheet.png"] = save_sheet(
        outdir / "sheet.png", decomposition_panels(result, render=images["refined"]), columns=5
    )
    paths["previews/"] = outdir / "previews"
    return paths


def decomposition_panels(result: Decomposition, render: torch.Tensor | None = None) -> list[Panel]:
    """The panels of ``sheet.png``; ``render``: R_f over the photo when already rendered."""
    u, c, comp, r = result.unwrapped, result.coarse, result.completion, result.refined
    face = to_hwc(u.raster.covered.float())
    window = photo_window(u)
    if render is None:
        render = render_back(r.reconstruction, u.view, u.image_tensor()).image
    return [
        Panel(u.image.linear, "input", window=window),
        Panel(
            over_checker(to_hwc(u.texture.observed), to_hwc(u.texture.visibility) > 0),
            "T_u observed",
        ),
        Panel(over_checker(to_hwc(comp.texture), face), "T_f completed"),
        Panel(to_hwc(comp.filled.float()), "filled", data=True),
        Panel(over_checker(to_hwc(c.albedo), face), "D_c coarse albedo"),
        Panel(over_checker(to_hwc(r.albedo), face), "D_f albedo"),
        Panel(to_hwc(r.normal) * 0.5 + 0.5, "N_f normal", data=True),
        Panel(over_checker(to_hwc(r.diffuse_shading) * 0.5, face), "D^S shading (x0.5)"),
        Panel(
            over_checker(np.repeat(to_hwc(r.specular), 3, axis=2) * 4, face), "R_f^s specular (x4)"
        ),
        Panel(to_hwc(render), "R_f over the photo", window=window),
    ]
