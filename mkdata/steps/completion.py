"""Step 2a, UV completion (paper Sec. 3.2): T_u -> completed texture T_f.

Default completer (no trained network): work in the shading-normalised domain
Q = (T_u - R_c^s) / D_c^S (an albedo estimate, so that mirroring does not copy the lighting of
the other side), then

0. keep: texels the photo shows (``sampled``: in the image, unoccluded, front-facing, on the
   image's label-map mask) keep their observed value, however grazing the angle; only hidden,
   occluded, off-image or masked-out texels are completed. Without a label map ``sampled`` is
   None and texels seen badly are completed as below;
1. mirror: those of them seen badly (visibility < ``good``) take the mirror texel's value, weighted
by
   both visibilities, where the mirror side was seen better;
2. fill: what is still unseen is filled smoothly from its surroundings (push-pull pyramid, then
   Jacobi relaxation of the Laplace equation on the filled texels), so the seam is continuous;
3. back: T_f = Q (.) D_c^S + R_c^s, with the shading of the texel where the value lands.

A learned completer (a network trained self-supervised on observed textures with random masks, as
DSD-GAN is) plugs in through the :class:`Completer` interface; this release ships the default only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F

from mkdata.errors import ConfigError
from mkdata.steps.coarse import CoarseMaterials
from mkdata.uv.layout import UVRaster


@dataclass(frozen=True)
class Completion:
    """What step 2a returns.

    Attributes:
        texture: (3, N, N) T_f, linear RGB, defined on every face texel.
        observed: (N, N) bool, texels whose value comes from the photo (visibility >= ``seen``).
        mirrored: (N, N) bool, texels that took their value (wholly or partly) from the mirror side.
        filled: (N, N) bool, face texels not observed (mirrored or smoothly filled).
        method: name of the completer.
    """

    texture: torch.Tensor
    observed: torch.Tensor
    mirrored: torch.Tensor
    filled: torch.Tensor
    method: str


@runtime_checkable
class Completer(Protocol):
    """Interface of a UV completer."""

    name: str

    def complete(
        self,
        observed: torch.Tensor,
        visibility: torch.Tensor,
        raster: UVRaster,
        coarse: CoarseMaterials,
        sampled: torch.Tensor | None = None,
    ) -> Completion: ...


def push_pull_fill(
    values: torch.Tensor, known: torch.Tensor, domain: torch.Tensor, relax: int = 30
) -> torch.Tensor:
    """Fill (C, N, N) ``values`` outside ``known`` (N, N) inside ``domain`` smoothly.

    Push-pull: known values are averaged down a pyramid and pulled back up into the unknown
    texels; then ``relax`` Jacobi steps of the Laplace equation smooth the filled texels only
    (known ones stay fixed, so the fill meets them without a seam).
    """
    w = known.to(values.dtype)[None, None]
    v = (values * known)[None]
    pyramid = [(v, w)]
    while min(v.shape[-2:]) > 1 and bool((w == 0).any()):
        v = F.avg_pool2d(v, 2, ceil_mode=True)
        w = F.avg_pool2d(w, 2, ceil_mode=True)
        pyramid.append((v, w))
    filled = pyramid[-1][0] / pyramid[-1][1].clamp(min=1e-8)
    for v, w in reversed(pyramid[:-1]):
        up = F.interpolate(filled, size=v.shape[-2:], mode="bilinear", align_corners=False)
        own = v / w.clamp(min=1e-8)
        filled = torch.where(w > 0.999, own, w * own + (1 - w) * up)
    out = torch.where(known[None, None], values[None], filled)
    free = (domain & ~known)[None, None]
    for _ in range(relax):
        # the mean of the four neighbours, summed in the order a 3 x 3 convolution with the
        # kernel [[0, 1/4, 0], [1/4, 0, 1/4], [0, 1/4, 0]] sums them (the same values, bit for
        # bit on the CPU), as slices: a depthwise convolution of this size takes about twice as
        # long (benchmarks/bench_kernels.py --only relax)
        p = F.pad(out, (1, 1, 1, 1), mode="replicate")
        avg = (
            0.25 * p[..., :-2, 1:-1]
            + 0.25 * p[..., 1:-1, :-2]
            + 0.25 * p[..., 1:-1, 2:]
            + 0.25 * p[..., 2:, 1:-1]
        )
        out = torch.where(free, avg, out)
    return out[0]


@dataclass(frozen=True)
class MirrorCompleter:
    """The default completer: mirror in the shading-normalised domain, then a smooth fill.

    Attributes:
        seen: visibility above which a texel counts as observed.
        good: visibility above which a texel keeps its own value (no mirror blending).
        relax: Jacobi steps of the smooth fill.
        keep_sampled: keep the observed value of every texel the photo shows (``sampled``), not
            only of those with visibility >= ``good``. Off, grazing and mask-border texels are
            replaced by the mirror side or the fill, which moves the texture away from the photo
            (Table 1 SSIM 0.953 instead of 0.988 for T_f itself at 512, benchmarks/eval_table1.py).
    """

    seen: float = 0.05
    good: float = 0.5
    relax: int = 40
    keep_sampled: bool = True
    name: str = "mirror"

    def complete(
        self,
        observed: torch.Tensor,
        visibility: torch.Tensor,
        raster: UVRaster,
        coarse: CoarseMaterials,
        sampled: torch.Tensor | None = None,
    ) -> Completion:
        face = raster.covered
        shading = coarse.diffuse_shading.clamp(min=0.05)
        albedo = ((observed - coarse.specular) / shading).clamp(0, 2)
        mirrored_albedo, reach = raster.mirror(albedo)
        mirrored_vis, _ = raster.mirror(visibility[None])
        mirrored_vis = mirrored_vis[0] * reach
        keep = visibility >= self.good
        seen = visibility >= self.seen
        if self.keep_sampled and sampled is not None:
            keep, seen = keep | sampled, seen | sampled
        keep, seen = keep & face, seen & face
        own_w = visibility * (visibility >= self.seen)
        own_w = torch.where(
            keep, own_w.clamp(min=self.seen), own_w
        )  # kept texels are known to the fill
        blend = ~keep & (mirrored_vis > own_w) & face
        mirror_w = torch.where(blend, mirrored_vis, torch.zeros_like(mirrored_vis))
        total = own_w + mirror_w
        combined = (albedo * own_w + mirrored_albedo * mirror_w) / total.clamp(min=1e-6)
        known = (total >= self.seen) & face
        filled_albedo = push_pull_fill(combined, known, face, relax=self.relax)
        texture = (filled_albedo * shading + coarse.specular) * face
        texture = torch.where(keep[None], observed, texture)
        return Completion(
            texture=texture,
            observed=seen,
            mirrored=blend & (mirror_w >= self.seen),
            filled=face & ~seen,
            method=self.name,
        )


def load_completer(spec: str = "mirror") -> Completer:
    """A completer by name. ``mirror`` is the default (and, in this release, the only) one."""
    if spec == "mirror":
        return MirrorCompleter()
    raise ConfigError(
        f"unknown completer {spec!r}: this release has the 'mirror' completer; learned completers "
        "plug in through mkdata.steps.completion.Completer"
    )
