"""Files in FLAME's formats made without FLAME, for tests (and to check an installation).

:func:`write_fake_flame` writes ``generic_model.pkl`` (with chumpy-pickled ``shapedirs`` and a
sparse ``J_regressor``, as the real file has), ``FLAME_texture.npz``, an AlbedoMM-style albedo
file, ``landmark_embedding.npy`` (a pickled dict, as DECA saves it) and ``FLAME_masks.pkl``, with
the real files' keys, dtypes and shapes per vertex. The mesh is mkdata's own canonical face
(468 vertices of ``mp468-v1``, in metres) with small random blendshapes, five joints (global,
neck, jaw, eyes) and skinning weights, so that fitted geometries look like faces. Its landmark
embedding puts landmark i on MediaPipe vertex ``MEDIAPIPE_TO_IBUG68[i]``.
"""

from __future__ import annotations

import contextlib
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import scipy.sparse as sp


@contextlib.contextmanager
def _fake_chumpy():
    """A stand-in ``chumpy.ch.Ch`` class, so that pickles name chumpy as the real ones do."""
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}

    class Ch:
        def __init__(self, x):
            self.x = x

        def __getstate__(self):
            return {"x": self.x, "_dirty_vars": set(), "_itr": None}

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    package, module = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    module.Ch = Ch
    package.ch = module
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = package, module
    try:
        yield Ch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def write_fake_flame(
    folder: str | Path, *, seed: int = 0, texture_size: int = 64, texture_components: int = 5
) -> Path:
    from mkdata.geometry.flame.fit import MEDIAPIPE_TO_IBUG68
    from mkdata.uv.layout import load_layout
    from mkdata.uv.regions import REGION_CODES

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    layout = load_layout()
    v = layout.vertices.astype(np.float64) / 100.0  # cm -> m
    n = len(v)
    faces = layout.triangles.astype(np.uint32)
    # smooth random blendshapes: low-order polynomials of the position, a few mm each
    x, y, z = (v - v.mean(0)).T / 0.08
    basis = np.stack([np.ones(n), x, y, z, x * y, y * z, x * z, x * x, y * y, z * z], 1)
    shapedirs = (
        np.einsum("vb,bck->vck", basis, rng.normal(0, 1, (basis.shape[1], 3, 400)))
        * 0.002
        / np.sqrt(basis.shape[1])
    )
    posedirs = rng.normal(0, 1e-4, (n, 3, 36))
    mouth_y = v[[13, 14], 1].mean()
    centre = v.mean(0)
    joints = np.array(
        [
            centre + [0, -0.09, -0.03],
            centre + [0, -0.06, -0.03],
            [centre[0], mouth_y, centre[2] - 0.04],
            v[468 // 2 % n],
            v[0],
        ],
        dtype=np.float64,
    )
    regressor = np.zeros((5, n))
    for j, point in enumerate(joints):
        nearest = np.argsort(((v - point) ** 2).sum(1))[:8]
        regressor[j, nearest] = 1 / 8
    weights = np.zeros((n, 5))
    jaw = v[:, 1] < mouth_y - 0.005
    weights[:, 1] = np.where(jaw, 0.3, 0.9)
    weights[:, 2] = np.where(jaw, 0.7, 0.0)
    weights[:, 0] = 1 - weights[:, 1] - weights[:, 2]
    kintree = np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64)
    with _fake_chumpy() as Ch:
        model = {
            "v_template": v,
            "f": faces,
            "shapedirs": Ch(shapedirs),
            "posedirs": posedirs,
            "J_regressor": sp.csc_matrix(regressor),
            "weights": weights,
            "kintree_table": kintree,
            "bs_style": "lbs",
            "bs_type": "lrotmin",
            "J": joints,
        }
        with open(folder / "generic_model.pkl", "wb") as handle:
            pickle.dump(model, handle, protocol=2)
    s, k = texture_size, texture_components
    np.savez(
        folder / "FLAME_texture.npz",
        mean=np.full((s, s, 3), 150.0, np.float32) + rng.normal(0, 5, (s, s, 3)).astype(np.float32),
        tex_dir=rng.normal(0, 3, (s, s, 3, k)).astype(np.float32),
        vt=layout.uv.astype(np.float64),
        ft=layout.triangles.astype(np.int64),
    )
    np.savez(
        folder / "albedoModel2020_FLAME_albedoPart.npz",
        MU=np.full((s, s, 3), 0.45, np.float32) * np.array([1.0, 0.75, 0.6], np.float32),
        PC=rng.normal(0, 0.01, (s, s, 3, k)).astype(np.float32),
        specMU=np.full((s, s, 3), 0.3, np.float32),
        specPC=rng.normal(0, 0.01, (s, s, 3, k)).astype(np.float32),
    )
    lmk_faces, lmk_bary = [], []
    for vertex in MEDIAPIPE_TO_IBUG68:
        tri = int(np.nonzero((layout.triangles == vertex).any(1))[0][0])
        bary = (layout.triangles[tri] == vertex).astype(np.float32)
        lmk_faces.append(tri)
        lmk_bary.append(bary)
    embedding = {
        "full_lmk_faces_idx": np.array([lmk_faces], np.int64),
        "full_lmk_bary_coords": np.array([lmk_bary], np.float32),
        "static_lmk_faces_idx": np.array(lmk_faces[17:], np.int64),
        "static_lmk_bary_coords": np.array(lmk_bary[17:], np.float32),
    }
    np.save(folder / "landmark_embedding.npy", np.array(embedding, dtype=object), allow_pickle=True)
    region = layout.triangle_region

    def verts(*codes):
        return np.unique(layout.triangles[np.isin(region, [REGION_CODES[c] for c in codes])])

    masks = {
        "face": np.arange(n),
        "lips": verts("upper_lip", "lower_lip"),
        "nose": verts("nose"),
        "forehead": verts("forehead"),
        "eye_region": verts("left_eye_surround", "right_eye_surround", "left_brow", "right_brow"),
        "left_eyeball": np.array([], np.int64),
        "right_eyeball": np.array([], np.int64),
    }
    with open(folder / "FLAME_masks.pkl", "wb") as handle:
        pickle.dump(masks, handle, protocol=2)
    return folder


def photometric_scene(model, layer=None) -> dict:
    """A known FLAME face rendered into a 512x512 portrait, for the photometric refinement's test
    and benchmark: a fixed random shape, expression and head turn, projected with a known scale
    and shift, textured with a procedural skin albedo under one directional SH light.

    Returns a dict with ``layout`` (FLAME's UV layout), ``layer``, ``truth`` ((V, 3) projected
    vertices, pixels), ``landmarks`` ((68, 2) noise-free projected landmarks) and ``photo``
    ((3, 512, 512) linear render on a grey background).
    """
    import torch
    import torch.nn.functional as F

    from mkdata.geometry.face import FaceGeometry, HeadPose
    from mkdata.geometry.flame.fit import project
    from mkdata.geometry.flame.layout import corner_vertices, flame_layout
    from mkdata.geometry.flame.model import FlameLayer, landmarks_3d
    from mkdata.geometry.mesh import vertex_normals
    from mkdata.render.mesh_view import face_view
    from mkdata.render.render_back import render_back
    from mkdata.shading.sh import sh_shading
    from mkdata.synthetic import directional_sh, skin_albedo
    from mkdata.uv.layout import rasterize_layout

    layout = flame_layout(model)
    layer = layer or FlameLayer(model)
    g = torch.Generator().manual_seed(5)
    shape, expression = torch.randn(1, 300, generator=g), 0.5 * torch.randn(1, 100, generator=g)
    pose = torch.zeros(1, 5, 3)
    pose[0, 0] = torch.tensor([0.05, 0.25, 0.0])
    vertices, _ = layer(shape, expression, pose)
    scale, shift = torch.tensor(2400.0), torch.tensor([256.0, 280.0])
    truth = project(vertices[0], scale, shift)
    split = truth[torch.as_tensor(corner_vertices(model))].numpy().astype(np.float32)
    tris = torch.as_tensor(layout.triangles)
    normals = vertex_normals(torch.from_numpy(split).double(), tris).float().numpy()
    geometry = FaceGeometry(
        vertices=split,
        normals=normals,
        topology="flame2020",
        pose=HeadPose(np.eye(3), np.zeros(3), 1.0),
        score=1.0,
        box=(0, 0, 1, 1),
        faces_found=1,
        image_size=(512, 512),
        backend="flame",
    )
    view = face_view(geometry, layout)
    raster = rasterize_layout(view.layout, 256)
    texel_normals = F.normalize(
        raster.fragments.interpolate(torch.as_tensor(normals), tris), dim=-1
    ).permute(2, 0, 1)
    light = directional_sh(torch.tensor([0.3, -0.4, -0.85]), 0.8, 0.35, torch.ones(3))
    texture = (
        skin_albedo(raster, np.random.default_rng(0))
        * sh_shading(texel_normals[None], light[None])[0]
    ).clamp(0, 1) * raster.covered
    photo = render_back(texture, view, torch.full((3, 512, 512), 0.2)).image
    landmarks = project(landmarks_3d(model, vertices)[0], scale, shift)[:, :2].numpy()
    return {
        "layout": layout,
        "layer": layer,
        "truth": truth.numpy(),
        "landmarks": landmarks,
        "photo": photo,
    }
