"""Evaluation against ground truth: synthetic portraits from real geometries, procedural bare skin,
random makeup looks, random SH lighting and light stage, through the whole pipeline.

Colour layers are compared after one gain per colour channel, fitted on the albedo and applied to
every colour layer of the image (and its inverse to the shading): the albedo / light-colour
ambiguity of a single image. Alpha and the light direction need no gain.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mkdata.errors import check_number
from mkdata.io.sheets import Panel, over_checker, save_sheet
from mkdata.metrics import rmse

LAYER_ERRORS = (
    "albedo_rmse",
    "bare_rmse",
    "makeup_blend_rmse",
    "alpha_mae",
    "diffuse_shading_rmse",
    "specular_rmse",
    "light_angle_deg",
    "rerender_rmse",
)


def default_geometry_sources(folder: Path | None = None, limit: int = 6) -> list[Path]:
    """The public-domain portraits (matplotlib's and scikit-image's), then the portraits of
    ``folder`` in name order, ``limit`` in all."""
    from mkdata.demo import demo_portraits

    paths = list(demo_portraits().values())
    if folder is not None:
        paths += portraits_in(folder)
    return paths[:limit]


def portraits_in(folder: Path) -> list[Path]:
    from mkdata.io.images import IMAGE_EXTENSIONS

    return sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS)


def _gain(estimate: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.bool()
    return (estimate * truth)[:, m].sum(1) / (estimate * estimate)[:, m].sum(1).clamp(min=1e-12)


@dataclass
class SceneCase:
    """One synthetic portrait: what went in and what came out."""

    name: str
    photo: torch.Tensor
    truth: dict
    found: dict
    skin: torch.Tensor
    errors: dict


class SceneMaker:
    """Detects each geometry once and makes made-up synthetic portraits from it."""

    def __init__(self, config, sources: list[Path]):
        from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
        from mkdata.io.images import load_image
        from mkdata.uv.layout import load_layout

        self.config = config
        self.layout = load_layout()
        detector = MediaPipeFaceMesh(
            canonical_vertices=self.layout.vertices, triangles=self.layout.triangles
        )
        self.faces = []
        try:
            for path in sources:
                image = load_image(path)
                try:
                    geometry = detector.detect(image.srgb8, source=str(path))
                except Exception:  # noqa: BLE001 - a source without a usable face is skipped
                    continue
                self.faces.append((path, torch.from_numpy(image.linear).permute(2, 0, 1), geometry))
        finally:
            detector.close()
        if not self.faces:
            from mkdata.errors import ConfigError

            raise ConfigError("no usable face among the geometry sources")

    def scene(
        self,
        index: int,
        seed: int,
        *,
        look_seed: int | None = None,
        light_seed: int | None = None,
        albedo=None,
        made=None,
    ):
        """(scene, made-up truth) for geometry ``index`` (cycled); ``made`` fixes the materials."""
        from mkdata.makeup.synthetic import apply_makeup, sample_spec
        from mkdata.render.mesh_view import face_view
        from mkdata.synthetic import make_scene, skin_albedo
        from mkdata.uv.layout import rasterize_layout

        path, photo, geometry = self.faces[index % len(self.faces)]
        if made is None:
            view = face_view(geometry, self.layout, subdivision=self.config.subdivision)
            raster = rasterize_layout(view.layout, self.config.uv_size)
            rng = np.random.default_rng(seed)
            bare = skin_albedo(raster, rng) if albedo is None else albedo
            made = apply_makeup(
                bare,
                sample_spec(np.random.default_rng(seed if look_seed is None else look_seed)),
                raster,
            )
        scene = make_scene(
            photo,
            geometry,
            self.layout,
            uv_size=self.config.uv_size,
            seed=seed if light_seed is None else light_seed,
            albedo=made.albedo,
            subdivision=self.config.subdivision,
        )
        return path, scene, made


def run_case(maker: SceneMaker, index: int, seed: int, extractor, **scene_args) -> SceneCase:
    """Run the pipeline on one synthetic portrait and measure every layer."""
    from mkdata.shading.sh import fit_directional_light
    from mkdata.steps.decompose import decompose
    from mkdata.steps.extract import extract_albedo
    from mkdata.steps.unwrap import loaded_from_linear, unwrap_loaded

    path, scene, made = maker.scene(index, seed, **scene_args)
    unwrapped = unwrap_loaded(
        loaded_from_linear(scene.image), scene.geometry, config=maker.config, layout=maker.layout
    )
    result = decompose(unwrapped, maker.config)
    got = extract_albedo(
        result.refined.albedo, unwrapped.raster, extractor, visibility=unwrapped.texture.visibility
    )
    raster = unwrapped.raster
    seen = (unwrapped.texture.visibility > 0.5) & raster.covered
    skin = seen & raster.masks["skin"]
    gain = _gain(result.refined.albedo, scene.truth.albedo, skin)[:, None, None]
    normals = unwrapped.texture.normal.permute(1, 2, 0)[seen][::8]
    fitted, _, _ = fit_directional_light(result.refined.sh, normals)
    angle = math.degrees(
        math.acos(float((fitted * scene.truth.light_direction).sum().clamp(-1, 1)))
    )
    found = {
        "albedo": result.refined.albedo * gain,
        "bare": got.bare * gain,
        "makeup_blend": got.makeup_blend * gain,
        "alpha": got.alpha,
        "diffuse_shading": result.refined.diffuse_shading / gain,
        "specular": result.refined.specular,
        "reconstruction": result.refined.reconstruction,
    }
    truth = {
        "albedo": scene.truth.albedo,
        "bare": made.bare,
        "makeup_blend": made.makeup_blend,
        "alpha": made.alpha,
        "diffuse_shading": scene.truth.diffuse_shading,
        "specular": scene.truth.specular.mean(0, keepdim=True),
        "reconstruction": scene.truth.texture,
    }
    errors = {
        "albedo_rmse": rmse(found["albedo"], truth["albedo"], skin),
        "bare_rmse": rmse(found["bare"], truth["bare"], skin),
        "makeup_blend_rmse": rmse(found["makeup_blend"], truth["makeup_blend"], skin),
        "alpha_mae": float((found["alpha"] - truth["alpha"])[0][skin].abs().mean()),
        "diffuse_shading_rmse": rmse(found["diffuse_shading"], truth["diffuse_shading"], skin),
        "specular_rmse": rmse(found["specular"], truth["specular"], skin),
        "light_angle_deg": angle,
        "rerender_rmse": rmse(found["reconstruction"], unwrapped.texture.observed, skin),
        "true_mean_makeup": float((1 - truth["alpha"][0])[skin].mean()),
        "found_mean_makeup": float((1 - found["alpha"][0])[skin].mean()),
    }
    return SceneCase(f"{path.stem}-seed{seed}", scene.image, truth, found, skin, errors)


def case_panels(case: SceneCase) -> list[Panel]:
    hwc = lambda t: t.detach().cpu().permute(1, 2, 0).numpy()  # noqa: E731
    face = case.skin.float().cpu().numpy()
    panels = [Panel(hwc(case.photo), case.name)]
    for layer in ("albedo", "bare", "makeup_blend"):
        panels.append(Panel(over_checker(hwc(case.truth[layer]), face), f"{layer} truth"))
        panels.append(
            Panel(over_checker(hwc(case.found[layer].clamp(0, 1)), face), f"{layer} found")
        )
    panels.append(Panel(hwc(case.truth["alpha"])[..., 0], "alpha truth", data=True))
    panels.append(Panel(hwc(case.found["alpha"])[..., 0], "alpha found", data=True))
    return panels


def summarise(rows: list[dict], keys) -> dict:
    out = {}
    for key in keys:
        values = [
            r[key]
            for r in rows
            if r.get(key) is not None and not (isinstance(r[key], float) and math.isnan(r[key]))
        ]
        if values:
            out[key] = {
                "median": statistics.median(values),
                "p90": float(np.percentile(values, 90)),
                "max": max(values),
                "n": len(values),
            }
    return out


def evaluate_synthetic(
    config,
    sources: list[Path],
    *,
    n: int = 12,
    seed: int = 0,
    extractor="prior",
    sheets: Path | None = None,
    progress=None,
) -> dict:
    """Per-layer errors of ``n`` (>= 1) synthetic portraits; sheets of every case in
    ``sheets``."""
    check_number("--n", n, at_least=1)
    from mkdata.steps.extract import load_extractor

    maker = SceneMaker(config, sources)
    ex = load_extractor(extractor)
    rows = []
    for i in range(n):
        case = run_case(maker, i, seed + i, ex)
        row = {"case": case.name, **case.errors}
        if sheets is not None:
            sheets.mkdir(parents=True, exist_ok=True)
            row["sheet"] = str(
                save_sheet(sheets / f"{case.name}.png", case_panels(case), height=128)
            )
        rows.append(row)
        if progress is not None:
            progress(i + 1, n, row)
    return {
        "kind": "synthetic",
        "pipeline": config.name,
        "extractor": str(extractor),
        "n": n,
        "seed": seed,
        "geometries": [str(p) for p, _, _ in maker.faces],
        "summary": summarise(rows, LAYER_ERRORS + ("true_mean_makeup", "found_mean_makeup")),
        "cases": rows,
        "rank_by": "albedo_rmse",
    }


def evaluate_relight(
    config,
    sources: list[Path],
    *,
    faces: int = 3,
    lightings: int = 3,
    seed: int = 0,
    extractor="prior",
    progress=None,
) -> dict:
    """Each synthetic face (fixed bare skin and makeup) under several lightings: the spread of the
    recovered albedo, bare skin and makeup blend (mutual RMSE after one gain per channel) and of
    alpha (mutual MAE). ``faces`` >= 1; ``lightings`` >= 2 (a spread needs two)."""
    check_number("--faces", faces, at_least=1)
    check_number("--lightings", lightings, at_least=2)
    from mkdata.metrics import rmse_after_gain
    from mkdata.steps.extract import load_extractor

    maker = SceneMaker(config, sources)
    ex = load_extractor(extractor)
    rows = []
    for f in range(faces):
        base_seed = seed + 1000 * (f + 1)
        _, _, made = maker.scene(f, base_seed)
        cases = [
            run_case(maker, f, base_seed, ex, made=made, light_seed=base_seed + 17 * (k + 1))
            for k in range(lightings)
        ]
        common = cases[0].skin
        for c in cases[1:]:
            common = common & c.skin
        spread = {}
        for layer in ("albedo", "bare", "makeup_blend"):
            spread[f"{layer}_mutual_rmse"] = statistics.median(
                rmse_after_gain(cases[i].found[layer], cases[j].found[layer], common)
                for i in range(lightings)
                for j in range(i + 1, lightings)
            )
        spread["alpha_mutual_mae"] = statistics.median(
            float((cases[i].found["alpha"] - cases[j].found["alpha"])[0][common].abs().mean())
            for i in range(lightings)
            for j in range(i + 1, lightings)
        )
        spread["light_angles_deg"] = [c.errors["light_angle_deg"] for c in cases]
        rows.append({"case": cases[0].name, **spread})
        if progress is not None:
            progress(f + 1, faces, rows[-1])
    keys = (
        "albedo_mutual_rmse",
        "bare_mutual_rmse",
        "makeup_blend_mutual_rmse",
        "alpha_mutual_mae",
    )
    return {
        "kind": "relight",
        "pipeline": config.name,
        "faces": faces,
        "lightings": lightings,
        "summary": summarise(rows, keys),
        "cases": rows,
    }
