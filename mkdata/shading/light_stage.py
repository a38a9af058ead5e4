"""The virtual light stage (paper Sec. 3.1): 20 directional lights on the faces of a regular
icosahedron, each with an intensity and a Blinn-Phong shininess, directions free to move a little.

Specular shading S^S(n) = sum_i I_i max(0, n . h_i)^rho_i [n . l_i > 0], with h_i the half vector
between the light direction l_i and the view direction v = (0, 0, -1) (towards the camera, image
frame). The specular reconstruction is R^s = S (.) S^S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

VIEW_DIRECTION = (0.0, 0.0, -1.0)
# log of the smallest Blinn-Phong lobe computed (see blinn_phong)
LOBE_FLOOR = -80.0


def icosahedron_directions(*, device=None, dtype=torch.float32) -> torch.Tensor:
    """(20, 3) unit directions to the face centres of a regular icosahedron (deterministic
    order)."""
    phi = (1 + math.sqrt(5)) / 2
    verts = []
    for a in (-1.0, 1.0):
        for b in (-phi, phi):
            verts += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    v = torch.tensor(verts, dtype=torch.float64)
    v = F.normalize(v, dim=1)
    edge = 2 / math.sqrt(phi * math.sqrt(5))  # edge length of the unit-circumradius icosahedron
    faces = []
    for i in range(12):
        for j in range(i + 1, 12):
            for k in range(j + 1, 12):
                d = [torch.dist(v[i], v[j]), torch.dist(v[j], v[k]), torch.dist(v[i], v[k])]
                if all(abs(float(x) - edge) < 1e-6 for x in d):
                    faces.append((i, j, k))
    centres = F.normalize(v[torch.tensor(faces)].mean(1), dim=1)
    # order: towards the camera first (most negative z), then by angle, for readable parameters
    order = sorted(
        range(len(centres)),
        key=lambda i: (
            round(float(centres[i, 2]), 6),
            float(torch.atan2(centres[i, 1], centres[i, 0])),
        ),
    )
    return centres[order].to(device=device, dtype=dtype)


class _BlinnPhong(torch.autograd.Function):
    """sum_i I_i exp(rho_i log clamp(n . h_i, 1e-6, 1)) [n . l_i > 0] with a hand-written backward
    pass: the lobes are kept from the forward pass and every gradient is a product of them, so the
    (B, L, H, W) lobe maps are read a few times instead of the two dozen passes autograd makes over
    them (the coarse fit's largest cost)."""

    @staticmethod
    def forward(ctx, normals, half, lit_side, intensities, shininess):
        n_dot_h = torch.einsum("bchw,blc->blhw", normals, half)
        # the gradient passes where 1e-6 <= n . h <= 1, as through the two clamps it replaces
        passes = (n_dot_h >= 1e-6) & (n_dot_h <= 1.0)
        clamped = n_dot_h.clamp(1e-6, 1.0)
        log_ndh = clamped.log()
        exponent = log_ndh * shininess[..., None, None]
        # a lobe under e^-80 is zero beside any shading float32 can add it to; exp of a float32
        # below about -88 (a zero or subnormal result) takes CPUs about 100 times as long as a
        # normal one, and with rho in the hundreds most texels are there
        lit = lit_side & (exponent > LOBE_FLOOR)
        lobe = exponent.clamp_(min=LOBE_FLOOR).exp_().mul_(lit)
        ctx.save_for_backward(normals, half, intensities, shininess, lobe, clamped, log_ndh, passes)
        return torch.einsum("blhw,bl->bhw", lobe, intensities)[:, None]

    @staticmethod
    def backward(ctx, grad):
        normals, half, intensities, shininess, lobe, clamped, log_ndh, passes = ctx.saved_tensors
        weighted = lobe * grad  # (B, L, H, W): d S / d I_i per texel
        d_intensities = weighted.sum((2, 3))
        weighted.mul_(intensities[..., None, None])  # d S / d lobe_i times the lobe
        d_shininess = (weighted * log_ndh).sum((2, 3))
        # d lobe / d (n . h) = rho lobe / (n . h) inside the clamps
        d_ndh = weighted.mul_(shininess[..., None, None]).div_(clamped).mul_(passes)
        d_normals = torch.einsum("blhw,blc->bchw", d_ndh, half)
        d_half = torch.einsum("blhw,bchw->blc", d_ndh, normals)
        return d_normals, d_half, None, d_intensities, d_shininess


def blinn_phong(
    normals: torch.Tensor,
    directions: torch.Tensor,
    intensities: torch.Tensor,
    shininess: torch.Tensor,
) -> torch.Tensor:
    """Specular shading of normal maps under a set of directional lights.

    Args:
        normals: (B, 3, H, W) unit normals (image frame).
        directions: (B, L, 3) unit directions towards the lights.
        intensities: (B, L) non-negative light intensities.
        shininess: (B, L) Blinn-Phong exponents rho (> 0).

    Returns:
        (B, 1, H, W) specular shading S^S (one channel: the lights are white).
    """
    view = torch.tensor(VIEW_DIRECTION, device=normals.device, dtype=normals.dtype)
    half = F.normalize(directions + view, dim=-1)  # (B, L, 3)
    with torch.no_grad():  # which side of each light a texel faces: no gradient
        lit_side = torch.einsum("bchw,blc->blhw", normals, directions) > 0
    return _BlinnPhong.apply(normals, half, lit_side, intensities, shininess)


@dataclass(frozen=True)
class LightStage:
    """Light-stage parameters of one image (the fitted values, not the raw optimiser variables).

    Attributes:
        directions: (20, 3) unit light directions (image frame).
        intensities: (20,) intensities L_i.
        shininess: (20,) exponents rho.
        base_directions: (20, 3) the icosahedron directions they started from.
    """

    directions: torch.Tensor
    intensities: torch.Tensor
    shininess: torch.Tensor
    base_directions: torch.Tensor

    def shading(self, normals: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normals -> (B, 1, H, W) specular shading."""
        b = normals.shape[0]
        return blinn_phong(
            normals,
            self.directions.expand(b, -1, -1),
            self.intensities.expand(b, -1),
            self.shininess.expand(b, -1),
        )

    def to_dict(self) -> dict:
        return {
            "directions": self.directions.tolist(),
            "intensities": self.intensities.tolist(),
            "shininess": self.shininess.tolist(),
            "base_directions": self.base_directions.tolist(),
            "frame": "image: x right, y down, z away from the camera; view direction (0, 0, -1)",
        }

    @classmethod
    def from_dict(cls, data: dict) -> LightStage:
        t = lambda k: torch.tensor(data[k], dtype=torch.float32)  # noqa: E731
        return cls(t("directions"), t("intensities"), t("shininess"), t("base_directions"))
