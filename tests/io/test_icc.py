"""ICC profiles of 16-bit files (mkdata.io.icc): known answers from the profiles' own numbers,
the 8-bit path as a cross-check, and malformed profiles that never stop a file from loading."""

from __future__ import annotations

import random
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageCms

from mkdata.color import srgb_to_linear
from mkdata.io.icc import ProfileError, read_matrix_shaper, srgb_colorants
from mkdata.io.images import load_image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import icc_files  # noqa: E402

COLOURS = np.array([[200, 80, 80], [90, 160, 110], [120, 110, 190], [128, 128, 128]])


def _png16(path: Path, values16: np.ndarray, profile: bytes | None) -> Path:
    """A 16-bit PNG of (H, W, C) uint16 ``values16``, with an embedded ``profile``."""
    import OpenImageIO as oiio

    plain = path.with_suffix(".plain.png")
    out = oiio.ImageOutput.create(str(plain))
    height, width, channels = values16.shape
    out.open(str(plain), oiio.ImageSpec(width, height, channels, oiio.UINT16))
    out.write_image(values16)
    out.close()
    data = plain.read_bytes()
    path.write_bytes(data if profile is None else icc_files.png_with_profile(data, profile))
    return path


def _patches(colours: np.ndarray, scale: float) -> np.ndarray:
    return np.repeat(np.repeat(colours[None], 8, 0), 8, 1).astype(np.float64) * scale


def test_a_16bit_display_p3_file_is_converted_at_full_precision(tmp_path):
    """Known answer: linear sRGB = M_sRGB^-1 M_P3 v^g with the profile's own (fixed-point)
    numbers; 16-bit precision kept (a value an 8-bit transform would round is resolved)."""
    gamma = round(2.2 * 256) / 256  # the u8Fixed8 gamma the profile stores
    profile = icc_files.matrix_profile("Test P3", icc_files.P3_D50)
    values = np.rint(_patches(COLOURS, 65535 / 255)).astype(np.uint16)
    values[0, 0] = [30001, 30002, 30003]  # one 16-bit level apart
    loaded = load_image(_png16(tmp_path / "p3.png", values, profile))
    assert loaded.bit_depth == 16
    assert loaded.colour_profile == "Test P3, converted to sRGB"
    p3 = np.round(np.array(icc_files.P3_D50) * 65536).T / 65536
    expected = ((values / 65535.0) ** gamma) @ (np.linalg.inv(srgb_colorants()) @ p3).T
    np.testing.assert_allclose(loaded.linear, np.clip(expected, 0, 1), atol=2e-5)
    assert loaded.linear[0, 0, 0] < loaded.linear[0, 0, 1] < loaded.linear[0, 0, 2]
    # the 8-bit file of the same colours and profile goes through littlecms: the same colours
    eight = tmp_path / "p3_8.png"
    Image.fromarray(_patches(COLOURS, 1).astype(np.uint8)).save(eight, icc_profile=profile)
    np.testing.assert_allclose(load_image(eight).linear[4, 4::8], loaded.linear[4, 4::8], atol=0.01)


def test_an_srgb_tagged_16bit_file_is_left_alone(tmp_path):
    values = np.rint(_patches(COLOURS, 65535 / 255)).astype(np.uint16)
    srgb = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    tagged = load_image(_png16(tmp_path / "tagged.png", values, srgb))
    plain = load_image(_png16(tmp_path / "plain.png", values, None))
    assert tagged.colour_profile.startswith("sRGB (profile ")
    assert np.array_equal(tagged.linear, plain.linear)


def test_tone_curves_parametric_table_and_grey(tmp_path):
    """sRGB's own parametric curve read from littlecms's profile is sRGB's decoding; a table curve
    interpolates; a grey profile on a 16-bit grey file gives neutral greys of TRC(v)."""
    srgb = read_matrix_shaper(ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes())
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb.curves[0](x), srgb_to_linear(x), atol=2e-4)
    table = icc_files.table_curve([0.0, 0.25, 1.0])
    shaper = read_matrix_shaper(icc_files.matrix_profile("table", curve=table))
    np.testing.assert_allclose(
        shaper.curves[1](np.array([0.25, 0.5, 0.75])), [0.125, 0.25, 0.625], atol=1e-4
    )
    # function type 4: (a x + b)^g + e from d, c x + f below
    para = icc_files.parametric_curve(4, 2.0, 1.0, 0.0, 0.5, 0.2, 0.01, 0.0)
    curve = read_matrix_shaper(icc_files.matrix_profile("para", curve=para)).curves[2]
    np.testing.assert_allclose(curve(np.array([0.1, 0.5])), [0.05, 0.26], atol=1e-4)
    grey = np.full((16, 16, 1), 40000, np.uint16)
    loaded = load_image(
        _png16(tmp_path / "grey.png", grey, icc_files.grey_profile("Grey 1.8", 1.8))
    )
    assert loaded.colour_profile == "Grey 1.8, converted to sRGB"
    gamma = round(1.8 * 256) / 256
    np.testing.assert_allclose(loaded.linear, (40000 / 65535) ** gamma, atol=2e-5)


def test_profiles_that_cannot_be_used_are_recorded_and_the_file_loads(tmp_path):
    values = np.rint(_patches(COLOURS, 65535 / 255)).astype(np.uint16)
    plain = load_image(_png16(tmp_path / "plain.png", values, None)).linear
    p3 = icc_files.matrix_profile("Test P3", icc_files.P3_D50)
    cases = {
        "garbage": (b"not a profile at all" * 10, "not applied"),
        "truncated": (p3[:150], "not applied"),
        "grey profile on RGB": (icc_files.grey_profile("Grey"), "not applied (not usable for RGB"),
    }
    for name, (profile, said) in cases.items():
        loaded = load_image(_png16(tmp_path / f"{name}.png", values, profile))
        assert said in loaded.colour_profile, (name, loaded.colour_profile)
        assert np.array_equal(loaded.linear, plain), name  # taken as sRGB, as without a profile
    grey = np.full((8, 8, 1), 20000, np.uint16)
    loaded = load_image(_png16(tmp_path / "rgb_on_grey.png", grey, p3))
    assert loaded.colour_profile == "Test P3, not applied (not usable for grey pixels)"


def test_malformed_profiles_raise_profile_error_only():
    """Random truncations and corrupted bytes of a valid profile: read_matrix_shaper returns a
    model, None or raises ProfileError, never anything else (the bytes come from user files)."""
    profile = icc_files.matrix_profile("Test P3", icc_files.P3_D50)
    rng = random.Random(7)
    outcomes = set()
    for i in range(400):
        # even cases: cut short anywhere; odd ones: whole, with one to three bytes changed
        data = bytearray(profile[: rng.randrange(len(profile))] if i % 2 == 0 else profile)
        for _ in range(rng.randrange(1, 4)):
            if data:
                data[rng.randrange(len(data))] = rng.randrange(256)
        try:
            shaper = read_matrix_shaper(bytes(data))
            if shaper is not None and not shaper.grey:
                shaper.to_linear_srgb(np.full((2, 2, 3), 0.5))
            outcomes.add("read" if shaper is not None else "none")
        except ProfileError:
            outcomes.add("error")
    assert outcomes >= {"read", "error"}  # both paths were reached
    with pytest.raises(ProfileError, match="acsp"):
        read_matrix_shaper(b"\0" * 200)


def test_a_tone_curve_infinite_on_the_unit_interval_is_refused():
    negative_gamma = icc_files.parametric_curve(0, -2.0)
    with pytest.raises(ProfileError, match="not finite"):
        read_matrix_shaper(icc_files.matrix_profile("bad", curve=negative_gamma))


def test_a_16bit_rgb_tiff_is_read_at_full_precision_and_its_profile_applied(tmp_path):
    """Pillow opens a 16-bit RGB TIFF as 8-bit "RGB": it is detected from its BitsPerSample and
    read through OpenImageIO, and an embedded P3 profile is applied as for a PNG."""
    import OpenImageIO as oiio

    values = np.rint(_patches(COLOURS, 65535 / 255)).astype(np.uint16)
    values[0, 0] = [30001, 30002, 30003]
    profile = icc_files.matrix_profile("Test P3", icc_files.P3_D50)
    paths = {}
    for name, icc in (("plain", None), ("p3", profile)):
        spec = oiio.ImageSpec(values.shape[1], values.shape[0], 3, oiio.UINT16)
        if icc is not None:
            spec.attribute(
                "ICCProfile", oiio.TypeDesc(f"uint8[{len(icc)}]"), np.frombuffer(icc, np.uint8)
            )
        paths[name] = tmp_path / f"{name}.tif"
        out = oiio.ImageOutput.create(str(paths[name]))
        out.open(str(paths[name]), spec)
        out.write_image(values)
        out.close()
    plain = load_image(paths["plain"])
    assert plain.bit_depth == 16 and plain.colour_profile == "sRGB (assumed: no profile)"
    np.testing.assert_allclose(plain.linear, srgb_to_linear(values / 65535.0), atol=1e-6)
    assert plain.linear[0, 0, 0] < plain.linear[0, 0, 1] < plain.linear[0, 0, 2]
    converted = load_image(paths["p3"])
    assert converted.colour_profile == "Test P3, converted to sRGB"
    png = load_image(_png16(tmp_path / "p3.png", values, profile))
    np.testing.assert_allclose(converted.linear, png.linear, atol=1e-6)
