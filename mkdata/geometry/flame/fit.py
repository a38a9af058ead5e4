"""Fitting FLAME to a portrait: MediaPipe's landmarks mapped onto FLAME's landmark embedding, then
shape, expression, jaw and head pose under a weak-perspective camera (paper Sec. 3.1:
omega_lan 5, omega_reg 3e-4 with alpha 1.0 on identity and beta 0.8 on expression).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mkdata.geometry.flame.model import FlameLayer, FlameModel, landmarks_3d
from mkdata.optim import adam
from mkdata.runtime import rebalance

#: MediaPipe FaceMesh vertex for each of the 68 iBUG landmarks (contour 0-16, brows 17-26, nose
#: 27-35, eyes 36-47, mouth 48-67), the correspondence commonly used between the two.
MEDIAPIPE_TO_IBUG68 = (
    162,
    234,
    93,
    58,
    172,
    136,
    149,
    148,
    152,
    377,
    378,
    365,
    397,
    288,
    323,
    454,
    389,
    71,
    63,
    105,
    66,
    107,
    336,
    296,
    334,
    293,
    301,
    168,
    197,
    5,
    4,
    75,
    97,
    2,
    326,
    305,
    33,
    160,
    158,
    133,
    153,
    144,
    362,
    385,
    387,
    263,
    373,
    380,
    61,
    39,
    37,
    0,
    267,
    269,
    291,
    405,
    314,
    17,
    84,
    181,
    78,
    82,
    13,
    312,
    308,
    317,
    14,
    87,
)


def mediapipe_landmarks(model: FlameModel, mesh_points: np.ndarray) -> np.ndarray:
    """The landmarks of ``model``'s embedding (68 or the 51 inner ones) from MediaPipe's mesh."""
    index = np.asarray(MEDIAPIPE_TO_IBUG68)
    n = len(model.landmarks["faces"])
    if n == 51:
        index = index[17:]
    elif n != 68:
        raise ValueError(f"landmark embedding has {n} landmarks; 51 or 68 are supported")
    return np.asarray(mesh_points)[index]


@dataclass(frozen=True)
class FlameFitSettings:
    iterations: int = 300
    lr: float = 0.02
    n_shape: int = 200
    n_expression: int = 100
    w_landmark: float = 5.0
    w_reg: float = 3e-4
    alpha: float = 1.0
    beta: float = 0.8


@dataclass(frozen=True, eq=False)
class FlameFit:
    """Attributes: shape (n_shape,), expression, pose (J, 3) axis-angle with the global rotation
    first, scale and translation (2,) of the weak-perspective camera (pixels per metre, pixels),
    vertices (V, 3) in the image frame (pixels; z away from the camera), landmark error (pixels)."""

    shape: np.ndarray
    expression: np.ndarray
    pose: np.ndarray
    scale: float
    translation: np.ndarray
    vertices: np.ndarray
    landmark_error: float


def project(vertices: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """FLAME frame (y up, z to the viewer) -> image frame (x right, y down, z away), weak
    perspective."""
    flip = torch.tensor([1.0, -1.0, -1.0], dtype=vertices.dtype, device=vertices.device)
    out = vertices * flip * scale
    return torch.cat([out[..., :2] + translation, out[..., 2:]], dim=-1)


def posed(layer: FlameLayer, model: FlameModel, shape, expression, pose, log_scale, translation):
    """Image-frame vertices (V, 3) and landmarks (L, 2) of one face; ``shape`` (1, n <= n_shape)
    and ``expression`` (1, m <= n_expression) are padded with zeros to the model's counts."""
    pad = lambda c, n: torch.cat([c, c.new_zeros(1, n - c.shape[1])], 1)  # noqa: E731
    vertices, _ = layer(pad(shape, model.n_shape), pad(expression, model.n_expression), pose)
    scale = log_scale.exp()
    return project(vertices[0], scale, translation), project(
        landmarks_3d(model, vertices)[0], scale, translation
    )[:, :2]


def fit_landmarks(
    model: FlameModel,
    target: np.ndarray,
    settings: FlameFitSettings = FlameFitSettings(),
    device="cpu",
    layer: FlameLayer | None = None,
) -> FlameFit:
    """Fit to (L, 2) image landmarks (pixels) of the model's embedding (``layer``: a FlameLayer of
    ``model`` to reuse across images)."""
    layer = layer or FlameLayer(model, device=device)
    target_t = torch.as_tensor(np.asarray(target, np.float32)[:, :2], device=device)
    n_shape = min(settings.n_shape, model.n_shape)
    n_expr = min(settings.n_expression, model.n_expression)
    joints = len(model.parents)
    shape = torch.zeros(1, n_shape, device=device, requires_grad=True)
    expression = torch.zeros(1, n_expr, device=device, requires_grad=True)
    pose = torch.zeros(1, joints, 3, device=device, requires_grad=True)
    # initial camera from the extents of the landmarks and of the mean face's
    with torch.no_grad():
        v0, _ = layer(
            torch.zeros(1, model.n_shape, device=device),
            torch.zeros(1, model.n_expression, device=device),
            torch.zeros(1, joints, 3, device=device),
        )
        l0 = landmarks_3d(model, v0)[0]
        s0 = (target_t.std(0).norm() / l0[:, :2].std(0).norm()).clamp(min=1e-3)
    log_scale = torch.log(s0).clone().requires_grad_(True)
    translation = (
        (target_t.mean(0) - project(l0, s0, torch.zeros(2, device=device))[:, :2].mean(0))
        .clone()
        .requires_grad_(True)
    )
    optimiser = adam([shape, expression, pose, log_scale, translation], settings.lr)
    size = float(target_t.std(0).norm())

    for step in range(settings.iterations):
        rebalance()
        optimiser.zero_grad()
        _, points = posed(layer, model, shape, expression, pose, log_scale, translation)
        landmark = ((points - target_t).norm(dim=-1) / size).mean()
        reg = (
            settings.alpha * shape.pow(2).sum()
            + settings.beta * expression.pow(2).sum()
            + pose[:, 1:].pow(2).sum()
        )
        loss = settings.w_landmark * landmark + settings.w_reg * reg
        loss.backward()
        optimiser.step()
        if step == settings.iterations // 2:  # the camera first, then finer steps
            for group in optimiser.param_groups:
                group["lr"] = settings.lr * 0.3
    with torch.no_grad():
        image_vertices, lm = posed(layer, model, shape, expression, pose, log_scale, translation)
        error = float((lm - target_t).norm(dim=-1).mean())
    return FlameFit(
        shape.detach()[0].cpu().numpy(),
        expression.detach()[0].cpu().numpy(),
        pose.detach()[0].cpu().numpy(),
        float(log_scale.detach().exp()),
        translation.detach().cpu().numpy(),
        image_vertices.cpu().numpy(),
        error,
    )
