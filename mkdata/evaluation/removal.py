"""``mkdata eval removal``: makeup painted on bare portraits in image space, then removed.

The protocol (issue H): for every bare portrait of a folder, paint a look in the photo itself,

    I' = (1 - o) (.) I + o (.) S M,

linear RGB, with S the photo's own shading (a smooth luminance field of its skin, 1 at the median
skin pixel), M the product's colour and o its opacity map; lipstick, eyeshadow and blush, each from
the documented ranges of :data:`PRODUCTS`. Where the products go comes from the MediaPipe
landmarks of the bare photo (lip, eyelid, brow and cheek contours as image polygons), never from
mkdata's UV region layout or its UV makeup generator. Then the real command path runs on the
painted photo: ``mkdata run`` (unwrap, decompose, extract) and ``mkdata edit --sigma 1`` (remove
all makeup), and the edited PNG is scored against the unpainted photo, beside the do-nothing
baseline (the painted photo itself):

- RMSE over the painted pixels (o > 0.02) and over the face (inside the face oval);
- per product, the extracted opacity 1 - A rendered into the image against the painted o: mean
  absolute error over that product's pixels and recall, sum min(o_found, o) / sum o;
- false makeup: mean 1 - A over the UV skin of the unpainted photo run through ``mkdata run``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy.ndimage import gaussian_filter

from mkdata.color import srgb_to_linear

# MediaPipe FaceMesh landmark contours (468-point topology), ordered along each contour.
LIPS_OUTER = (
    61,
    146,
    91,
    181,
    84,
    17,
    314,
    405,
    321,
    375,
    291,
    409,
    270,
    269,
    267,
    0,
    37,
    39,
    40,
    185,
)
LIPS_INNER = (
    78,
    95,
    88,
    178,
    87,
    14,
    317,
    402,
    318,
    324,
    308,
    415,
    310,
    311,
    312,
    13,
    82,
    81,
    80,
    191,
)
FACE_OVAL = (
    10,
    338,
    297,
    332,
    284,
    251,
    389,
    356,
    454,
    323,
    361,
    288,
    397,
    365,
    379,
    378,
    400,
    377,
    152,
    148,
    176,
    149,
    150,
    136,
    172,
    58,
    132,
    93,
    234,
    127,
    162,
    21,
    54,
    103,
    67,
    109,
)
#: per eye: the full eye opening, its upper lid (outer corner -> inner corner) and the brow's
#: lower edge (outer -> inner); "right" is the subject's right (the image's left)
EYES = {
    "right": {
        "opening": (33, 7, 163, 144, 145, 153, 154, 155, 133, 173, 157, 158, 159, 160, 161, 246),
        "lid": (33, 246, 161, 160, 159, 158, 157, 173, 133),
        "brow": (46, 53, 52, 65, 55),
    },
    "left": {
        "opening": (263, 249, 390, 373, 374, 380, 381, 382, 362, 398, 384, 385, 386, 387, 388, 466),
        "lid": (263, 466, 388, 387, 386, 385, 384, 398, 362),
        "brow": (276, 283, 282, 295, 285),
    },
}
#: cheek apples: the mean of these landmarks is the blush's centre
CHEEKS = {"right": (50, 101, 118, 123, 187, 205), "left": (280, 330, 347, 352, 411, 425)}


@dataclass(frozen=True)
class ProductRange:
    """How one product is painted.

    Attributes:
        opacity: (low, high) of the peak opacity o, uniform.
        palette: sRGB 8-bit colours; one is drawn and each channel jittered by +-``jitter``.
        jitter: sRGB 8-bit units.
        edge: softness of the edge, sigma as a fraction of the face width.
    """

    opacity: tuple[float, float]
    palette: tuple[tuple[int, int, int], ...]
    jitter: int = 15
    edge: float = 0.004


#: The looks: lipsticks (reds, berries, pinks, corals, nudes, plums), eyeshadows (browns, bronze,
#: plum, navy, smoky grey, gold, green, pink) and blushes (pinks, peach, rose, coral).
PRODUCTS = {
    "lipstick": ProductRange(
        (0.55, 0.9),
        (
            (180, 30, 40),
            (150, 20, 45),
            (210, 80, 120),
            (120, 30, 70),
            (230, 100, 80),
            (180, 100, 95),
            (100, 30, 60),
            (200, 60, 40),
        ),
        edge=0.004,
    ),
    "eyeshadow": ProductRange(
        (0.35, 0.7),
        (
            (120, 80, 55),
            (150, 100, 60),
            (110, 60, 100),
            (60, 80, 140),
            (80, 75, 80),
            (190, 150, 80),
            (80, 110, 70),
            (190, 110, 130),
        ),
        edge=0.015,
    ),
    "blush": ProductRange(
        (0.15, 0.35), ((230, 120, 140), (240, 150, 120), (200, 100, 110), (235, 120, 100)), edge=0.0
    ),
}
#: the regions the per-product scores are reported under
PRODUCT_REGION = {"lipstick": "lips", "eyeshadow": "eyes", "blush": "cheeks"}
PAINTED = 0.02  # opacity above which a pixel counts as painted
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


@dataclass(frozen=True)
class PaintedLook:
    """One look: linear RGB colour (3,) and peak opacity per product."""

    colours: dict
    opacities: dict
    seed: int = 0

    def to_dict(self) -> dict:
        return {
            p: {
                "colour_linear": [round(float(c), 4) for c in self.colours[p]],
                "opacity": round(self.opacities[p], 3),
            }
            for p in self.colours
        } | {"seed": self.seed}

    @classmethod
    def from_dict(cls, data: dict) -> PaintedLook:
        """The look :meth:`to_dict` wrote (a case's ``look`` in the evaluation's JSON)."""
        products = {p: v for p, v in data.items() if p != "seed"}
        return cls(
            {p: np.asarray(v["colour_linear"], np.float32) for p, v in products.items()},
            {p: float(v["opacity"]) for p, v in products.items()},
            int(data.get("seed", 0)),
        )


def sample_look(rng: np.random.Generator, products=tuple(PRODUCTS), seed: int = 0) -> PaintedLook:
    colours, opacities = {}, {}
    for name in products:
        spec = PRODUCTS[name]
        base = np.array(spec.palette[rng.integers(len(spec.palette))], dtype=np.float64)
        srgb = np.clip(base + rng.uniform(-spec.jitter, spec.jitter, 3), 0, 255) / 255.0
        colours[name] = srgb_to_linear(srgb.astype(np.float32))
        opacities[name] = float(rng.uniform(*spec.opacity))
    return PaintedLook(colours, opacities, seed)


def _polygon(points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    canvas = Image.new("L", (w, h), 0)
    ImageDraw.Draw(canvas).polygon([(float(x), float(y)) for x, y in points], fill=255)
    return np.asarray(canvas, dtype=np.float32) / 255.0


def _resample(polyline: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced in arc length along a polyline (k, 2)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, s[-1], n)
    return np.stack([np.interp(t, s, polyline[:, i]) for i in range(2)], 1)


@dataclass(frozen=True)
class FaceRegions:
    """Image-space maps (H, W) of one face, from its landmarks."""

    face: np.ndarray
    products: dict
    features: np.ndarray  # lips, eye openings and brows: not skin for the shading estimate
    face_width: float
    landmarks: np.ndarray  # (468, 2) pixels, what the maps were drawn from


def face_regions(landmarks: np.ndarray, size: tuple[int, int]) -> FaceRegions:
    """Where each product goes (soft maps in [0, 1], before the opacity) and the face mask.

    Args:
        landmarks: (468, 2+) MediaPipe landmarks in pixels of the bare photo.
        size: (H, W) of the photo.
    """
    p = np.asarray(landmarks, dtype=np.float64)[:, :2]
    width = float(p[:, 0].max() - p[:, 0].min())
    face = _polygon(p[list(FACE_OVAL)], size)
    mouth = _polygon(p[list(LIPS_INNER)], size)
    lips = np.clip(_polygon(p[list(LIPS_OUTER)], size) - mouth, 0, 1)
    shadow = np.zeros(size, np.float32)
    openings = np.zeros(size, np.float32)
    brows = np.zeros(size, np.float32)
    for eye in EYES.values():
        lid = p[list(eye["lid"])]
        brow = _resample(p[list(eye["brow"])], len(lid))
        top = lid + 0.6 * (brow - lid)  # the shadow covers the lid and fades out below the brow
        opening = _polygon(p[list(eye["opening"])], size)
        openings = np.maximum(openings, opening)
        shadow = np.maximum(
            shadow, np.clip(_polygon(np.concatenate([lid, top[::-1]]), size) - opening, 0, 1)
        )
        brows = np.maximum(
            brows, _polygon(np.concatenate([brow, brow[::-1] + [0, -0.04 * width]]), size)
        )
    yy, xx = np.mgrid[: size[0], : size[1]].astype(np.float32)
    blush = np.zeros(size, np.float32)
    for cheek in CHEEKS.values():
        cx, cy = p[list(cheek)].mean(0)
        d2 = ((xx - cx) / (0.075 * width)) ** 2 + ((yy - cy) / (0.055 * width)) ** 2
        blush = np.maximum(blush, np.exp(-0.5 * d2))
    products = {}
    for name, region in (("lipstick", lips), ("eyeshadow", shadow), ("blush", blush * face)):
        edge = PRODUCTS[name].edge * width
        soft = gaussian_filter(region, edge) if edge > 0 else region
        if name == "eyeshadow":  # keep the eye opening clean after blurring the edge
            soft = soft * (1 - openings)
        if name == "blush":
            soft = soft * (
                1 - gaussian_filter(np.maximum(lips, openings), 0.01 * width).clip(0, 1) * 2
            ).clip(0, 1)
        products[name] = np.clip(soft, 0, 1).astype(np.float32)
    features = np.clip(_polygon(p[list(LIPS_OUTER)], size) + openings + brows, 0, 1)
    return FaceRegions(face, products, features, width, p)


def photo_shading(linear: np.ndarray, regions: FaceRegions) -> np.ndarray:
    """S (H, W): the photo's luminance smoothed over its skin (normalised Gaussian convolution,
    lips, eyes and brows left out, sigma 6% of the face width), divided by its median over the
    skin, so that a product of colour M shows as M at a median-lit skin pixel."""
    lum = linear @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    skin = regions.face * (1 - regions.features)
    sigma = 0.06 * regions.face_width
    num = gaussian_filter(lum * skin, sigma)
    den = gaussian_filter(skin, sigma)
    smooth = num / np.maximum(den, 1e-6)
    median = float(np.median(smooth[skin > 0.5])) if (skin > 0.5).any() else 1.0
    return (smooth / max(median, 1e-4)).astype(np.float32)


def paint_look(
    linear: np.ndarray, look: PaintedLook, regions: FaceRegions, shading: np.ndarray
) -> tuple[np.ndarray, dict]:
    """I' = (1 - o) I + o S M, product over product; returns the image and each opacity map."""
    out = linear.astype(np.float32).copy()
    opacities = {}
    for name, colour in look.colours.items():
        o = regions.products[name] * look.opacities[name]
        opacities[name] = o.astype(np.float32)
        out = paint_layer(out, o, shading, colour)
    return np.clip(out, 0, 1), opacities


def paint_layer(
    image: np.ndarray, opacity: np.ndarray, shading: np.ndarray, colour: np.ndarray
) -> np.ndarray:
    """One product over a linear image (H, W, 3): (1 - o) I + o S M, o and S (H, W), M (3,)."""
    o = opacity[..., None]
    return (1 - o) * image + o * shading[..., None] * np.asarray(colour, np.float32)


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
    there is one (the faces known to be bare), else every image file below ``folder``."""
    labelled = folder / "images" / "non-makeup"
    root = labelled if labelled.is_dir() else folder
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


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
    composite: str = "delta",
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

    paths = bare_portraits(folder)[:limit]
    work.mkdir(parents=True, exist_ok=True)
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
    with ``prior``)."""
    import json

    from mkdata.apps.portrait import load_portrait
    from mkdata.dataset.ingest import sha256_file
    from mkdata.pipeline import run_portrait, write_run
    from mkdata.steps.extract import extract_materials

    key = {"image_sha256": sha256_file(image), "pipeline": config.config_hash}
    key_path = run_dir / "eval-key.json"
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
            run_portrait(image, config=config, extractor=spec, device=device, detector=detector),
            run_dir,
            config=config,
            extractor=spec,
        )
        key_path.write_text(json.dumps(key))
    return load_portrait(run_dir)


def hash_name(name: str) -> int:
    """A stable 32-bit number of a file name (Python's hash() is salted per process)."""
    import zlib

    return zlib.crc32(name.encode())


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
