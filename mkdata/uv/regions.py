"""Semantic regions of a UV layout.

Each triangle of the layout carries one region code; texel masks come from rasterizing the layout.
Left and right are the subject's own (the subject's left eye is on the right of a frontal photo
and at u > 0.5 in mp468-v1). The eye and mouth *holes* are not covered by triangles: their
masks are the polygons of the mesh's boundary loops.
"""

from __future__ import annotations

from types import MappingProxyType

REGION_CODES = MappingProxyType(
    {
        "other_skin": 0,  # temples, jaw, cheek sides above the eye line not named below
        "forehead": 1,
        "nose": 2,
        "left_cheek": 3,
        "right_cheek": 4,
        "chin": 5,
        "upper_lip": 6,
        "lower_lip": 7,
        "left_brow": 8,
        "right_brow": 9,
        "left_eye_surround": 10,
        "right_eye_surround": 11,
    }
)

#: Mask names a layout provides: every region above, plus these unions and holes.
UNION_REGIONS = MappingProxyType(
    {
        "skin": tuple(REGION_CODES),  # the whole textured face surface
        "lips": ("upper_lip", "lower_lip"),
        "brows": ("left_brow", "right_brow"),
        "eye_surrounds": ("left_eye_surround", "right_eye_surround"),
        "cheeks": ("left_cheek", "right_cheek"),
        # bare-skin areas without brows, lips and eye makeup regions
        "skin_only": ("other_skin", "forehead", "nose", "left_cheek", "right_cheek", "chin"),
    }
)

HOLES = ("left_eye", "right_eye", "mouth")

#: Pairs swapped by the layout's mirror symmetry.
MIRROR_REGIONS = (
    ("left_cheek", "right_cheek"),
    ("left_brow", "right_brow"),
    ("left_eye_surround", "right_eye_surround"),
    ("left_eye", "right_eye"),
)


def region_names() -> tuple[str, ...]:
    """All mask names: the regions, their unions and the holes."""
    return tuple(REGION_CODES) + tuple(UNION_REGIONS) + HOLES
