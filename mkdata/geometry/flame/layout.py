"""FLAME's UV space as a :class:`~mkdata.uv.layout.UVLayout`, so every later step (completion,
refinement, extraction, datasets, models) runs in it unchanged.

FLAME's UVs are per corner (``vt``/``ft``); the layout's vertices are FLAME's UV vertices, each
carrying the position of its mesh vertex (a vertex on a seam appears once per side). Only the
face triangles are kept (``FLAME_masks.pkl`` ``face`` region, or every triangle). Regions come
from FLAME's masks: lips (split at the mouth into upper and lower), nose, forehead, eye region
(brows above the eye centres, eye surrounds below, split left/right) and the rest of the face
(cheeks beside the nose, chin below the mouth). The mirror is the nearest vertex of the template
reflected in x = 0.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
from scipy.spatial import cKDTree

from mkdata.errors import ConfigError
from mkdata.geometry.flame.model import FlameModel
from mkdata.uv.layout import UVLayout
from mkdata.uv.regions import REGION_CODES

LAYOUT_NAME = "flame2020"


def corner_vertices(model: FlameModel) -> np.ndarray:
    """(Vt,) mesh vertex of each UV vertex."""
    vt2v = np.full(len(model.texture["vt"]), -1, np.int64)
    vt2v[model.texture["ft"].reshape(-1)] = model.faces.reshape(-1)
    return vt2v


def flame_layout(model: FlameModel) -> UVLayout:
    """The UV layout of FLAME's face region (see the module docstring)."""
    if model.texture is None:
        raise ConfigError("FLAME's UV layout needs FLAME_texture.npz (vt, ft)", model.source)
    vt, ft = model.texture["vt"], model.texture["ft"]
    vt2v = corner_vertices(model)
    if (vt2v < 0).any():
        used = vt2v >= 0
        vt2v[~used] = 0
    template = (
        model.v_template * 100.0
    )  # metres -> centimetres, FLAME's frame is our canonical frame
    masks = model.masks
    face_vertices = set(masks["face"].tolist()) if "face" in masks else None
    keep = (
        np.ones(len(model.faces), bool)
        if face_vertices is None
        else np.isin(model.faces, list(face_vertices)).all(1)
    )
    for name in ("left_eyeball", "right_eyeball"):
        if name in masks:
            keep &= ~np.isin(model.faces, masks[name]).any(1)
    triangles = ft[keep]
    positions = template[vt2v]
    centroid = positions[triangles].mean(1)
    region = _regions(model, keep, centroid, template)
    mirror_mesh = cKDTree(template).query(template * np.array([-1.0, 1.0, 1.0]))[1]
    # the UV vertex of the mirror mesh vertex (the first one when it is on a seam)
    first_vt = np.full(model.n_vertices, -1, np.int64)
    for t, v in zip(ft.reshape(-1)[::-1], model.faces.reshape(-1)[::-1]):
        first_vt[v] = t
    mirror = first_vt[mirror_mesh[vt2v]]
    mirror = np.where(mirror >= 0, mirror, np.arange(len(vt)))
    return UVLayout(
        name=LAYOUT_NAME,
        vertices=positions.astype(np.float32),
        triangles=triangles.astype(np.int64),
        uv=np.asarray(vt, np.float64),
        mirror=mirror.astype(np.int64),
        triangle_region=region,
        holes=MappingProxyType({}),
        meta=MappingProxyType(
            {"name": LAYOUT_NAME, "source": model.source, "triangles": int(len(triangles))}
        ),
    )


def _regions(
    model: FlameModel, keep: np.ndarray, centroid: np.ndarray, template: np.ndarray
) -> np.ndarray:
    masks = model.masks
    faces = model.faces[keep]

    def in_mask(name):
        if name not in masks:
            return np.zeros(len(faces), bool)
        return np.isin(faces, masks[name]).sum(1) >= 2

    region = np.full(len(faces), REGION_CODES["other_skin"], np.int64)
    x, y = centroid[:, 0], centroid[:, 1]
    lips, eyes, nose, forehead = (
        in_mask("lips"),
        in_mask("eye_region"),
        in_mask("nose"),
        in_mask("forehead"),
    )
    mouth_y = float(np.median(y[lips])) if lips.any() else float(np.percentile(y, 25))
    eye_y = float(np.median(y[eyes])) if eyes.any() else float(np.percentile(y, 70))
    nose_bottom = float(np.percentile(y[nose], 5)) if nose.any() else (mouth_y + eye_y) / 2
    face_half = float(np.percentile(np.abs(x), 95)) or 1.0
    cheeks = (
        (~lips & ~eyes & ~nose & ~forehead)
        & (y < eye_y)
        & (y > mouth_y - 0.15 * (eye_y - mouth_y))
        & (np.abs(x) > 0.3 * face_half)
    )
    chin = (~lips & ~eyes & ~nose) & (y < mouth_y - 0.25 * (eye_y - mouth_y))
    region[chin] = REGION_CODES["chin"]
    region[cheeks & (x > 0)] = REGION_CODES["left_cheek"]
    region[cheeks & (x <= 0)] = REGION_CODES["right_cheek"]
    region[forehead] = REGION_CODES["forehead"]
    region[nose] = REGION_CODES["nose"]
    brow = eyes & (y > eye_y + 0.12 * (eye_y - nose_bottom))
    surround = eyes & ~brow
    region[brow & (x > 0)] = REGION_CODES["left_brow"]
    region[brow & (x <= 0)] = REGION_CODES["right_brow"]
    region[surround & (x > 0)] = REGION_CODES["left_eye_surround"]
    region[surround & (x <= 0)] = REGION_CODES["right_eye_surround"]
    region[lips & (y >= mouth_y)] = REGION_CODES["upper_lip"]
    region[lips & (y < mouth_y)] = REGION_CODES["lower_lip"]
    return region
