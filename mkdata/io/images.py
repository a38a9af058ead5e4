"""Portrait and label-map loading, and sRGB PNG previews.

Portraits are decoded to linear RGB float32 in [0, 1] (sRGB transfer removed), with the EXIF
orientation applied, grayscale expanded to RGB, an alpha channel kept as a validity mask, and
16-bit PNG/TIFF read at full precision. A file with an embedded ICC profile other than sRGB
(Display P3 and Adobe RGB photos, CMYK print files) is converted to sRGB through the profile
first (relative colorimetric; colours outside sRGB are clipped): an 8-bit file by littlecms, a
16-bit one in floating point by :mod:`mkdata.io.icc` (matrix/TRC profiles). A file without a
profile is taken as sRGB. Every failure raises a typed
:class:`~mkdata.errors.MkdataError`
naming the file.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from mkdata.color import linear_to_srgb, srgb_to_linear
from mkdata.errors import ImageReadError, ImageTooLargeError, LabelMapError

#: Default refusal limit in pixels (width x height), checked from the header before decoding.
#: 50 megapixels decode to about 0.6 GB of float32 RGB, which every supported machine holds.
DEFAULT_MAX_PIXELS = 50_000_000

#: File extensions read as portraits when scanning a folder.
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")

_SIXTEEN_BIT_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")
#: :attr:`LoadedImage.colour_profile` of a file without an ICC profile.
ASSUMED_SRGB = "sRGB (assumed: no profile)"


@dataclass(frozen=True)
class LoadedImage:
    """A decoded portrait.

    Attributes:
        path: the file it came from, made absolute (not resolved: a link stays a link).
        linear: (H, W, 3) float32 linear RGB in [0, 1], upright (EXIF orientation applied).
        srgb8: (H, W, 3) uint8 sRGB, the same pixels, for detectors trained on display images.
        alpha: (H, W) float32 in [0, 1] when the file had transparency, else None.
        bit_depth: bits per channel of the source (8 or 16).
        source_mode: the Pillow mode of the file ("RGB", "L", "RGBA", "I;16", ...).
        exif_orientation: the EXIF orientation tag that was applied (1 = none).
        colour_profile: the file's colour space as read: ``"sRGB (assumed: no profile)"``,
            ``"sRGB (profile NAME)"``, ``"NAME, converted to sRGB"`` or ``"NAME, not applied
            (REASON)"``.
    """

    path: str
    linear: np.ndarray
    srgb8: np.ndarray
    alpha: np.ndarray | None
    bit_depth: int
    source_mode: str
    exif_orientation: int
    colour_profile: str = ASSUMED_SRGB

    @property
    def height(self) -> int:
        return int(self.linear.shape[0])

    @property
    def width(self) -> int:
        return int(self.linear.shape[1])


def apply_orientation(array: np.ndarray, orientation: int) -> np.ndarray:
    """Rotate/flip an (H, W, ...) array so that an EXIF ``orientation`` (1-8) becomes upright."""
    if orientation in (0, 1):
        return array
    ops = {
        2: lambda a: a[:, ::-1],
        3: lambda a: a[::-1, ::-1],
        4: lambda a: a[::-1],
        5: lambda a: np.swapaxes(a, 0, 1),
        6: lambda a: np.rot90(a, -1),
        7: lambda a: np.swapaxes(a[::-1, ::-1], 0, 1),
        8: lambda a: np.rot90(a, 1),
    }
    if orientation not in ops:
        return array
    return np.ascontiguousarray(ops[orientation](array))


def _open(path: Path, max_pixels: int) -> Image.Image:
    if not path.is_file():
        raise ImageReadError("no such file", path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(path)
    except Image.DecompressionBombError as exc:
        # Pillow refuses before we can read the size; its message carries the pixel count
        found = re.search(r"\((\d+) pixels\)", str(exc))
        count = found.group(1) if found else "too many"
        raise ImageTooLargeError(
            f"image has {count} pixels, above the limit of {max_pixels} pixels (raise it with "
            "--max-pixels)",
            path,
        ) from exc
    except UnidentifiedImageError as exc:
        raise ImageReadError("not an image file (format not recognised)", path) from exc
    except OSError as exc:
        raise ImageReadError(f"cannot read: {exc}", path) from exc
    width, height = image.size
    if width * height > max_pixels:
        image.close()
        raise ImageTooLargeError(
            f"image is {width}x{height} = {width * height} pixels, above the limit of "
            f"{max_pixels} pixels (raise it with --max-pixels)",
            path,
        )
    if width < 1 or height < 1:
        raise ImageReadError(f"image has no pixels ({width}x{height})", path)
    return image


def _decode_pixels(
    image: Image.Image, path: Path
) -> tuple[np.ndarray, np.ndarray | None, int, str]:
    """Return (H, W, 3) float sRGB-encoded values in [0, 1], optional alpha, bit depth and the
    colour profile as read (:attr:`LoadedImage.colour_profile`)."""
    mode = image.mode
    if mode in _SIXTEEN_BIT_MODES or _is_16bit_png(path, image) or _is_16bit_tiff(image):
        pixels, alpha, depth = _decode_16bit(path, mode)
        grey = mode not in ("RGB", "RGBA", "RGBX")
        pixels, profile = _sixteen_bit_to_srgb(pixels, image.info.get("icc_profile"), grey)
        return pixels, alpha, depth, profile
    image, profile = _to_srgb(image)
    mode = image.mode
    if mode == "P":
        image = image.convert("RGBA" if "transparency" in image.info else "RGB")
    elif mode in ("1", "L", "CMYK", "YCbCr", "LAB", "HSV"):
        image = image.convert("RGB")
    elif mode in ("LA", "PA"):
        image = image.convert("RGBA")
    elif mode == "F":
        values = np.asarray(image, dtype=np.float32)
        return np.repeat(np.clip(values, 0, 1)[..., None], 3, axis=2), None, 32, profile
    elif mode not in ("RGB", "RGBA"):
        raise ImageReadError(f"unsupported pixel mode {mode!r}", path)
    pixels = np.asarray(image, dtype=np.float32) / 255.0
    alpha = pixels[..., 3].copy() if pixels.shape[-1] == 4 else None
    return pixels[..., :3], alpha, 8, profile


def _profile_name(profile) -> str:
    from PIL import ImageCms

    try:
        name = (ImageCms.getProfileDescription(profile) or "").strip()
    except ImageCms.PyCMSError:
        name = ""
    return name or "unnamed ICC profile"


def _embedded_profile(icc: bytes):
    """(the littlecms profile of ``icc`` bytes or None when they do not read, its name)."""
    import io

    from PIL import ImageCms

    try:
        source = ImageCms.ImageCmsProfile(io.BytesIO(icc))
    except (ImageCms.PyCMSError, OSError, ValueError):
        return None, "unreadable ICC profile"
    return source, _profile_name(source)


def _srgb_transform(source, mode: str):
    """The littlecms transform from profile ``source`` to sRGB for Pillow ``mode``; None when the
    profile is sRGB; a string, the reason, when it cannot be used. A profile counts as sRGB when
    it maps a test cube of colours onto sRGB within one 8-bit level (its name is not trusted:
    "linear sRGB" is not sRGB)."""
    from PIL import ImageCms

    if source is None:
        return "not readable"
    try:
        transform = ImageCms.buildTransform(
            source,
            ImageCms.createProfile("sRGB"),
            mode,
            "RGB",
            renderingIntent=ImageCms.Intent.RELATIVE_COLORIMETRIC,
        )
        if mode == "RGB":
            levels = np.linspace(0, 255, 6).round().astype(np.uint8)
            cube = np.stack(np.meshgrid(levels, levels, levels), -1).reshape(1, -1, 3)
            mapped = np.asarray(ImageCms.applyTransform(Image.fromarray(cube), transform))
            if np.abs(mapped.astype(int) - cube.astype(int)).max() <= 1:
                return None
    except (ImageCms.PyCMSError, OSError, ValueError):
        return f"not usable for {mode} pixels"
    return transform


def _to_srgb(image: Image.Image) -> tuple[Image.Image, str]:
    """``image`` (8-bit) in sRGB through its embedded ICC profile, and how it was read (see
    :attr:`LoadedImage.colour_profile`). Pixels under an sRGB profile are left alone; a profile
    that cannot be used (unreadable, or not for the file's pixel mode) is recorded as not applied
    and the pixels are taken as sRGB, as for a file without one."""
    icc = image.info.get("icc_profile")
    if not icc:
        return image, ASSUMED_SRGB
    from PIL import ImageCms

    source, name = _embedded_profile(icc)
    mode = {"RGBA": "RGB", "LA": "L", "P": "RGB", "PA": "RGB", "YCbCr": "RGB"}.get(
        image.mode, image.mode
    )
    if mode not in ("RGB", "L", "CMYK"):
        return image, f"{name}, not applied (mode {image.mode})"
    transform = _srgb_transform(source, mode)
    if transform is None:
        return image, f"sRGB (profile {name})"
    if isinstance(transform, str):
        return image, f"{name}, not applied ({transform})"
    alpha = None
    if image.mode in ("RGBA", "LA"):
        alpha = image.getchannel("A")
    elif image.mode == "PA" or (image.mode == "P" and "transparency" in image.info):
        alpha = image.convert("RGBA").getchannel("A")
    try:
        converted = ImageCms.applyTransform(image.convert(mode), transform)
    except (ImageCms.PyCMSError, OSError, ValueError) as exc:
        return image, f"{name}, not applied ({exc})"
    if alpha is not None:
        converted.putalpha(alpha)
    return converted, f"{name}, converted to sRGB"


def _sixteen_bit_to_srgb(
    pixels: np.ndarray, icc: bytes | None, grey: bool
) -> tuple[np.ndarray, str]:
    """16-bit ``pixels`` (H, W, 3, encoded in [0, 1]; ``grey``: one channel replicated) in sRGB
    through their embedded profile, at full precision (:mod:`mkdata.io.icc`: Pillow's colour
    management is 8-bit), and how they were read. A profile that is not a matrix/TRC one, or not
    for the file's channels, is recorded as not applied."""
    if not icc:
        return pixels, ASSUMED_SRGB
    from mkdata.color import linear_to_srgb
    from mkdata.io.icc import ProfileError, read_matrix_shaper

    source, name = _embedded_profile(icc)
    if source is not None and _srgb_transform(source, "RGB") is None:
        return pixels, f"sRGB (profile {name})"
    try:
        shaper = read_matrix_shaper(icc, name if source is not None else "")
    except ProfileError as exc:
        return pixels, f"{name}, not applied ({exc})"
    if shaper is None:
        return pixels, f"{name}, not applied (16-bit, not a matrix/TRC profile)"
    if shaper.grey != grey:
        kind = "grey" if grey else "RGB"
        return pixels, f"{name}, not applied (not usable for {kind} pixels)"
    linear = shaper.to_linear_srgb(pixels)
    return linear_to_srgb(linear).astype(np.float32), f"{name}, converted to sRGB"


def _is_16bit_png(path: Path, image: Image.Image) -> bool:
    if image.format != "PNG":
        return False
    with open(path, "rb") as handle:
        header = handle.read(26)
    return len(header) >= 25 and header[24] == 16


def _is_16bit_tiff(image: Image.Image) -> bool:
    """An RGB(A) TIFF of 16 bits per sample, which Pillow opens as 8-bit "RGB" (it keeps 16 bits
    only for one channel). CMYK and other spaces stay with Pillow's decoding."""
    if image.format != "TIFF" or image.mode not in ("RGB", "RGBA"):
        return False
    bits = getattr(image, "tag_v2", {}).get(258)  # BitsPerSample
    bits = bits if isinstance(bits, tuple) else (bits,)
    return any(b == 16 for b in bits if isinstance(b, int))


def _decode_16bit(path: Path, mode: str) -> tuple[np.ndarray, np.ndarray | None, int]:
    import OpenImageIO as oiio

    source = oiio.ImageInput.open(str(path))
    if source is None:
        raise ImageReadError(f"cannot decode 16-bit image: {oiio.geterror()}", path)
    try:
        spec = source.spec()
        pixels = source.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        source.close()
    if pixels is None:
        raise ImageReadError(f"cannot decode 16-bit image: {oiio.geterror()}", path)
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    channels = spec.nchannels
    alpha = None
    if channels in (2, 4):
        alpha = pixels[..., -1].copy()
        pixels = pixels[..., :-1]
    if pixels.shape[-1] == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    return pixels[..., :3], alpha, 16


def load_image(path: str | Path, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> LoadedImage:
    """Read a portrait as linear RGB.

    Args:
        path: any image Pillow reads (JPEG, PNG 8/16-bit, TIFF, WebP, BMP, ...).
        max_pixels: refuse images with more pixels than this, before decoding.

    Raises:
        ImageReadError: missing file, not an image, truncated or corrupt data.
        ImageTooLargeError: above ``max_pixels``.
    """
    path = Path(path)
    image = _open(path, max_pixels)
    try:
        orientation = int(image.getexif().get(0x0112, 1) or 1)
    except Exception:  # a broken EXIF block must not make a readable image unreadable
        orientation = 1
    mode = image.mode
    try:
        image.load()
        encoded, alpha, bit_depth, profile = _decode_pixels(image, path)
    except ImageReadError:
        raise
    except (OSError, SyntaxError, ValueError) as exc:
        raise ImageReadError(f"truncated or corrupt image data ({exc})", path) from exc
    finally:
        image.close()
    encoded = apply_orientation(np.clip(encoded, 0.0, 1.0), orientation)
    if alpha is not None:
        alpha = apply_orientation(alpha, orientation)
    srgb8 = np.round(encoded * 255.0).astype(np.uint8)
    return LoadedImage(
        path=str(path.absolute()),  # a run folder then finds its photo from any directory
        linear=srgb_to_linear(encoded),
        srgb8=np.ascontiguousarray(srgb8),
        alpha=alpha,
        bit_depth=bit_depth,
        source_mode=mode,
        exif_orientation=orientation,
        colour_profile=profile,
    )


def load_label_map(path: str | Path, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read a segmentation label map as an (H, W) uint8 array of class indices.

    A map stored as RGB must have equal channels (a grey-level index image); colour-coded maps
    are refused because their palette is not an index.
    """
    path = Path(path)
    image = _open(path, max_pixels)
    try:
        image.load()
        if image.mode == "P":
            values = np.asarray(image)  # palette indices are the labels
        elif image.mode in ("L", "I", "I;16", "1"):
            values = np.asarray(image)
        elif image.mode in ("RGB", "RGBA"):
            rgb = np.asarray(image)[..., :3]
            if not (
                np.array_equal(rgb[..., 0], rgb[..., 1])
                and np.array_equal(rgb[..., 0], rgb[..., 2])
            ):
                raise LabelMapError(
                    "label map is colour-coded RGB; expected one class index per pixel", path
                )
            values = rgb[..., 0]
        else:
            raise LabelMapError(f"unsupported label-map mode {image.mode!r}", path)
    except (OSError, SyntaxError, ValueError) as exc:
        raise ImageReadError(f"truncated or corrupt label map ({exc})", path) from exc
    finally:
        image.close()
    values = np.asarray(values)
    if values.max(initial=0) > 255:
        raise LabelMapError(f"label index {int(values.max())} is out of range 0-255", path)
    return values.astype(np.uint8)


#: zlib level of the previews, thumbnails and sheets mkdata writes: the pixels are the same at
#: every level; level 1 encodes a 128-pixel thumbnail in 40% of the default's (6) time, for
#: files about 10% larger (benchmarks/bench_kernels.py --only png)
PNG_COMPRESS_LEVEL = 1


def write_png(
    image: Image.Image, path: str | Path, compress_level: int = PNG_COMPRESS_LEVEL
) -> Path:
    """Write a PIL image as PNG through a temporary file beside ``path`` and one rename, so that
    a reader (another process scoring or training on the same work folder) sees the old file or
    the new one, never one half written; a failed write leaves ``path`` as it was."""
    from mkdata.io.files import replacing

    with replacing(path) as tmp:
        image.save(tmp, format="PNG", compress_level=compress_level)
    return Path(path)


def save_png_srgb(path: str | Path, linear: np.ndarray, alpha: np.ndarray | None = None) -> None:
    """Write a linear (H, W, 3) or (H, W) float image as an 8-bit sRGB PNG (alpha optional)."""
    rgb = linear_to_srgb(np.asarray(linear, dtype=np.float32))
    if rgb.ndim == 2:
        rgb = np.repeat(rgb[..., None], 3, axis=2)
    channels = [rgb]
    if alpha is not None:
        channels.append(np.clip(np.asarray(alpha, dtype=np.float32), 0, 1)[..., None])
    data = np.round(np.concatenate(channels, axis=2) * 255.0).astype(np.uint8)
    write_png(Image.fromarray(data), path)


def save_png_data(path: str | Path, values: np.ndarray) -> None:
    """Write a data map (masks, visibility, normals mapped to [0,1]) without sRGB encoding."""
    data = np.round(np.clip(np.asarray(values, dtype=np.float32), 0, 1) * 255.0).astype(np.uint8)
    write_png(Image.fromarray(data), path)


def to_hwc(t) -> np.ndarray:
    """(C, H, W) or (H, W) tensor -> (H, W, C) / (H, W) float32 numpy, on the CPU (what the image
    writers and sheets take)."""
    import torch

    a = t.detach().to("cpu", torch.float32)
    return (a.permute(1, 2, 0) if a.ndim == 3 else a).numpy()
