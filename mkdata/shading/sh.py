"""Second-order spherical-harmonics Lambertian shading with 27 coefficients (9 per colour channel).

The basis is the real SH basis up to l = 2 with the Lambertian attenuation factors
(a0, a1, a2) = (pi, 2 pi / 3, pi / 4) folded in (Ramamoorthi and Hanrahan 2001), so that diffuse
shading is simply ``D^S(n) = sum_k L_k Y_k(n)``. The order of the 9 functions is

    Y0 = a0 c0,  Y1..3 = a1 c1 (x, y, z),
    Y4 = a2 c2 x y,  Y5 = a2 c2 y z,  Y6 = a2 c2 / (2 sqrt 3) (3 z^2 - 1),
    Y7 = a2 c2 x z,  Y8 = a2 c2 / 2 (x^2 - y^2)

with c0 = 1 / sqrt(4 pi), c1 = sqrt(3 / (4 pi)), c2 = sqrt(15 / (4 pi)), and (x, y, z) the unit
normal
in the image frame. Coefficients are stored as (B, 3, 9): channel-major, R G B.
"""

from __future__ import annotations

import math

import torch

_A0, _A1, _A2 = math.pi, 2 * math.pi / 3, math.pi / 4
_C0 = 1 / math.sqrt(4 * math.pi)
_C1 = math.sqrt(3 / (4 * math.pi))
_C2 = math.sqrt(15 / (4 * math.pi))
#: Value of the constant basis function; L0 = 1 / DC gives unit shading everywhere.
DC = _A0 * _C0


def sh_basis(normals: torch.Tensor) -> torch.Tensor:
    """Evaluate the 9 Lambertian SH functions.

    Args:
        normals: (..., 3) unit normals (image frame).

    Returns:
        (..., 9) basis values.
    """
    x, y, z = normals.unbind(-1)
    one = torch.ones_like(x)
    return torch.stack(
        [
            DC * one,
            _A1 * _C1 * x,
            _A1 * _C1 * y,
            _A1 * _C1 * z,
            _A2 * _C2 * x * y,
            _A2 * _C2 * y * z,
            _A2 * _C2 / (2 * math.sqrt(3)) * (3 * z * z - 1),
            _A2 * _C2 * x * z,
            _A2 * _C2 / 2 * (x * x - y * y),
        ],
        dim=-1,
    )


def sh_shading(normals: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
    """Diffuse shading D^S of normal maps under SH lighting.

    Args:
        normals: (B, 3, H, W) unit normal maps (image frame).
        coefficients: (B, 3, 9) SH lighting L^sh (27 values per image), linear RGB.

    Returns:
        (B, 3, H, W) diffuse shading, linear RGB (may be negative for implausible lights).
    """
    if normals.ndim != 4 or normals.shape[1] != 3:
        raise ValueError(f"normals must be (B, 3, H, W), got {tuple(normals.shape)}")
    if coefficients.shape[-2:] != (3, 9):
        raise ValueError(f"coefficients must be (B, 3, 9), got {tuple(coefficients.shape)}")
    batch = max(normals.shape[0], coefficients.shape[0])  # either may be shared by a batch
    return _SHShading.apply(normals.expand(batch, -1, -1, -1), coefficients.expand(batch, -1, -1))


def one_light_colour(coefficients: torch.Tensor) -> torch.Tensor:
    """SH lighting of one colour: every channel's directional bands are the channels' mean bands
    scaled by the channel's share of the DC term,

        L_c,k = (L_c,0 / mean_c' L_c',0) * mean_c' L_c',k   for k = 1..8,

    so that the shading D^S(N) changes in brightness with the normal but not in chromaticity
    (the light's colour is the DC's). Idempotent; differentiable.

    Args:
        coefficients: (..., 3, 9) SH lighting, linear RGB.

    Returns:
        (..., 3, 9), the same DC terms.
    """
    if coefficients.shape[-2:] != (3, 9):
        raise ValueError(f"coefficients must be (..., 3, 9), got {tuple(coefficients.shape)}")
    dc = coefficients[..., :1]
    share = dc / dc.mean(-2, keepdim=True).clamp(min=1e-6)
    bands = coefficients[..., 1:].mean(-2, keepdim=True)
    return torch.cat([dc, share * bands], -1)


# the constants of the 8 non-constant basis functions Y1..Y8 (Y0 is DC)
_K1, _K4 = _A1 * _C1, _A2 * _C2
_K6, _K8 = _A2 * _C2 / (2 * math.sqrt(3)), _A2 * _C2 / 2


def _basis_maps(normals: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) normals -> (B, 8, H, W) the basis maps Y1..Y8, channel-first (written in
    place into one tensor: no stacking copy)."""
    x, y, z = normals.unbind(1)
    basis = normals.new_empty(normals.shape[0], 8, *normals.shape[2:])
    y1, y2, y3, y4, y5, y6, y7, y8 = basis.unbind(1)
    torch.mul(x, _K1, out=y1)
    torch.mul(y, _K1, out=y2)
    torch.mul(z, _K1, out=y3)
    torch.mul(x, y, out=y4).mul_(_K4)
    torch.mul(y, z, out=y5).mul_(_K4)
    torch.mul(z, z, out=y6).mul_(3 * _K6).sub_(_K6)
    torch.mul(x, z, out=y7).mul_(_K4)
    torch.mul(x, x, out=y8).sub_(y * y).mul_(_K8)
    return basis


class _SHShading(torch.autograd.Function):
    """D^S = sum_k L_ck Y_k(n) as one (3, 8) x (8, H W) product per image, with the gradient
    with respect to the normals written out from dY_k/dn (a third of the maps autograd keeps)."""

    @staticmethod
    def forward(ctx, normals, coefficients):
        b, _, h, w = normals.shape
        basis = _basis_maps(normals)
        shading = torch.bmm(coefficients[..., 1:], basis.view(b, 8, h * w)).view(b, 3, h, w)
        ctx.save_for_backward(normals, basis, coefficients)
        return shading + DC * coefficients[..., :1, None]

    @staticmethod
    def backward(ctx, grad):
        normals, basis, coefficients = ctx.saved_tensors
        b, _, h, w = normals.shape
        flat = grad.reshape(b, 3, h * w)
        grad_normals = grad_coefficients = None
        if ctx.needs_input_grad[1]:
            grad_coefficients = torch.cat(
                [
                    DC * flat.sum(-1, keepdim=True),
                    torch.bmm(flat, basis.view(b, 8, h * w).transpose(1, 2)),
                ],
                -1,
            )
        if ctx.needs_input_grad[0]:
            g = torch.bmm(coefficients[..., 1:].transpose(1, 2), flat).view(b, 8, h, w)
            x, y, z = normals.unbind(1)
            g1, g2, g3, g4, g5, g6, g7, g8 = g.unbind(1)
            grad_normals = normals.new_empty(normals.shape)
            gx, gy, gz = grad_normals.unbind(1)
            # dY/dx: K1 (Y1), K4 y (Y4), K4 z (Y7), 2 K8 x (Y8); dY/dy: K1, K4 x, K4 z (Y5),
            # -2 K8 y; dY/dz: K1, K4 y (Y5), 6 K6 z (Y6), K4 x (Y7)
            torch.mul(g4, y, out=gx).add_(g7 * z).mul_(_K4).add_(g1, alpha=_K1).add_(
                g8 * x, alpha=2 * _K8
            )
            torch.mul(g4, x, out=gy).add_(g5 * z).mul_(_K4).add_(g2, alpha=_K1).sub_(
                g8 * y, alpha=2 * _K8
            )
            torch.mul(g5, y, out=gz).add_(g7 * x).mul_(_K4).add_(g3, alpha=_K1).add_(
                g6 * z, alpha=6 * _K6
            )
        return grad_normals, grad_coefficients


def sh_uniform(
    batch: int = 1, level: float = 1.0, *, device=None, dtype=torch.float32
) -> torch.Tensor:
    """(B, 3, 9) coefficients of a uniform white environment giving shading ``level``."""
    c = torch.zeros(batch, 3, 9, device=device, dtype=dtype)
    c[..., 0] = level / DC
    return c


def dominant_direction(coefficients: torch.Tensor) -> torch.Tensor:
    """Unit direction (image frame) of the strongest shading of the first SH band.

    The luminance-weighted l = 1 coefficients are proportional to the direction of a dominant
    distant light. Input (B, 3, 9), output (B, 3).
    """
    weights = torch.tensor(
        [0.2126, 0.7152, 0.0722], device=coefficients.device, dtype=coefficients.dtype
    )
    first = torch.einsum("c,bck->bk", weights, coefficients[..., 1:4])
    return torch.nn.functional.normalize(first, dim=-1)


def fibonacci_sphere(n: int, *, device=None, dtype=torch.float32) -> torch.Tensor:
    """(n, 3) nearly uniform unit directions (golden-angle spiral)."""
    i = torch.arange(n, device=device, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    r = torch.sqrt((1 - z * z).clamp(min=0))
    phi = math.pi * (1 + math.sqrt(5)) * i
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1).to(dtype)


#: normals per block of :func:`fit_directional_light`'s sums
LIGHT_FIT_BLOCK = 512


def fit_directional_light(
    coefficients: torch.Tensor,
    normals: torch.Tensor,
    *,
    candidates: int = 600,
    weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float, float]:
    """The distant light (plus ambient) that best explains SH shading on a set of normals.

    Over a face, the constant, z and 3z^2 - 1 functions are nearly collinear (most normals face the
    camera), so the l = 1 band alone (:func:`dominant_direction`) is not identified; the shading on
    the normals that were actually seen is. This fits luminance(E(n)) ~ a + I max(0, n . d) by least
    squares over ``candidates`` directions d, then refines d around the best one.

    Args:
        coefficients: (3, 9) SH lighting.
        normals: (M, 3) unit normals (image frame) where the shading was observed.
        weights: optional (M,) weights.

    Returns:
        (d, I, a): unit direction towards the light, intensity and ambient.
    """
    weights_rgb = torch.tensor(
        [0.2126, 0.7152, 0.0722], dtype=torch.float64, device=coefficients.device
    )
    n = normals.to(torch.float64)
    target = sh_basis(n) @ (weights_rgb @ coefficients.to(torch.float64))  # (M,)
    w = (
        torch.ones(len(n), dtype=torch.float64, device=n.device)
        if weights is None
        else weights.to(torch.float64)
    )

    s_w, s_t, s_tt = w.sum(), (w * target).sum(), (w * target * target).sum()
    w_target = w * target

    def solve(dirs: torch.Tensor):
        # the least-squares (a, I) per direction from weighted sums over the normals, and the
        # residual from the same sums: one (M, D) product instead of a dozen (M, D) passes, made
        # in blocks of normals whose (block, D) lobes stay in the CPU's cache (3x faster at
        # M = 4096, D = 600 than one (M, D) pass)
        s_l = s_ll = s_lt = 0
        for start in range(0, len(n), LIGHT_FIT_BLOCK):
            block = slice(start, start + LIGHT_FIT_BLOCK)
            lobe = (n[block] @ dirs.T).clamp_(min=0)  # (block, D)
            s_l = s_l + w[block] @ lobe
            s_lt = s_lt + w_target[block] @ lobe
            s_ll = s_ll + w[block] @ lobe.mul_(lobe)
        det = (s_w * s_ll - s_l * s_l).clamp(min=1e-12)
        intensity = (s_w * s_lt - s_l * s_t) / det
        ambient = (s_t - intensity * s_l) / s_w
        resid = (
            s_tt
            - 2 * ambient * s_t
            - 2 * intensity * s_lt
            + ambient * ambient * s_w
            + 2 * ambient * intensity * s_l
            + intensity * intensity * s_ll
        )
        resid = torch.where(intensity > 0, resid, torch.full_like(resid, float("inf")))
        k = int(torch.argmin(resid))
        return dirs[k], float(intensity[k]), float(ambient[k])

    best, intensity, ambient = solve(
        fibonacci_sphere(candidates, device=n.device, dtype=torch.float64)
    )
    step = 2.0 / math.sqrt(candidates)
    for _ in range(5):
        local = torch.nn.functional.normalize(
            best + step * fibonacci_sphere(200, device=n.device, dtype=torch.float64), dim=-1
        )
        best, intensity, ambient = solve(torch.cat([best[None], local]))
        step /= 3
    return best.to(coefficients.dtype), intensity, ambient
