"""``mkdata eval removal``: makeup painted on bare portraits in image space, then removed.

The protocol (issue H): for every bare portrait of a folder, paint a look in the photo itself,

    I' = (1 - o) (.) I + o (.) S M,

linear RGB, with S the photo's own shading (a smooth luminance field of its skin, 1 at the median
skin pixel), M the product's colour and o its opacity map; lipstick, eyeshadow and blush, each from
the documented ranges of :data:`~mkdata.evaluation.face_paint.PRODUCTS`. Where the products go
comes from the MediaPipe landmarks of the bare photo (:mod:`mkdata.evaluation.face_paint`: lip,
eyelid, brow and cheek contours as image polygons), never from mkdata's UV region layout or its UV
makeup generator. Then the real command path runs on the
painted photo: ``mkdata run`` (unwrap, decompose, extract) and ``mkdata edit --sigma 1`` (remove
all makeup), and the edited PNG is scored against the unpainted photo, beside the do-nothing
baseline (the painted photo itself):

- RMSE over the painted pixels (o > 0.02) and over the face (inside the face oval);
- per product, the extracted opacity 1 - A rendered into the image against the painted o: mean
  absolute error over that product's pixels and recall, sum min(o_found, o) / sum o;
- false makeup: mean 1 - A over the UV skin of the unpainted photo run through ``mkdata run``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mkdata.errors import check_number
from mkdata.evaluation.face_paint import (
    PRODUCTS,
    FaceRegions,
    PaintedLook,
    face_regions,
    hash_name,
    paint_look,
    photo_shading,
    sample_look,
)
from mkdata.io.files import check_not_above, mark_cases_folder, portrait_files
from mkdata.io.images import IMAGE_EXTENSIONS

#: the regions the per-product scores are reported under
PRODUCT_REGION = {"lipstick": "lips", "eyeshadow": "eyes", "blush": "cheeks"}
PAINTED = 0.02  # opacity above which a pixel counts as painted


def _rmse(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    sel = mask > 0.5 if mask.dtype != bool else mask
    return float(np.sqrt(((a[sel] - b[sel]) ** 2).mean())) if sel.any() else float("nan")


def _read_linear(path: Path) -> np.ndarray:
    """A written PNG as the user gets it, decoded to linear RGB."""
    from mkdata.io.images import load_image

    return load_image(path).linear


def score_removal(
    bare: np.ndarray,
    painted: np.ndarray,
    edited: np.ndarray,
    opacities: dict,
    found: np.ndarray,
    face: np.ndarray,
) -> dict:
    """The scores of one case (see the module docstring); ``found`` is 1 - A in the image."""
    total = np.zeros_like(face)
    for o in opacities.values():
        total = np.maximum(total, o)
    painted_px = (total > PAINTED).astype(np.float32)
    row = {
        "painted_rmse_nothing": _rmse(painted, bare, painted_px),
        "painted_rmse": _rmse(edited, bare, painted_px),
        "face_rmse_nothing": _rmse(painted, bare, face),
        "face_rmse": _rmse(edited, bare, face),
    }
    row["painted_rmse_ratio"] = row["painted_rmse"] / max(row["painted_rmse_nothing"], 1e-9)
    row["face_rmse_ratio"] = row["face_rmse"] / max(row["face_rmse_nothing"], 1e-9)
    for name, o in opacities.items():
        region = PRODUCT_REGION[name]
        sel = o > PAINTED
        if not sel.any():
            continue
        row[f"{region}_rmse_nothing"] = _rmse(painted, bare, sel)
        row[f"{region}_rmse"] = _rmse(edited, bare, sel)
        row[f"{region}_opacity_mae"] = float(np.abs(found[sel] - o[sel]).mean())
        row[f"{region}_recall"] = float(np.minimum(found[sel], o[sel]).sum() / o[sel].sum())
    sel = total > PAINTED
    row["opacity_mae"] = (
        float(np.abs(found[sel] - total[sel]).mean()) if sel.any() else float("nan")
    )
    return row


SUMMARY_KEYS = (
    "painted_rmse_ratio",
    "face_rmse_ratio",
    "painted_rmse",
    "painted_rmse_nothing",
    "face_rmse",
    "face_rmse_nothing",
    "lips_rmse",
    "lips_rmse_nothing",
    "eyes_rmse",
    "eyes_rmse_nothing",
    "cheeks_rmse",
    "cheeks_rmse_nothing",
    "lips_recall",
    "eyes_recall",
    "cheeks_recall",
    "lips_opacity_mae",
    "eyes_opacity_mae",
    "cheeks_opacity_mae",
    "opacity_mae",
    "false_makeup",
)
#: issue H's targets (medians; false makeup on every face)
TARGETS = {
    "painted_rmse_ratio": ("<=", 0.4),
    "face_rmse_ratio": ("<=", 0.6),
    "lips_recall": (">=", 0.7),
    "eyes_recall": (">=", 0.5),
    "cheeks_recall": (">=", 0.5),
    "opacity_mae": ("<=", 0.10),
    "false_makeup": ("max <=", 0.02),
}


def bare_portraits(folder: Path) -> list[Path]:
    """The portraits of a folder: ``images/non-makeup/`` of an MT / LADN / wild-sample layout when
    there is one (the faces known to be bare), else every image file below ``folder``, but for
    hidden ones and mkdata's own outputs (:func:`~mkdata.io.files.portrait_files`)."""
    labelled = folder / "images" / "non-makeup"
    root = labelled if labelled.is_dir() else folder
    # not the PNGs of an evaluation's cases, a run folder or a dataset kept inside the folder
    return portrait_files(root, IMAGE_EXTENSIONS)


def checked_bare_portraits(folder: Path) -> list[Path]:
    """:func:`bare_portraits` of a folder the user named; a one-line error when it is not a
    folder or holds no portraits."""
    from mkdata.errors import MkdataError

    if not folder.is_dir():
        raise MkdataError("not a folder", folder)
    paths = bare_portraits(folder)
    if not paths:
        raise MkdataError("no portraits in this folder", folder)
    return paths


def evaluate_removal(
    folder: Path,
    work: Path,
    *,
    config,
    extractor: str = "prior",
    composite: str = "auto",
    looks: int = 1,
    seed: int = 0,
    limit: int | None = None,
    false_makeup: bool = True,
    device: str = "cpu",
    progress=None,
) -> dict:
    """Run the protocol on the bare portraits of ``folder``; every intermediate file is kept in
    ``work`` (painted photos, the run folders, the edits, a sheet per case). A second evaluation
    into the same ``work`` with the same preset reuses the decompositions and re-extracts only."""
    from mkdata.apps.edit import edit_makeup
    from mkdata.apps.write import write_edit
    from mkdata.errors import MkdataError
    from mkdata.evaluation.synthetic import summarise
    from mkdata.render.render_back import texture_at_pixels

    check_number("--looks", looks, at_least=1)
    check_number("--limit", limit, at_least=1)
    check_not_above(work, folder, "the cases folder (--work)")
    paths = bare_portraits(folder)[:limit]
    work.mkdir(parents=True, exist_ok=True)
    mark_cases_folder(work, {"made_by": "mkdata eval removal", "folder": str(folder)})
    rows, skipped = [], []
    total = len(paths) * looks
    done = 0
    with preset_detector(config) as detector:
        for path in paths:
            try:
                bare, regions, shading, bare_png = bare_case(path, work, detector)
            except (MkdataError, ValueError) as exc:
                skipped.append({"source_path": str(path), "reason": str(exc)})
                done += looks
                continue
            false = None
            if false_makeup:
                try:
                    bare_run = _run(
                        bare_png, work / f"{path.stem}-bare", config, extractor, device, detector
                    )
                    false = float(
                        (1 - bare_run.layer("alpha")[0])[bare_run.raster.masks["skin"]].mean()
                    )
                except MkdataError as exc:
                    skipped.append({"source_path": str(path), "reason": f"bare run: {exc}"})
            for k in range(looks):
                name, look, painted, opacities = paint_case(
                    work, path, bare, regions, shading, seed=seed, look_index=k
                )
                painted_png = work / f"{name}.png"
                run_dir = work / name
                try:  # mkdata run PAINTED -o RUN; mkdata edit RUN --sigma 1 -o RUN/removed
                    portrait = _run(painted_png, run_dir, config, extractor, device, detector)
                    write_edit(
                        portrait,
                        edit_makeup(portrait, sigma=1.0, composite=composite),
                        run_dir / "removed",
                        name="edited",
                    )
                except MkdataError as exc:
                    skipped.append({"source_path": str(path), "case": name, "reason": str(exc)})
                    done += 1
                    continue
                edited = _read_linear(run_dir / "removed" / "edited.png")
                window, _ = texture_at_pixels(1 - portrait.layer("alpha"), portrait.view)
                found = portrait.view.full_size(window)[0].numpy()
                row = {
                    "case": name,
                    "source_path": str(path),
                    "look": look.to_dict(),
                    **score_removal(bare, painted, edited, opacities, found, regions.face),
                }
                if false is not None:
                    row["false_makeup"] = false
                row["sheet"] = str(
                    _case_sheet(
                        work / "sheets" / f"{name}.png",
                        bare,
                        painted,
                        edited,
                        opacities,
                        found,
                        regions,
                        row,
                    )
                )
                rows.append(row)
                done += 1
                if progress is not None:
                    progress(done, total, row)
    summary = summarise(rows, SUMMARY_KEYS)
    return {
        "kind": "removal",
        "folder": str(folder),
        "work": str(work),
        "pipeline": config.name,
        "extractor": extractor,
        "composite": composite,
        "seed": seed,
        "looks_per_face": looks,
        "n": len(rows),
        "products": {
            k: {"opacity": v.opacity, "palette_srgb8": v.palette, "jitter_srgb8": v.jitter}
            for k, v in PRODUCTS.items()
        },
        "targets": {k: f"{op} {v}" for k, (op, v) in TARGETS.items()},
        "summary": summary,
        "targets_met": _targets_met(summary, rows),
        "skipped": skipped,
        "cases": rows,
        "rank_by": "painted_rmse_ratio",
    }


def preset_detector(config):
    """The MediaPipe detector set up as the preset's pipeline sets it up (a context manager)."""
    from mkdata.geometry.mediapipe_backend import MediaPipeFaceMesh
    from mkdata.uv.layout import load_layout

    layout = load_layout()
    settings = config.detect
    return MediaPipeFaceMesh(
        canonical_vertices=layout.vertices,
        triangles=layout.triangles,
        min_face_px=settings.min_face_px,
        max_faces=settings.max_faces,
        max_outside=settings.max_outside,
    )


def bare_case(path: Path, work: Path, detector) -> tuple[np.ndarray, FaceRegions, np.ndarray, Path]:
    """Detect the face of the bare portrait ``path`` and write it to ``work/STEM-bare.png``;
    returns the photo as that PNG holds it (linear: the truth as the user's files hold it, 8-bit),
    where each product goes, the photo's shading S and the PNG's path."""
    from mkdata.io.images import load_image, save_png_srgb

    image = load_image(path)
    geometry = detector.detect(image.srgb8, source=str(path))
    regions = face_regions(geometry.vertices, image.linear.shape[:2])
    shading = photo_shading(image.linear, regions)
    bare_png = work / f"{path.stem}-bare.png"
    save_png_srgb(bare_png, image.linear)
    return _read_linear(bare_png), regions, shading, bare_png


def paint_case(
    work: Path,
    path: Path,
    bare: np.ndarray,
    regions: FaceRegions,
    shading: np.ndarray,
    *,
    seed: int,
    look_index: int,
) -> tuple[str, PaintedLook, np.ndarray, dict]:
    """Paint look ``look_index`` of the portrait ``path`` (its look drawn from ``seed``, the file
    name and the index) and write it to ``work/NAME.png``; returns NAME, the look, the painted
    photo as the written PNG holds it (linear) and each product's opacity map."""
    from mkdata.io.images import save_png_srgb

    look = sample_look(np.random.default_rng([seed, hash_name(path.name), look_index]), seed=seed)
    painted, opacities = paint_look(bare, look, regions, shading)
    name = f"{path.stem}-look{look_index}"
    save_png_srgb(work / f"{name}.png", painted)
    return name, look, _read_linear(work / f"{name}.png"), opacities


def _run(image: Path, run_dir: Path, config, extractor: str | None, device: str, detector=None):
    """``mkdata run IMAGE -o RUN_DIR``, or, when RUN_DIR already holds the decomposition of the
    same image file under the same preset (``eval-key.json``), ``mkdata extract RUN_DIR`` alone:
    an extractor is evaluated again without decomposing every portrait again. ``extractor=None``:
    only the decomposition is wanted; one already there is read as it is (a new run extracts
    with ``prior``). Two processes on one work folder (two trainings, an evaluation beside a
    training) take turns on each run folder (an ``flock`` on ``RUN_DIR/.lock``): the second waits
    for the first's decomposition and reuses it, and each reads back its own extraction."""
    import fcntl
    import json

    from mkdata.apps.portrait import load_portrait
    from mkdata.dataset.ingest import sha256_file
    from mkdata.io.files import write_json_atomic
    from mkdata.pipeline import run_portrait, write_run
    from mkdata.steps.extract import extract_materials

    key = {"image_sha256": sha256_file(image), "pipeline": config.config_hash}
    key_path = run_dir / "eval-key.json"
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if (
            key_path.is_file()
            and (run_dir / "materials.exr").is_file()
            and json.loads(key_path.read_text()) == key
        ):
            if extractor is None:
                return load_portrait(run_dir, require_makeup=False)
            extract_materials(run_dir, extractor=extractor)
        else:
            spec = extractor or "prior"
            write_run(
                run_portrait(
                    image, config=config, extractor=spec, device=device, detector=detector
                ),
                run_dir,
                config=config,
                extractor=spec,
            )
            write_json_atomic(key_path, key)
        return load_portrait(run_dir)


def _targets_met(summary: dict, rows: list[dict]) -> dict:
    met = {}
    for key, (op, value) in TARGETS.items():
        if key not in summary:
            continue
        s = summary[key]
        met[key] = bool(
            s["max"] <= value
            if op == "max <="
            else s["median"] <= value
            if op == "<="
            else s["median"] >= value
        )
    return met


def _case_sheet(path: Path, bare, painted, edited, opacities, found, regions, row) -> Path:
    from mkdata.io.sheets import Panel, save_sheet

    ys, xs = np.nonzero(regions.face > 0.5)
    pad = int(0.1 * regions.face_width)
    y0, y1 = max(0, ys.min() - pad), min(bare.shape[0], ys.max() + pad)
    x0, x1 = max(0, xs.min() - pad), min(bare.shape[1], xs.max() + pad)
    crop = lambda a: a[y0:y1, x0:x1]  # noqa: E731
    total = np.maximum.reduce(list(opacities.values()))
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_sheet(
        path,
        [
            Panel(crop(bare), "bare photo (truth)"),
            Panel(crop(painted), f"painted: RMSE {row['painted_rmse_nothing']:.3f}"),
            Panel(crop(edited), f"removed: RMSE {row['painted_rmse']:.3f}"),
            Panel(crop(np.abs(edited - bare) * 4), "|removed - truth| x4"),
            Panel(crop(total), "painted opacity", data=True),
            Panel(crop(np.clip(found, 0, 1)), "found 1 - A", data=True),
        ],
    )
