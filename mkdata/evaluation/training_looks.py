"""The training painter of the learned coverage: looks far wider than the evaluation's.

``mkdata eval removal`` paints one fixed family of looks
(:data:`mkdata.evaluation.face_paint.PRODUCTS`: lipstick inside the lip contour, eyeshadow on the
lid up to 60% of the way to the brow, blush as a round Gaussian on the cheek apple, eight palettes
each). A coverage network trained on that family learns it and finds almost no real eyeshadow (real
MT and LADN looks reach the brow, wrap around the eye, come in vivid blues, greens, reds and
oranges, and have liner). This painter draws the shape of every product as well as its colour and
opacity, so that what the network learns is "what makeup does to a refined albedo", not one
painter's products:

- lipstick: the lip contour scaled about its centre (under- and over-drawn), a soft or a sharp
  edge, sometimes an ombre (dense at the centre); opacity 0.3-0.95;
- eyeshadow: the lid up to 30-105% of the way to the brow, sometimes a wing out towards the temple,
  sometimes a band along the lower lash line, sometimes a gradient fading towards the brow; edge
  softness drawn; opacity 0.2-0.9; with eyeliner (a dark line along the upper lash line, its own
  colour) on half the looks, counted in the eyeshadow's coverage;
- blush: an elliptical Gaussian with a drawn centre, size and tilt towards the temple; opacity
  0.1-0.45;
- colours: the evaluation's palettes plus vivid and dark ones, and on a third of the products a
  colour drawn uniformly in hue.

The physics is the evaluation's (I' = (1 - o) I + o S M, linear RGB, S the photo's shading); the
places still come from the MediaPipe landmarks of the bare photo, never from mkdata's UV layout.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from mkdata.color import srgb_to_linear
from mkdata.evaluation.face_paint import (
    CHEEKS,
    EYES,
    LIPS_INNER,
    LIPS_OUTER,
    PRODUCTS,
    FaceRegions,
    fill_polygon,
    hash_name,
    paint_layer,
    resample_polyline,
)

#: extra sRGB 8-bit colours beyond the evaluation's palettes, per product
EXTRA_PALETTE = {
    "lipstick": (
        (90, 20, 30),
        (140, 60, 120),
        (160, 110, 100),
        (230, 60, 100),
        (70, 40, 50),
        (200, 140, 130),
    ),
    "eyeshadow": (
        (40, 90, 200),
        (20, 140, 150),
        (40, 160, 70),
        (220, 60, 140),
        (220, 50, 50),
        (240, 140, 40),
        (150, 60, 200),
        (30, 30, 35),
        (220, 200, 190),
    ),
    "blush": ((250, 100, 130), (220, 130, 160), (200, 120, 90)),
}
OPACITY = {"lipstick": (0.3, 0.95), "eyeshadow": (0.2, 0.9), "blush": (0.1, 0.45)}
LINER_COLOURS = ((20, 18, 20), (45, 30, 25), (30, 35, 70))
JITTER = 25  # sRGB 8-bit, per channel
HUE_SHARE = 1 / 3  # share of products whose colour is drawn uniformly in hue
#: the hue (turns, may wrap past 1), saturation and value ranges of a colour drawn in hue
HUE_RANGES = {
    "lipstick": ((0.75, 1.1), (0.35, 0.95), (0.25, 0.85)),
    "eyeshadow": ((0.0, 1.0), (0.3, 1.0), (0.12, 0.95)),
    "blush": ((0.85, 1.08), (0.3, 0.7), (0.8, 1.0)),
}


@dataclass(frozen=True)
class TrainingLook:
    """One drawn look: linear RGB colour (3,) and peak opacity per layer (the three products and,
    when drawn, ``eyeliner``), and the shape parameters the regions were drawn with."""

    colours: dict
    opacities: dict
    shape: dict


def _colour(rng: np.random.Generator, product: str) -> np.ndarray:
    if rng.random() < HUE_SHARE:
        hue, sat, value = (rng.uniform(*r) for r in HUE_RANGES[product])
        rgb = colorsys.hsv_to_rgb(hue % 1.0, sat, value)
        srgb = np.asarray(rgb)
    else:
        palette = PRODUCTS[product].palette + EXTRA_PALETTE[product]
        base = np.asarray(palette[rng.integers(len(palette))], np.float64)
        srgb = np.clip(base + rng.uniform(-JITTER, JITTER, 3), 0, 255) / 255.0
    return srgb_to_linear(srgb.astype(np.float32))


def sample_training_look(rng: np.random.Generator) -> TrainingLook:
    """Colours, opacities and shapes of one look (every product present)."""
    colours = {p: _colour(rng, p) for p in OPACITY}
    opacities = {p: float(rng.uniform(*OPACITY[p])) for p in OPACITY}
    shape = {
        "lip_scale": float(rng.uniform(0.95, 1.07)),
        "lip_edge": float(rng.uniform(0.002, 0.008)),
        "lip_ombre": bool(rng.random() < 0.2),
        "shadow_top": float(rng.uniform(0.3, 1.05)),
        "shadow_wing": float(rng.uniform(0.0, 0.08)) if rng.random() < 0.5 else 0.0,
        "shadow_under": float(rng.uniform(0.012, 0.04)) if rng.random() < 0.45 else 0.0,
        "shadow_under_opacity": float(rng.uniform(0.4, 1.0)),
        "shadow_fade": bool(rng.random() < 0.4),
        "shadow_edge": float(rng.uniform(0.006, 0.03)),
        "blush_dx": float(rng.uniform(-0.03, 0.04)),  # outwards, fraction of the face width
        "blush_dy": float(rng.uniform(-0.03, 0.02)),  # downwards
        "blush_sx": float(rng.uniform(0.05, 0.12)),
        "blush_sy": float(rng.uniform(0.04, 0.075)),
        "blush_tilt": float(rng.uniform(0.0, 0.6)),  # radians, outer end up
    }
    if rng.random() < 0.5:
        liner = np.asarray(LINER_COLOURS[rng.integers(len(LINER_COLOURS))], np.float32) / 255.0
        colours["eyeliner"] = srgb_to_linear(liner)
        opacities["eyeliner"] = float(rng.uniform(0.6, 0.95))
        shape["liner_width"] = float(rng.uniform(0.005, 0.014))
    return TrainingLook(colours, opacities, shape)


def _scaled(points: np.ndarray, scale: float) -> np.ndarray:
    centre = points.mean(0)
    return centre + (points - centre) * scale


def _band(line: np.ndarray, width: float, size: tuple[int, int], up: bool = True) -> np.ndarray:
    """A band of ``width`` pixels on one side of a polyline (image y grows downwards)."""
    offset = np.array([0.0, -width if up else width])
    return fill_polygon(np.concatenate([line, (line + offset)[::-1]]), size)


def training_regions(regions: FaceRegions, look: TrainingLook) -> dict:
    """Soft maps (H, W) in [0, 1], before the opacity, of each layer of ``look`` on the face of
    ``regions`` (:func:`mkdata.evaluation.face_paint.face_regions`: its landmarks and face oval)."""
    s = look.shape
    p = np.asarray(regions.landmarks, dtype=np.float64)[:, :2]
    size = regions.face.shape
    width = regions.face_width
    mouth = fill_polygon(_scaled(p[list(LIPS_INNER)], 2 - s["lip_scale"]), size)
    outer = p[list(LIPS_OUTER)]
    lips = np.clip(fill_polygon(_scaled(outer, s["lip_scale"]), size) - mouth, 0, 1)
    lips = gaussian_filter(lips, s["lip_edge"] * width)
    yy, xx = np.mgrid[: size[0], : size[1]].astype(np.float32)
    if s["lip_ombre"]:
        cx, cy = outer.mean(0)
        half = 0.5 * float(outer[:, 0].max() - outer[:, 0].min())
        lips = lips * np.clip(1.2 - np.hypot((xx - cx) / half, 2.5 * (yy - cy) / half), 0.2, 1)
    shadow = np.zeros(size, np.float32)
    liner = np.zeros(size, np.float32)
    openings = np.zeros(size, np.float32)
    for eye in EYES.values():
        lid = p[list(eye["lid"])]
        brow = resample_polyline(p[list(eye["brow"])], len(lid))
        top = lid + s["shadow_top"] * (brow - lid)
        if s["shadow_wing"] > 0:  # the outer corner pulled out towards the temple and up
            out = lid[0] - lid[-1]
            out = out / max(np.linalg.norm(out), 1e-6)
            wing = lid[0] + s["shadow_wing"] * width * (out + np.array([0.0, -0.6]))
            lid = np.concatenate([wing[None], lid])
            top = np.concatenate([(wing + 0.3 * (top[0] - lid[1]))[None], top])
        opening_pts = p[list(eye["opening"])]
        opening = fill_polygon(opening_pts, size)
        openings = np.maximum(openings, opening)
        lidded = np.clip(fill_polygon(np.concatenate([lid, top[::-1]]), size) - opening, 0, 1)
        if s["shadow_fade"]:  # dense at the lash line, fading towards the top edge
            lash_y, top_y = float(lid[:, 1].mean()), float(top[:, 1].mean())
            ramp = np.clip((yy - top_y) / max(lash_y - top_y, 1.0), 0.15, 1.0)
            lidded = lidded * ramp
        shadow = np.maximum(shadow, lidded)
        if s["shadow_under"] > 0:
            lower = opening_pts[: len(opening_pts) // 2 + 1]  # outer corner -> inner corner, below
            band = _band(lower, s["shadow_under"] * width, size, up=False)
            shadow = np.maximum(shadow, np.clip(band - opening, 0, 1) * s["shadow_under_opacity"])
        if "liner_width" in s:
            line = _band(p[list(eye["lid"])], s["liner_width"] * width, size, up=True)
            liner = np.maximum(liner, np.clip(line - opening, 0, 1))
    shadow = gaussian_filter(shadow, s["shadow_edge"] * width) * (1 - openings)
    liner = gaussian_filter(liner, 0.002 * width) * (1 - openings)
    blush = np.zeros(size, np.float32)
    for side, cheek in CHEEKS.items():
        cx, cy = p[list(cheek)].mean(0)
        outwards = -1.0 if side == "right" else 1.0  # the subject's right is the image's left
        cx, cy = cx + outwards * s["blush_dx"] * width, cy + s["blush_dy"] * width
        angle = outwards * -s["blush_tilt"]
        u = (xx - cx) * np.cos(angle) + (yy - cy) * np.sin(angle)
        v = -(xx - cx) * np.sin(angle) + (yy - cy) * np.cos(angle)
        d2 = (u / (s["blush_sx"] * width)) ** 2 + (v / (s["blush_sy"] * width)) ** 2
        blush = np.maximum(blush, np.exp(-0.5 * d2))
    face = regions.face
    features = gaussian_filter(np.maximum(lips > 0.05, openings).astype(np.float32), 0.01 * width)
    blush = blush * face * (1 - 2 * features).clip(0, 1)
    layers = {
        "lipstick": lips,
        "eyeshadow": shadow,
        "blush": blush,
    }
    if "liner_width" in s:
        layers["eyeliner"] = liner
    return {k: np.clip(v, 0, 1).astype(np.float32) for k, v in layers.items()}


def paint_training_look(
    linear: np.ndarray, look: TrainingLook, layers: dict, shading: np.ndarray
) -> tuple[np.ndarray, dict]:
    """I' = (1 - o) I + o S M layer over layer; returns the image and the opacity of each product
    (eyeliner over eyeshadow counted in the eyeshadow's: 1 - (1 - o_shadow)(1 - o_liner))."""
    out = linear.astype(np.float32).copy()
    opacity = {}
    for name in ("blush", "eyeshadow", "eyeliner", "lipstick"):
        if name not in layers:
            continue
        opacity[name] = (layers[name] * look.opacities[name]).astype(np.float32)
        out = paint_layer(out, opacity[name], shading, look.colours[name])
    if "eyeliner" in opacity:
        liner = opacity.pop("eyeliner")
        opacity["eyeshadow"] = 1 - (1 - opacity["eyeshadow"]) * (1 - liner)
    return np.clip(out, 0, 1), opacity


def paint_training_case(
    work: Path,
    path: Path,
    bare: np.ndarray,
    regions: FaceRegions,
    shading: np.ndarray,
    *,
    seed: int,
    look_index: int,
) -> tuple[str, dict]:
    """Paint training look ``look_index`` of ``path`` (drawn from ``seed``, the file name and the
    index) and write it to ``work/STEM-wideK.png``; returns the case name and each product's
    opacity map."""
    from mkdata.io.images import save_png_srgb

    look = sample_training_look(np.random.default_rng([seed, hash_name(path.name), look_index, 7]))
    layers = training_regions(regions, look)
    painted, opacities = paint_training_look(bare, look, layers, shading)
    name = f"{path.stem}-wide{look_index}"
    save_png_srgb(work / f"{name}.png", painted)
    return name, opacities
