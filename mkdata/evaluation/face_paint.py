"""Makeup painted in image space, on the photo itself: where each product goes on a face (image
polygons from its MediaPipe landmarks: lip, eyelid, brow and cheek contours, never mkdata's UV
region layout), the documented ranges of the products (:data:`PRODUCTS`), the photo's own shading
S, and the compositing of one product over the linear photo,

    I' = (1 - o) (.) I + o (.) S M.

``mkdata eval removal`` (:mod:`mkdata.evaluation.removal`) paints these looks on bare portraits and
scores their removal; ``mkdata train coverage`` paints them, or the wide painter's
(:mod:`mkdata.evaluation.training_looks`), to make training examples.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def hash_name(name: str) -> int:
    """A stable 32-bit number of a file name, for a look's seed (Python's hash() is salted per
    process)."""
    import zlib

    return zlib.crc32(name.encode())


def fill_polygon(points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 map of an image polygon (k, 2) in pixels: 1 inside, 0 outside."""
    h, w = size
    canvas = Image.new("L", (w, h), 0)
    ImageDraw.Draw(canvas).polygon([(float(x), float(y)) for x, y in points], fill=255)
    return np.asarray(canvas, dtype=np.float32) / 255.0


def resample_polyline(polyline: np.ndarray, n: int) -> np.ndarray:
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
    face = fill_polygon(p[list(FACE_OVAL)], size)
    mouth = fill_polygon(p[list(LIPS_INNER)], size)
    lips = np.clip(fill_polygon(p[list(LIPS_OUTER)], size) - mouth, 0, 1)
    shadow = np.zeros(size, np.float32)
    openings = np.zeros(size, np.float32)
    brows = np.zeros(size, np.float32)
    for eye in EYES.values():
        lid = p[list(eye["lid"])]
        brow = resample_polyline(p[list(eye["brow"])], len(lid))
        top = lid + 0.6 * (brow - lid)  # the shadow covers the lid and fades out below the brow
        opening = fill_polygon(p[list(eye["opening"])], size)
        openings = np.maximum(openings, opening)
        shadow = np.maximum(
            shadow, np.clip(fill_polygon(np.concatenate([lid, top[::-1]]), size) - opening, 0, 1)
        )
        brows = np.maximum(
            brows, fill_polygon(np.concatenate([brow, brow[::-1] + [0, -0.04 * width]]), size)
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
    features = np.clip(fill_polygon(p[list(LIPS_OUTER)], size) + openings + brows, 0, 1)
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
