"""Image loading and the bad-input corpus (files made here, in a temporary folder)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from PIL import Image

from mkdata.color import linear_to_srgb, srgb_to_linear
from mkdata.errors import (
    FaceNotFoundError,
    FaceTooSmallError,
    ImageReadError,
    ImageTooLargeError,
    LabelMapError,
)
from mkdata.io.images import apply_orientation, load_image, load_label_map


def test_srgb_round_trip_and_known_values():
    x = np.linspace(0, 1, 101, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6)
    assert srgb_to_linear(np.float32(0.5)) == pytest.approx(0.21404, abs=1e-4)
    assert linear_to_srgb(np.float32(0.18)) == pytest.approx(0.46135, abs=1e-4)


def test_rgb_jpeg_is_decoded_to_linear(portraits):
    image = load_image(portraits["grace_hopper"])
    assert image.linear.shape == (600, 512, 3) and image.linear.dtype == np.float32
    np.testing.assert_allclose(image.linear, srgb_to_linear(image.srgb8 / 255.0), atol=1e-6)
    assert image.bit_depth == 8 and image.alpha is None


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, portraits) -> dict[str, Path]:
    """The bad-input corpus of issue A, made from the public-domain portrait."""
    root = tmp_path_factory.mktemp("corpus")
    src = Image.open(portraits["grace_hopper"]).convert("RGB")
    files = {}
    full = io.BytesIO()
    src.save(full, "JPEG", quality=92)
    (root / "truncated.jpg").write_bytes(full.getvalue()[: len(full.getvalue()) // 2])
    files["truncated"] = root / "truncated.jpg"
    (root / "notes.jpg").write_text("this is not an image\n")
    files["not_image"] = root / "notes.jpg"
    (root / "empty.png").write_bytes(b"")
    files["empty"] = root / "empty.png"
    Image.fromarray(np.full((300, 300, 3), 128, np.uint8)).save(root / "noface.png")
    files["no_face"] = root / "noface.png"
    src.convert("L").save(root / "gray.png")
    files["gray"] = root / "gray.png"
    rgba = src.convert("RGBA")
    alpha = np.full((src.height, src.width), 255, np.uint8)
    alpha[:, : src.width // 4] = 0
    rgba.putalpha(Image.fromarray(alpha))
    rgba.save(root / "rgba.png")
    files["rgba"] = root / "rgba.png"
    rgb16 = (np.asarray(src, dtype=np.float64) / 255.0 * 65535).round().astype(np.uint16)
    rgb16[0, 0] = [1, 2, 3]  # values an 8-bit decode would lose
    out = oiio.ImageOutput.create(str(root / "deep.png"))
    out.open(str(root / "deep.png"), oiio.ImageSpec(src.width, src.height, 3, oiio.UINT16))
    out.write_image(rgb16)
    out.close()
    files["png16"] = root / "deep.png"
    # EXIF orientation 6: the stored pixels are rotated 90 deg counter-clockwise; viewers turn them
    # back
    rotated = src.transpose(Image.Transpose.ROTATE_90)
    exif = Image.Exif()
    exif[0x0112] = 6
    rotated.save(root / "rotated.jpg", "JPEG", quality=92, exif=exif.tobytes())
    files["exif_rotated"] = root / "rotated.jpg"
    Image.new("RGB", (1, 1), (200, 150, 120)).save(root / "pixel.png")
    files["one_pixel"] = root / "pixel.png"
    Image.new("1", (20000, 20000)).save(root / "huge.png")
    files["huge"] = root / "huge.png"
    Image.fromarray(np.ones((300, 512), np.uint8)).save(root / "label_wrong_aspect.png")
    files["label_wrong_aspect"] = root / "label_wrong_aspect.png"
    Image.fromarray(np.full((600, 512), 40, np.uint8)).save(root / "label_bad_class.png")
    files["label_bad_class"] = root / "label_bad_class.png"
    return files


def test_truncated_jpeg(corpus):
    with pytest.raises(ImageReadError, match="truncated"):
        load_image(corpus["truncated"])


@pytest.mark.parametrize("name", ["not_image", "empty"])
def test_not_an_image(corpus, name):
    with pytest.raises(ImageReadError, match="not an image") as info:
        load_image(corpus[name])
    assert str(corpus[name]) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ImageReadError, match="no such file"):
        load_image(tmp_path / "absent.jpg")


def test_grayscale_becomes_rgb(corpus):
    image = load_image(corpus["gray"])
    assert image.linear.shape[2] == 3
    np.testing.assert_array_equal(image.linear[..., 0], image.linear[..., 2])


def test_rgba_keeps_alpha(corpus):
    image = load_image(corpus["rgba"])
    assert image.alpha is not None and image.linear.shape[2] == 3
    assert image.alpha[:, :100].max() == 0 and image.alpha[:, -100:].min() == 1


def test_16bit_png_full_precision(corpus):
    image = load_image(corpus["png16"])
    assert image.bit_depth == 16
    expected = srgb_to_linear(np.array([1, 2, 3], np.float32) / 65535)
    np.testing.assert_allclose(image.linear[0, 0], expected, rtol=1e-3, atol=1e-9)


def test_exif_rotation_is_honoured(corpus, portraits):
    upright = load_image(portraits["grace_hopper"])
    image = load_image(corpus["exif_rotated"])
    assert image.exif_orientation == 6
    assert image.linear.shape == upright.linear.shape
    assert np.abs(image.linear - upright.linear).mean() < 0.02  # JPEG re-encoding only


@pytest.mark.parametrize("orientation", range(1, 9))
def test_orientation_ops_are_inverted_by_pillow_convention(orientation):
    a = np.arange(12).reshape(3, 4)
    img = Image.fromarray(a.astype(np.uint8))
    ops = {
        2: [Image.Transpose.FLIP_LEFT_RIGHT],
        3: [Image.Transpose.ROTATE_180],
        4: [Image.Transpose.FLIP_TOP_BOTTOM],
        5: [Image.Transpose.TRANSPOSE],
        6: [Image.Transpose.ROTATE_270],
        7: [Image.Transpose.TRANSVERSE],
        8: [Image.Transpose.ROTATE_90],
    }
    expected = img
    for op in ops.get(orientation, []):
        expected = expected.transpose(op)
    np.testing.assert_array_equal(apply_orientation(a, orientation), np.asarray(expected))


def test_one_pixel_image_is_refused_as_too_small(corpus, detector):
    image = load_image(corpus["one_pixel"])
    with pytest.raises(FaceTooSmallError, match="1x1"):
        detector.detect(image.srgb8, source=str(corpus["one_pixel"]))


def test_huge_image_refused_before_decoding(corpus):
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ImageTooLargeError, match="400000000 pixels, above the limit"):
        load_image(corpus["huge"])
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mib < 200  # a decode would need 4.8 GB of float32


def test_no_face(corpus, detector):
    image = load_image(corpus["no_face"])
    with pytest.raises(FaceNotFoundError, match="no face"):
        detector.detect(image.srgb8, source=str(corpus["no_face"]))


def test_label_map_mismatch(corpus):
    from mkdata.masks import load_label_order, mask_from_labels

    order = load_label_order("celebamask19")
    with pytest.raises(LabelMapError, match="aspect"):
        mask_from_labels(load_label_map(corpus["label_wrong_aspect"]), (600, 512), order)
    with pytest.raises(LabelMapError, match="class 40"):
        mask_from_labels(load_label_map(corpus["label_bad_class"]), (600, 512), order)


def test_colour_coded_label_map_refused(tmp_path):
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[..., 0] = 255
    Image.fromarray(rgb).save(tmp_path / "colour.png")
    with pytest.raises(LabelMapError, match="colour-coded"):
        load_label_map(tmp_path / "colour.png")


CLI_CASES = {
    "truncated": "truncated",
    "not_image": "not an image",
    "no_face": "no face",
    "one_pixel": "too small",
    "huge": "above the limit",
}


@pytest.mark.parametrize("name", sorted(CLI_CASES))
def test_cli_reports_bad_input_in_one_line(corpus, tmp_path, name):
    from typer.testing import CliRunner

    from mkdata.cli import app

    result = CliRunner().invoke(
        app, ["unwrap", str(corpus[name]), "-o", str(tmp_path / "out"), "--pipeline", "preview"]
    )
    assert result.exit_code == 2, result.output
    text = result.output.strip()
    assert "Traceback" not in text
    assert text.startswith("mkdata: error:") and str(corpus[name]) in text.replace("\n", "")
    assert CLI_CASES[name] in text.replace("\n", " ")
    assert not (tmp_path / "out" / "uv.exr").exists()


@pytest.mark.parametrize("name", ["gray", "rgba", "png16", "exif_rotated"])
def test_cli_handles_odd_but_valid_images(corpus, tmp_path, name):
    from typer.testing import CliRunner

    from mkdata.cli import app

    result = CliRunner().invoke(
        app, ["unwrap", str(corpus[name]), "-o", str(tmp_path), "--pipeline", "preview"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "uv.exr").is_file()


def test_cli_label_map_mismatch(corpus, portraits, tmp_path):
    from typer.testing import CliRunner

    from mkdata.cli import app

    result = CliRunner().invoke(
        app,
        [
            "unwrap",
            str(portraits["grace_hopper"]),
            "-o",
            str(tmp_path),
            "--mask",
            str(corpus["label_wrong_aspect"]),
            "--pipeline",
            "preview",
        ],
    )
    assert result.exit_code == 2
    assert (
        "aspect ratios differ" in result.output
        and "label_wrong_aspect.png" in result.output.replace("\n", "")
    )


def _icc_files():
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import icc_files

    return icc_files


def test_a_linear_file_with_its_profile_loads_as_the_srgb_file(portraits, tmp_path):
    """Known answer: the photo stored with linear values and a linear-sRGB ICC profile decodes to
    the photo itself (within 8-bit rounding of the linear encoding); without its profile it would
    be read as sRGB values, far darker."""
    icc = _icc_files()
    photo = load_image(portraits["grace_hopper"])
    encoded = np.round(photo.linear * 255).astype(np.uint8)
    path = tmp_path / "linear.png"
    Image.fromarray(encoded).save(path, icc_profile=icc.matrix_profile("linear sRGB", gamma=1.0))
    loaded = load_image(path)
    assert loaded.colour_profile == "linear sRGB, converted to sRGB"
    # 8-bit linear codes are coarse in the shadows: compare where a code step is under 3 levels
    lit = photo.linear.mean(2) > 0.05
    diff = np.abs(loaded.srgb8.astype(int) - photo.srgb8.astype(int))[lit]
    assert np.median(diff) <= 1 and np.percentile(diff, 99) <= 4, np.percentile(diff, 99)
    untagged = tmp_path / "untagged.png"
    Image.fromarray(encoded).save(untagged)
    naive = load_image(untagged)
    assert naive.colour_profile == "sRGB (assumed: no profile)"
    assert np.median(np.abs(naive.srgb8.astype(int) - photo.srgb8.astype(int))[lit]) > 20


def test_a_display_p3_file_is_converted_by_its_matrices(tmp_path):
    """Known answer from the profile's own matrices: linear sRGB = M_sRGB^-1 M_P3 (v / 255)^2.2
    for a pure-power P3 profile; a colour inside sRGB's gamut comes out within rounding."""
    icc = _icc_files()
    colours = np.array([[200, 80, 80], [90, 160, 110], [120, 110, 190], [128, 128, 128]])
    path = tmp_path / "p3.png"
    patch = np.repeat(np.repeat(colours[None].astype(np.uint8), 8, 0), 8, 1)
    Image.fromarray(patch).save(path, icc_profile=icc.matrix_profile("Test P3", icc.P3_D50))
    loaded = load_image(path)
    assert loaded.colour_profile == "Test P3, converted to sRGB"
    p3, srgb = np.array(icc.P3_D50).T, np.array(icc.SRGB_D50).T
    expected = (np.linalg.inv(srgb) @ p3 @ ((colours / 255.0) ** 2.2).T).T
    found = loaded.linear[4, 4::8]
    np.testing.assert_allclose(found, expected, atol=0.012)
    assert found[0, 0] > (200 / 255) ** 2.2 + 0.05  # P3's red is more saturated than sRGB's


def test_an_srgb_tagged_file_is_left_alone(portraits, tmp_path):
    from PIL import ImageCms

    source = Image.open(portraits["astronaut"]).convert("RGB")
    plain, tagged = tmp_path / "plain.png", tmp_path / "tagged.png"
    source.save(plain)
    profile = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    source.save(tagged, icc_profile=profile)
    a, b = load_image(plain), load_image(tagged)
    assert np.array_equal(a.linear, b.linear)
    assert b.colour_profile.startswith("sRGB (profile ")


def test_unusable_profiles_are_recorded_not_fatal_and_alpha_survives(tmp_path):
    icc = _icc_files()
    p3 = icc.matrix_profile("Test P3", icc.P3_D50)
    grey = tmp_path / "grey.png"
    Image.fromarray(np.full((16, 16), 128, np.uint8)).save(grey, icc_profile=p3)
    loaded = load_image(grey)  # an RGB profile on grey pixels: taken as sRGB, said so
    assert loaded.colour_profile == "Test P3, not applied (not usable for L pixels)"
    assert np.all(loaded.srgb8 == 128)
    broken = tmp_path / "broken.png"
    Image.fromarray(np.full((16, 16, 3), 90, np.uint8)).save(broken, icc_profile=b"not a profile")
    assert load_image(broken).colour_profile.startswith("unreadable ICC profile, not applied")
    rgba = np.zeros((16, 16, 4), np.uint8)
    rgba[..., :3], rgba[..., 3] = (200, 80, 80), 255
    rgba[:8, :, 3] = 0
    path = tmp_path / "rgba.png"
    Image.fromarray(rgba).save(path, icc_profile=p3)
    loaded = load_image(path)
    assert loaded.colour_profile == "Test P3, converted to sRGB"
    assert np.array_equal(loaded.alpha > 0.5, rgba[..., 3] > 127)
    assert loaded.srgb8[12, 4, 0] > 200  # converted (more saturated red), not copied


def test_png_writes_are_one_rename_so_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    """Two processes scoring or training on one work folder rewrite its painted photos while the
    other reads them: a PNG is written beside its path and renamed over it, so a reader sees the
    old file or the new one, and a write that fails half way leaves the old file and no debris."""
    from mkdata.io.images import save_png_srgb

    path = tmp_path / "look.png"
    old = np.full((6, 5, 3), 0.25, np.float32)
    save_png_srgb(path, old)
    before = path.read_bytes()
    real_save = Image.Image.save

    def half_then_fail(self, fp, *args, **kwargs):
        real_save(self, fp, *args, **kwargs)
        Path(fp).write_bytes(Path(fp).read_bytes()[:20])  # cut short, then the disk fills
        raise OSError("No space left on device")

    monkeypatch.setattr(Image.Image, "save", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        save_png_srgb(path, np.zeros((6, 5, 3), np.float32))
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(tmp_path.iterdir()) == [path]
    save_png_srgb(path, np.ones((6, 5, 3), np.float32))
    assert np.allclose(load_image(path).linear, 1.0) and sorted(tmp_path.iterdir()) == [path]
