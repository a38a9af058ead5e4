"""The small timings behind this checkout's speed choices, each pair measured side by side in
one process at one thread (medians):

- ``blur``: a Gaussian blur as two matrix products against two depthwise convolutions, for the
  prior extractor's skin field (sigma a fourteenth of the texture) and an 11-tap kernel;
- ``relax``: one relaxation step of the completion as four slices against a 3 x 3 convolution;
- ``png``: a 128-pixel thumbnail encoded at zlib level 1 (``PNG_COMPRESS_LEVEL``) and 6;
- ``exr``: ``materials.exr``'s 40 channels written all-half, mixed half and float from a float32
  buffer (what :func:`mkdata.io.exr.write_exr` does) and mixed from a float16 buffer;
- ``refine512``: one eg2023 refinement iteration at 512 on grace_hopper, with the maps in the
  usual layout and channels-last, and its 7-channel prior blur as convolutions against a
  block-banded product (the two alternatives tried and not kept).

Usage: python benchmarks/bench_kernels.py [--repeats 10] [--only blur relax png exr refine512]
       [--out bench-results/kernels.json]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from run import machine, timed, write_json  # noqa: E402


def _ms(fn, repeats: int) -> float:
    return round(timed(fn, repeats)["median_s"] * 1000, 3)


def bench_blur(repeats: int) -> list[dict]:
    import mkdata.render.filters as filters

    rows = []
    cases = [
        (256, 3, 256 / 14, None),
        (512, 3, 512 / 14, None),
        (256, 3, 1.5, 11),
        (512, 7, 2.0, 11),
    ]
    for side, channels, sigma, kernel in cases:
        x = torch.rand(1, channels, side, side)
        padding = "reflect" if kernel is None else "zeros"
        row = {"side": side, "channels": channels, "sigma": round(sigma, 2), "kernel": kernel}
        for name, wide in (("products_ms", 10**9), ("convolutions_ms", 0)):
            old = filters.MATMUL_WIDE_MAX_SIDE, filters.MATMUL_WIDE_KERNEL
            filters.MATMUL_WIDE_MAX_SIDE, filters.MATMUL_WIDE_KERNEL = wide, 0.0
            try:
                row[name] = _ms(lambda: filters.gaussian_blur2d(x, sigma, kernel, padding), repeats)
            finally:
                filters.MATMUL_WIDE_MAX_SIDE, filters.MATMUL_WIDE_KERNEL = old
        rows.append(row)
    return rows


def bench_relax(repeats: int) -> list[dict]:
    rows = []
    for side in (256, 512):
        out = torch.rand(1, 3, side, side)
        kernel = torch.tensor([[0.0, 0.25, 0.0], [0.25, 0.0, 0.25], [0.0, 0.25, 0.0]])
        kernel = kernel.view(1, 1, 3, 3).expand(3, 1, 3, 3)

        def convolution():
            return F.conv2d(F.pad(out, (1, 1, 1, 1), mode="replicate"), kernel, groups=3)

        def slices():
            p = F.pad(out, (1, 1, 1, 1), mode="replicate")
            return (
                0.25 * p[..., :-2, 1:-1]
                + 0.25 * p[..., 1:-1, :-2]
                + 0.25 * p[..., 1:-1, 2:]
                + 0.25 * p[..., 2:, 1:-1]
            )

        rows.append(
            {
                "side": side,
                "channels": 3,
                "slices_ms": _ms(slices, repeats),
                "convolution_ms": _ms(convolution, repeats),
                "same": bool(torch.equal(slices(), convolution())),
            }
        )
    return rows


def bench_png(repeats: int) -> list[dict]:
    from PIL import Image

    from mkdata.demo import demo_portraits
    from mkdata.io.images import PNG_COMPRESS_LEVEL

    photo = Image.open(demo_portraits()["grace_hopper"]).convert("RGB")
    thumb = photo.resize((128, round(128 * photo.height / photo.width)), Image.Resampling.BOX)
    rows = []
    for level in (PNG_COMPRESS_LEVEL, 6):
        size = []

        def encode(level=level, size=size):
            buffer = io.BytesIO()
            thumb.save(buffer, format="PNG", compress_level=level)
            size.append(buffer.tell())

        rows.append({"level": level, "ms": _ms(encode, repeats * 5), "bytes": size[-1]})
    return rows


def bench_exr(repeats: int) -> list[dict]:
    import OpenImageIO as oiio

    from mkdata.io.exr import exr_schema

    layout = exr_schema()["files"]["materials"]["layers"]
    formats = [
        oiio.HALF if spec["type"] == "half" else oiio.FLOAT
        for spec in layout.values()
        for _ in spec["channels"]
    ]
    side, channels = 256, len(formats)
    rng = np.random.default_rng(0)
    smooth = rng.random((side // 16, side // 16, channels)).astype(np.float32)
    data = np.repeat(np.repeat(smooth, 16, 0), 16, 1)
    data = np.ascontiguousarray(data + 0.01 * rng.random(data.shape, dtype=np.float32))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "m.exr")

        def write(per_channel, buffer):
            spec = oiio.ImageSpec(side, side, channels, oiio.FLOAT)
            spec.channelnames = tuple(f"c{i}" for i in range(channels))
            spec.channelformats = tuple(oiio.TypeDesc(f) for f in per_channel)
            spec.attribute("compression", "zip")
            out = oiio.ImageOutput.create(path)
            out.open(path, spec)
            out.write_image(buffer)
            out.close()

        half = data.astype(np.float16)
        cases = {
            "all half, float16 buffer": ([oiio.HALF] * channels, half),
            "mixed, float32 buffer (write_exr)": (formats, data),
            "mixed, float16 buffer": (formats, half),
        }
        for name, (per_channel, buffer) in cases.items():
            rows.append(
                {
                    "case": name,
                    "side": side,
                    "channels": channels,
                    "ms": _ms(lambda p=per_channel, b=buffer: write(p, b), repeats),
                }
            )
    return rows


def _banded_blur(x: torch.Tensor, sigma: float, radius: int, block: int) -> torch.Tensor:
    """The zero-padded separable blur as products of ``block``-texel windows with one banded
    matrix (tried for the refinement's prior blur, not kept)."""
    from mkdata.render.filters import gaussian_kernel1d

    k = gaussian_kernel1d(sigma, radius)
    d = torch.arange(block + 2 * radius)[:, None] - torch.arange(block)[None, :]
    band = torch.where((d >= 0) & (d <= 2 * radius), k[d.clamp(0, 2 * radius)], 0.0)
    b, c, h, w = x.shape
    rows = F.pad(x, (radius, radius + (-w) % block)).unfold(3, block + 2 * radius, block)
    y = torch.matmul(rows, band).reshape(b, c, h, -1)[..., :w]
    cols = F.pad(y, (0, 0, radius, radius + (-h) % block)).unfold(2, block + 2 * radius, block)
    z = torch.matmul(cols, band)
    return z.permute(0, 1, 2, 4, 3).reshape(b, c, -1, w)[..., :h, :]


def bench_refine512(repeats: int) -> dict:
    from mkdata.demo import demo_portraits
    from mkdata.face_setup import resolve_face_setup
    from mkdata.priors import builtin_prior
    from mkdata.render.filters import gaussian_blur2d
    from mkdata.steps import refine as refine_step
    from mkdata.steps.coarse import fit_coarse
    from mkdata.steps.completion import load_completer
    from mkdata.steps.unwrap import unwrap_portrait

    setup = resolve_face_setup("eg2023")
    config = setup.config
    unwrapped = unwrap_portrait(demo_portraits()["grace_hopper"], setup=setup)
    raster, texture = unwrapped.raster, unwrapped.texture
    prior = setup.prior or builtin_prior(raster)
    coarse = fit_coarse(texture, raster, prior.resized(raster.size), config.coarse)
    completion = load_completer(config.completer).complete(
        texture.observed, texture.visibility, raster, coarse, sampled=texture.sampled
    )
    settings = config.refine
    targets = refine_step._targets(
        completion.texture, raster.covered, coarse, 512, settings.masked_pyramid, settings
    )
    result = {}
    for layout in ("usual", "channels_last"):
        maps = torch.cat([targets.albedo, targets.normal, targets.specular], 1)
        if layout == "channels_last":
            maps = maps.contiguous(memory_format=torch.channels_last)
        maps = maps.detach().requires_grad_(True)
        sh = targets.sh.clone().requires_grad_(True)
        optimiser = refine_step._adam([maps, sh], settings.lr)

        def step(maps=maps, sh=sh, optimiser=optimiser):
            optimiser.zero_grad(set_to_none=True)
            loss, _ = refine_step.refine_loss(maps, sh, targets, settings, settings.blur_sigma)
            loss.backward()
            optimiser.step()

        result[f"iteration_{layout}_ms"] = _ms(step, repeats)
    x = torch.rand(1, 7, 512, 512)
    xc = x.contiguous(memory_format=torch.channels_last)
    sigma, kernel = settings.blur_sigma, settings.blur_kernel
    result["prior_blur"] = {
        "sigma": sigma,
        "kernel": kernel,
        # the blur converts its input to channels-last itself; the refinement's gradient is
        # converted back to the maps' layout
        "convolutions_channels_last_in_ms": _ms(
            lambda: gaussian_blur2d(xc, sigma, kernel, "zeros"), repeats
        ),
        "convolutions_usual_in_and_out_ms": _ms(
            lambda: gaussian_blur2d(x, sigma, kernel, "zeros").contiguous(), repeats
        ),
        **{
            f"banded_{block}_ms": _ms(
                lambda b=block: _banded_blur(x, sigma, kernel // 2, b), repeats
            )
            for block in (16, 32, 64)
        },
    }
    return result


BENCHES = {
    "blur": bench_blur,
    "relax": bench_relax,
    "png": bench_png,
    "exr": bench_exr,
    "refine512": bench_refine512,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--only", nargs="+", choices=list(BENCHES), default=list(BENCHES))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    result = {
        "benchmark": "kernels",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine("cpu"),
    }
    for name in args.only:
        result[name] = BENCHES[name](args.repeats)
        print(name, result[name], flush=True)
    write_json(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
