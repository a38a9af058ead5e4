"""The training painter of the learned coverage: wider than the evaluation's, the same physics."""

from __future__ import annotations

import colorsys

import numpy as np
import pytest

from mkdata.color import linear_to_srgb
from mkdata.evaluation.face_paint import face_regions, photo_shading
from mkdata.evaluation.training_looks import (
    HUE_RANGES,
    OPACITY,
    paint_training_look,
    sample_training_look,
    training_regions,
)


@pytest.fixture(scope="module")
def hopper_regions(hopper):
    image, geometry = hopper
    return image, face_regions(geometry.vertices, image.linear.shape[:2])


def _look(shape: dict, liner: bool = True):
    """A drawn look with some of its shape fixed."""
    for k in range(200):
        look = sample_training_look(np.random.default_rng(k))
        if ("eyeliner" in look.colours) == liner:
            sharp = {"shadow_fade": False, "shadow_edge": 0.006, "lip_ombre": False}
            return type(look)(look.colours, look.opacities, {**look.shape, **sharp, **shape})
    raise AssertionError("no look with that liner")


def test_looks_are_drawn_from_the_documented_ranges():
    looks = [sample_training_look(np.random.default_rng(k)) for k in range(300)]
    for name, (low, high) in OPACITY.items():
        drawn = np.array([look.opacities[name] for look in looks])
        assert low <= drawn.min() and drawn.max() <= high, name
        assert drawn.max() - drawn.min() > 0.8 * (high - low), name  # the range is used
    liners = sum("eyeliner" in look.colours for look in looks)
    assert 100 < liners < 200
    # eyeshadow colours span the hue circle; blush and lipstick hues stay in their ranges
    hues = {p: [] for p in OPACITY}
    for look in looks:
        for p in OPACITY:
            r, g, b = linear_to_srgb(np.asarray(look.colours[p]))
            h, s, _ = colorsys.rgb_to_hsv(float(r), float(g), float(b))
            if s > 0.3:
                hues[p].append(h)
    shadow_hues = np.histogram(hues["eyeshadow"], bins=6, range=(0, 1))[0]
    assert (shadow_hues > 5).all(), shadow_hues
    # blush: reds and pinks (hue 0.85-1.08 turns, the palettes' jitter a little wider), never green
    low, high = HUE_RANGES["blush"][0]
    assert all(h >= low - 0.05 or h <= high - 1 + 0.05 for h in hues["blush"]), hues["blush"]
    # the same generator state gives the same look
    a, b = (sample_training_look(np.random.default_rng(5)) for _ in range(2))
    assert a.shape == b.shape and all(np.array_equal(a.colours[p], b.colours[p]) for p in a.colours)


def test_eyeshadow_reaches_the_brow_when_drawn_so_and_spares_the_eyes(hopper_regions):
    image, regions = hopper_regions
    low = training_regions(regions, _look({"shadow_top": 0.3, "shadow_wing": 0.0}))["eyeshadow"]
    high = training_regions(regions, _look({"shadow_top": 1.0, "shadow_wing": 0.0}))["eyeshadow"]
    top = lambda m: np.nonzero((m > 0.3).any(1))[0].min()  # noqa: E731
    brow_y = regions.landmarks[[46, 53, 52, 65, 55, 276, 283, 282, 295, 285], 1].min()
    assert top(high) < top(low) and abs(top(high) - brow_y) < 0.03 * regions.face_width
    # the eye opening itself stays unpainted, by the shadow and by the liner
    from mkdata.evaluation.face_paint import EYES, fill_polygon

    opening = fill_polygon(
        regions.landmarks[list(EYES["right"]["opening"])], image.linear.shape[:2]
    )
    layers = training_regions(regions, _look({"shadow_top": 1.0, "shadow_under": 0.03}))
    for name in ("eyeshadow", "eyeliner"):
        assert layers[name][opening > 0.99].max() < 0.05, name
        assert (layers[name] > 0.5).sum() > 30, name
    # the lower lash-line band puts shadow under the eye, which the look without it does not
    below = regions.landmarks[[145, 374], 1].max() + 0.015 * regions.face_width
    under = training_regions(regions, _look({"shadow_under": 0.03}))["eyeshadow"]
    none = training_regions(regions, _look({"shadow_under": 0.0}))["eyeshadow"]
    rows = slice(int(below), int(below + 0.01 * regions.face_width) + 1)
    assert under[rows].max() > 0.2 and none[rows].max() < 0.05


def test_paint_is_the_compositing_equation_and_liner_counts_as_eyeshadow(hopper_regions):
    image, regions = hopper_regions
    look = _look({}, liner=True)
    layers = training_regions(regions, look)
    shading = photo_shading(image.linear, regions)
    painted, opacity = paint_training_look(image.linear, look, layers, shading)
    assert set(opacity) == {"lipstick", "eyeshadow", "blush"}
    # eyeliner over eyeshadow: 1 - (1 - o_shadow)(1 - o_liner)
    o_s = layers["eyeshadow"] * look.opacities["eyeshadow"]
    o_l = layers["eyeliner"] * look.opacities["eyeliner"]
    np.testing.assert_allclose(opacity["eyeshadow"], 1 - (1 - o_s) * (1 - o_l), atol=1e-6)
    # untouched pixels are the photo's; a pixel with lipstick alone is the equation
    untouched = np.maximum.reduce([layers[k] for k in layers]) == 0
    assert untouched.mean() > 0.5
    assert np.array_equal(painted[untouched], image.linear[untouched].astype(np.float32))
    o = opacity["lipstick"]
    alone = (o > 0.2) & (opacity["eyeshadow"] == 0) & (opacity["blush"] < 1e-7)
    assert alone.sum() > 50
    o, m = o[alone, None], look.colours["lipstick"]
    expected = (1 - o) * image.linear[alone] + o * shading[alone, None] * m
    np.testing.assert_allclose(painted[alone], np.clip(expected, 0, 1), atol=1e-5)
    for name, o in opacity.items():
        assert 0 <= o.min() and o.max() <= 1, name
