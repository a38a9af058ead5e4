"""The FLAME 2020 model: files, linear blend skinning and the linear shape / albedo models.

Files read from ``--flame-dir`` (names as distributed; each may be absent except the model):

- ``generic_model.pkl``: ``v_template`` (5023, 3), ``f`` (9976, 3), ``shapedirs`` (5023, 3, 400:
  300 identity + 100 expression), ``posedirs`` (5023, 3, 36), ``J_regressor`` (5, 5023, sparse),
  ``weights`` (5023, 5), ``kintree_table`` (2, 5), read by :mod:`.unpickle` (no chumpy);
- ``FLAME_texture.npz``: ``mean`` (N, N, 3), ``tex_dir`` (N, N, 3, K), ``vt`` (Vt, 2), ``ft`` (F,
3);
- AlbedoMM's FLAME albedo (``albedoModel2020_FLAME_albedoPart.npz``): ``MU``, ``PC``, ``specMU``,
  ``specPC`` (images (N, N, 3) / (N, N, 3, K), or flattened);
- the landmark embedding (``landmark_embedding.npy`` as DECA saves it, or
  ``flame_static_embedding.pkl``): triangle indices and barycentric coordinates of 51 or 68
  landmarks;
- ``FLAME_masks.pkl``: vertex indices of FLAME's regions (face, lips, nose, forehead, eye_region,
  ...).

Geometry (paper Eq. 1): G_c = G + B_id alpha + B_ex beta, posed by linear blend skinning with pose
correctives. Albedo: D_c = (D + B_d gamma) (.) C_gain + C_bias, specular S_c = S + B_s delta.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mkdata.errors import ConfigError
from mkdata.geometry.flame.unpickle import load_npy_object, load_pickle

MODEL_FILE = "generic_model.pkl"
TEXTURE_FILE = "FLAME_texture.npz"
ALBEDO_FILES = ("albedoModel2020_FLAME_albedoPart.npz", "FLAME_albedo_from_BFM.npz")
LANDMARK_FILES = ("landmark_embedding.npy", "flame_static_embedding.pkl")
MASKS_FILE = "FLAME_masks.pkl"
MODEL_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")


@dataclass(frozen=True, eq=False)
class FlameModel:
    """FLAME's arrays (float32 / int64 NumPy). ``n_shape``/``n_expression``: identity and
    expression components (300 + 100 in FLAME 2020; the paper uses 200 + 100)."""

    v_template: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    j_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    n_shape: int
    n_expression: int
    texture: dict | None = None
    albedo: dict | None = None
    landmarks: dict | None = None
    masks: dict = field(default_factory=dict)
    source: str = ""

    @property
    def n_vertices(self) -> int:
        return int(len(self.v_template))


def _image_basis(mean, basis, name, path) -> tuple[np.ndarray, np.ndarray]:
    mean = np.asarray(mean, np.float32)
    basis = np.asarray(basis, np.float32)
    if mean.ndim == 4 and mean.shape[0] == 1:
        mean = mean[0]
    if mean.ndim == 1 or mean.ndim == 2 and 3 not in mean.shape[-1:]:
        size = int(round(np.sqrt(mean.size / 3)))
        if size * size * 3 != mean.size:
            raise ConfigError(f"{name}: cannot read a square RGB texture from {mean.shape}", path)
        mean = mean.reshape(size, size, 3)
        basis = basis.reshape(size, size, 3, -1)
    if basis.ndim == 4 and basis.shape[:3] != mean.shape:
        raise ConfigError(f"{name}: basis {basis.shape} does not fit the mean {mean.shape}", path)
    return mean, basis


def load_flame(folder: str | Path, *, n_shape: int = 300, n_expression: int = 100) -> FlameModel:
    """Load the FLAME files of ``folder`` (see the module docstring).

    Raises:
        ConfigError: a file is missing, malformed, holds a refused pickle global, or its arrays
            have the wrong keys or shapes.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError("--flame-dir is not a folder", folder)
    model_path = folder / MODEL_FILE
    data = load_pickle(model_path)
    if not isinstance(data, dict):
        raise ConfigError("the model pickle does not hold a dict", model_path)
    missing = [k for k in MODEL_KEYS if k not in data]
    if missing:
        raise ConfigError(f"the model lacks {missing}", model_path)
    v = np.asarray(data["v_template"], np.float32)
    shapedirs = np.asarray(data["shapedirs"], np.float32)
    if v.ndim != 2 or v.shape[1] != 3 or shapedirs.shape[:2] != v.shape:
        raise ConfigError(
            f"v_template {v.shape} / shapedirs {shapedirs.shape} are not FLAME-shaped", model_path
        )
    total = shapedirs.shape[2]
    if total <= 100:
        raise ConfigError(
            f"shapedirs has {total} components; FLAME has identity components then 100 expression "
            "ones",
            model_path,
        )
    shape_total = total - 100  # FLAME 2020: 300 identity, then 100 expression components
    n_shape, n_expression = min(n_shape, shape_total), min(n_expression, 100)
    identity = shapedirs[:, :, :n_shape]
    expression = shapedirs[:, :, shape_total : shape_total + n_expression]
    kintree = np.asarray(data["kintree_table"], np.int64)
    parents = kintree[0].copy()
    parents[0] = -1
    j_regressor = np.asarray(data["J_regressor"], np.float32)
    if j_regressor.shape != (len(parents), len(v)):
        raise ConfigError(
            f"J_regressor is {j_regressor.shape}, expected {(len(parents), len(v))}", model_path
        )
    texture = None
    if (folder / TEXTURE_FILE).is_file():
        with np.load(folder / TEXTURE_FILE, allow_pickle=False) as t:
            mean, basis = _image_basis(t["mean"], t["tex_dir"], TEXTURE_FILE, folder / TEXTURE_FILE)
            texture = {
                "mean": mean,
                "basis": basis,
                "vt": np.asarray(t["vt"], np.float64),
                "ft": np.asarray(t["ft"], np.int64),
            }
    albedo = None
    for name in ALBEDO_FILES:
        if (folder / name).is_file():
            with np.load(folder / name, allow_pickle=False) as a:
                mean, basis = _image_basis(a["MU"], a["PC"], name, folder / name)
                spec_mean, spec_basis = _image_basis(a["specMU"], a["specPC"], name, folder / name)
                albedo = {
                    "mean": mean,
                    "basis": basis,
                    "spec_mean": spec_mean,
                    "spec_basis": spec_basis,
                    "file": name,
                }
            break
    landmarks = None
    for name in LANDMARK_FILES:
        path = folder / name
        if path.is_file():
            raw = load_npy_object(path) if path.suffix == ".npy" else load_pickle(path)
            landmarks = _landmark_embedding(raw, path)
            break
    masks = {}
    if (folder / MASKS_FILE).is_file():
        raw = load_pickle(folder / MASKS_FILE)
        masks = {str(k): np.asarray(v, np.int64) for k, v in dict(raw).items()}
    return FlameModel(
        v,
        np.asarray(data["f"], np.int64),
        np.concatenate([identity, expression], axis=2),
        np.asarray(data["posedirs"], np.float32),
        j_regressor,
        np.asarray(data["weights"], np.float32),
        parents,
        n_shape,
        n_expression,
        texture,
        albedo,
        landmarks,
        masks,
        str(folder),
    )


def _landmark_embedding(raw, path) -> dict:
    if isinstance(raw, np.ndarray) and raw.dtype == object:
        raw = raw.item()
    if not isinstance(raw, dict):
        raise ConfigError("the landmark embedding is not a dict", path)
    for faces_key, bary_key in (
        ("full_lmk_faces_idx", "full_lmk_bary_coords"),
        ("static_lmk_faces_idx", "static_lmk_bary_coords"),
        ("lmk_face_idx", "lmk_b_coords"),
    ):
        if faces_key in raw and bary_key in raw:
            faces = np.asarray(raw[faces_key], np.int64).reshape(-1)
            bary = np.asarray(raw[bary_key], np.float32).reshape(-1, 3)
            if len(faces) != len(bary):
                raise ConfigError(f"{faces_key} and {bary_key} differ in length", path)
            return {"faces": faces, "bary": bary, "kind": faces_key}
    raise ConfigError(f"no landmark arrays in the embedding (keys {sorted(raw)})", path)


# ----------------------------------------------------------------------------------- geometry


def rodrigues(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle vectors -> (..., 3, 3) rotation matrices."""
    angle = axis_angle.norm(dim=-1, keepdim=True).clamp(min=1e-8)
    axis = axis_angle / angle
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).view(*axis.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(k)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    return eye + s * k + (1 - c) * (k @ k)


class FlameLayer(torch.nn.Module):
    """FLAME as a differentiable function: shape, expression and joint poses -> vertices.

    ``forward(shape (B, n_shape), expression (B, n_expression), pose (B, J, 3) axis-angle)``
    returns (B, V, 3) vertices and (B, J, 3) joints, in FLAME's frame (metres, y up, z forward).
    """

    def __init__(self, model: FlameModel, device="cpu") -> None:
        super().__init__()
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=device)  # noqa: E731
        self.register_buffer("v_template", t(model.v_template))
        self.register_buffer("shapedirs", t(model.shapedirs))
        self.register_buffer(
            "posedirs", t(model.posedirs).reshape(model.n_vertices * 3, -1).T.contiguous()
        )
        self.register_buffer("j_regressor", t(model.j_regressor))
        self.register_buffer("weights", t(model.weights))
        self.parents = [int(p) for p in model.parents]
        self.n_shape, self.n_expression = model.n_shape, model.n_expression

    def forward(self, shape: torch.Tensor, expression: torch.Tensor, pose: torch.Tensor):
        batch = shape.shape[0]
        coeffs = torch.cat([shape, expression], dim=1)
        v_shaped = self.v_template + torch.einsum("bk,vck->bvc", coeffs, self.shapedirs)
        joints = torch.einsum("jv,bvc->bjc", self.j_regressor, v_shaped)
        rot = rodrigues(pose)  # (B, J, 3, 3)
        eye = torch.eye(3, device=pose.device, dtype=pose.dtype)
        pose_feature = (rot[:, 1:] - eye).reshape(batch, -1)
        v_posed = v_shaped + (pose_feature @ self.posedirs).view(batch, -1, 3)
        transforms = []
        for j, parent in enumerate(self.parents):
            local = torch.zeros(batch, 4, 4, device=pose.device, dtype=pose.dtype)
            local[:, :3, :3] = rot[:, j]
            offset = joints[:, j] - (joints[:, parent] if parent >= 0 else 0)
            local[:, :3, 3] = offset
            local[:, 3, 3] = 1
            transforms.append(local if parent < 0 else transforms[parent] @ local)
        world = torch.stack(transforms, dim=1)  # (B, J, 4, 4)
        posed_joints = world[:, :, :3, 3]
        rest = torch.einsum("bjik,bjk->bji", world[:, :, :3, :3], joints)
        world = world.clone()
        world[:, :, :3, 3] = world[:, :, :3, 3] - rest
        blend = torch.einsum("vj,bjik->bvik", self.weights, world)
        homo = torch.cat([v_posed, torch.ones_like(v_posed[..., :1])], dim=-1)
        vertices = torch.einsum("bvik,bvk->bvi", blend, homo)[..., :3]
        return vertices, posed_joints


def landmarks_3d(model: FlameModel, vertices: torch.Tensor) -> torch.Tensor:
    """(B, L, 3) landmark positions from the landmark embedding (barycentric on triangles)."""
    if model.landmarks is None:
        raise ConfigError(
            "this FLAME folder has no landmark embedding (landmark_embedding.npy)", model.source
        )
    tri = torch.as_tensor(model.faces[model.landmarks["faces"]], device=vertices.device)
    bary = torch.as_tensor(model.landmarks["bary"], device=vertices.device, dtype=vertices.dtype)
    return (vertices[:, tri] * bary[None, :, :, None]).sum(2)


def albedo_texture(
    model: FlameModel, gamma: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """D = D_mean + B_d gamma and S = S_mean + B_s (zero) as (N, N, 3) arrays (AlbedoMM, or
    FLAME_texture scaled to [0, 1] when AlbedoMM is absent)."""
    if model.albedo is not None:
        mean, basis = model.albedo["mean"], model.albedo["basis"]
        spec = model.albedo["spec_mean"]
    elif model.texture is not None:
        mean, basis = model.texture["mean"] / 255.0, model.texture["basis"] / 255.0
        spec = np.full_like(mean, 0.3)
    else:
        raise ConfigError(
            "no albedo model (AlbedoMM) or FLAME_texture.npz in the FLAME folder", model.source
        )
    d = mean if gamma is None else mean + basis[..., : len(gamma)] @ np.asarray(gamma, np.float32)
    return np.clip(d, 0, 1), np.clip(spec, 0, 1)
