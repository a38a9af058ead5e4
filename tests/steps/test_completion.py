"""UV completion: the smooth fill and the shading-normalised mirror."""

from __future__ import annotations

import dataclasses

import torch

from mkdata.steps.completion import MirrorCompleter, load_completer, push_pull_fill
from mkdata.uv.layout import rasterize_layout


def test_fill_is_exact_for_a_linear_ramp():
    n = 64
    ramp = torch.linspace(0, 1, n).expand(n, n)[None].clone()
    known = torch.ones(n, n, dtype=torch.bool)
    known[20:40, 10:50] = False
    filled = push_pull_fill(ramp * known, known, torch.ones(n, n, dtype=torch.bool), relax=800)
    assert float((filled - ramp).abs().max()) < 0.02
    assert torch.equal(filled[:, known], ramp[:, known])


def test_relaxation_equals_the_four_neighbour_convolution():
    """The Jacobi steps are slices summed in a convolution's order: the same fill, bit for bit, as
    the 3 x 3 depthwise convolution they replace."""
    import torch.nn.functional as F

    torch.manual_seed(0)
    n, relax = 48, 5
    values = torch.rand(3, n, n)
    known = torch.rand(n, n) > 0.6
    domain = torch.ones(n, n, dtype=torch.bool)
    domain[:, :4] = False
    filled = push_pull_fill(values, known, domain, relax=relax)
    start = push_pull_fill(values, known, domain, relax=0)[None]
    kernel = torch.tensor([[0.0, 0.25, 0.0], [0.25, 0.0, 0.25], [0.0, 0.25, 0.0]])
    kernel = kernel.view(1, 1, 3, 3).expand(3, 1, 3, 3)
    free = (domain & ~known)[None, None]
    out = start
    for _ in range(relax):
        avg = F.conv2d(F.pad(out, (1, 1, 1, 1), mode="replicate"), kernel, groups=3)
        out = torch.where(free, avg, out)
    assert not torch.equal(filled, start[0])  # the steps moved the free texels
    assert torch.equal(filled, out[0])


def test_mirror_recovers_a_hidden_half_under_shading(layout):
    from tests.render.test_unwrap import smooth_texture

    raster = rasterize_layout(layout, 128)
    half = smooth_texture(128, seed=3)
    albedo = 0.5 * (half + half.flip(-1)) * raster.covered  # a mirror-symmetric albedo
    shading = (0.4 + 0.6 * torch.linspace(0, 1, 128)).expand(
        3, 128, 128
    ) * raster.covered  # lit from the right
    observed = albedo * shading
    visibility = raster.covered.float()
    visibility[:, :50] = 0.0  # the left part was not seen

    class Coarse:  # the completer needs only the coarse shading and specular
        diffuse_shading = shading
        specular = torch.zeros_like(shading)

    out = MirrorCompleter().complete(observed * (visibility > 0), visibility, raster, Coarse())
    hidden = raster.covered & (visibility == 0)
    error = (out.texture - observed)[:, hidden].abs().mean()
    assert float(error) < 0.01, float(error)
    assert bool(out.filled[hidden].all()) and not bool(out.filled[visibility > 0.5].any())
    assert bool(out.mirrored[hidden & (raster.mirror_texel >= 0)].float().mean() > 0.9)


def test_texels_the_photo_shows_keep_their_value(layout):
    """A grazing band (visibility 0.02, but sampled) keeps the photo's value; the same band,
    not sampled (hidden), is completed from the mirror side; keep_sampled=False mirrors both."""
    raster = rasterize_layout(layout, 128)
    observed = torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(0)) * raster.covered
    visibility = raster.covered.float()
    band = raster.covered.clone()
    band[:, 30:] = False
    visibility[band] = 0.02
    shading = torch.ones(3, 128, 128) * raster.covered

    class Coarse:
        diffuse_shading = shading
        specular = torch.zeros_like(shading)

    sampled = raster.covered.clone()
    kept = MirrorCompleter().complete(observed, visibility, raster, Coarse(), sampled=sampled)
    assert torch.equal(kept.texture[:, band], observed[:, band])
    assert bool(kept.observed[band].all()) and not bool(kept.filled[band].any())
    hidden = MirrorCompleter().complete(
        observed, visibility, raster, Coarse(), sampled=sampled & ~band
    )
    old = MirrorCompleter(keep_sampled=False).complete(
        observed, visibility, raster, Coarse(), sampled=sampled
    )
    mirrored = band & (raster.mirror_texel >= 0)
    for out in (hidden, old):
        assert (
            float((out.texture - observed)[:, mirrored].abs().mean()) > 0.1
        )  # random values: the mirror differs
        assert bool(out.mirrored[mirrored].float().mean() > 0.9)


def test_unknown_completer():
    import pytest

    from mkdata.errors import ConfigError

    assert load_completer("mirror").name == "mirror"
    with pytest.raises(ConfigError, match="unknown completer"):
        load_completer("dsd-gan.pt")
    assert dataclasses.is_dataclass(MirrorCompleter())
