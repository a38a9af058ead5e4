"""Embedded ICC profiles of 16-bit files, applied at full precision.

Pillow's colour management (littlecms) transforms 8-bit pixels only, so :mod:`mkdata.io.images`
converts 8-bit files through it. A 16-bit PNG or TIFF (a raw converter's or a wide-gamut editor's
export) usually carries a matrix/TRC display profile instead: Display P3, Adobe RGB or ProPhoto
are three colorants in the D50 profile connection space and one tone curve per channel. This
module reads those tags (ICC.1 sec. 10: ``XYZType``, ``curveType``, ``parametricCurveType``) and
applies them in floating point, with the relative colorimetric intent of the 8-bit path:

    linear = TRC(v),   XYZ_D50 = M_profile linear,   linear sRGB = M_sRGB^-1 XYZ_D50

(M_sRGB: the colorants of littlecms's own sRGB profile, the one the 8-bit path converts to).
Colours outside sRGB's gamut are clipped to [0, 1], as littlecms's 8-bit output clips them. A
grey profile (``kTRC``) gives neutral greys of luminance TRC(v). A profile without these tags (a
LUT-based or CMYK profile) is not applied; a malformed one raises :class:`ProfileError`, which
the image reader records instead of failing.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

import numpy as np

#: more tags than any real profile has: a larger count is a malformed file
MAX_TAGS = 1000
#: entries of the longest tone curve table read
MAX_CURVE_POINTS = 1 << 16
#: parameters of each ``parametricCurveType`` function type (ICC.1 table 65)
_PARAMETRIC_COUNTS = {0: 1, 1: 3, 2: 4, 3: 5, 4: 7}


class ProfileError(ValueError):
    """An ICC profile whose bytes do not read as the ICC format says."""


@dataclass(frozen=True)
class ToneCurve:
    """One channel's tone curve: encoded value in [0, 1] -> linear, as the profile gives it.

    Attributes:
        kind: ``"identity"``, ``"gamma"``, ``"table"`` or ``"parametric"``.
        values: the gamma (one value), the table (uniformly spaced samples over [0, 1]) or the
            parametric function's parameters (g, a, b, c, d, e, f as far as its type has them).
        function: the parametric function type (0-4); -1 for the other kinds.
    """

    kind: str
    values: tuple[float, ...] = ()
    function: int = -1

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        if self.kind == "identity":
            return x
        if self.kind == "gamma":
            return np.power(x, self.values[0])
        if self.kind == "table":
            table = np.asarray(self.values)
            return np.interp(x, np.linspace(0.0, 1.0, len(table)), table)
        g, a, b, c, d, e, f = (*self.values, *(0.0,) * (7 - len(self.values)))
        if self.function == 0:
            return np.power(x, g)
        if self.function in (1, 2):  # (a x + b)^g [+ c] above x = -b / a, else [c]
            base = a * x + b
            above = np.power(np.maximum(base, 0.0), g)
            offset = c if self.function == 2 else 0.0
            return np.where(base >= 0, above + offset, offset)
        if self.function == 3:  # (a x + b)^g from d, c x below
            return np.where(x >= d, np.power(np.maximum(a * x + b, 0.0), g), c * x)
        return np.where(x >= d, np.power(np.maximum(a * x + b, 0.0), g) + e, c * x + f)


@dataclass(frozen=True)
class MatrixShaper:
    """The matrix/TRC model of a display profile.

    Attributes:
        name: the profile's description, or its colour space when it has none.
        curves: one :class:`ToneCurve` per channel (three for RGB, one for grey).
        colorants: (3, 3) XYZ (D50) of the red, green and blue primaries as columns; None for a
            grey profile.
    """

    name: str
    curves: tuple[ToneCurve, ...]
    colorants: np.ndarray | None

    @property
    def grey(self) -> bool:
        return self.colorants is None

    def to_linear_srgb(self, encoded: np.ndarray) -> np.ndarray:
        """(H, W, 3) values encoded in this profile, in [0, 1] -> (H, W, 3) linear sRGB, clipped
        to [0, 1]. A grey profile reads the first channel (the grey replicated)."""
        x = np.asarray(encoded, dtype=np.float64)
        if self.grey:
            luminance = self.curves[0](x[..., 0])
            return np.repeat(np.clip(luminance, 0, 1)[..., None], 3, axis=-1).astype(np.float32)
        linear = np.stack([curve(x[..., i]) for i, curve in enumerate(self.curves)], axis=-1)
        to_srgb = np.linalg.inv(srgb_colorants()) @ self.colorants
        return np.clip(linear @ to_srgb.T, 0.0, 1.0).astype(np.float32)


def _s15(data: bytes, offset: int, count: int) -> tuple[float, ...]:
    return tuple(v / 65536.0 for v in struct.unpack_from(f">{count}i", data, offset))


def _tags(data: bytes) -> dict[bytes, bytes]:
    """Signature -> bytes of each tag of a profile (bounds checked)."""
    if len(data) < 132 or data[36:40] != b"acsp":
        raise ProfileError("not an ICC profile (no 'acsp' signature)")
    (count,) = struct.unpack_from(">I", data, 128)
    if count > MAX_TAGS or 132 + 12 * count > len(data):
        raise ProfileError(f"tag table of {count} entries does not fit the profile")
    tags = {}
    for i in range(count):
        signature, offset, size = struct.unpack_from(">4sII", data, 132 + 12 * i)
        if offset + size > len(data) or size < 8:
            raise ProfileError(f"tag {signature!r} lies outside the profile")
        tags[signature] = data[offset : offset + size]
    return tags


def _xyz(tag: bytes) -> tuple[float, float, float]:
    if tag[:4] != b"XYZ " or len(tag) < 20:
        raise ProfileError("a colorant tag is not an XYZType")
    return _s15(tag, 8, 3)


def _curve(tag: bytes) -> ToneCurve:
    kind = tag[:4]
    if kind == b"curv":
        if len(tag) < 12:
            raise ProfileError("truncated curveType")
        (n,) = struct.unpack_from(">I", tag, 8)
        if n > MAX_CURVE_POINTS or len(tag) < 12 + 2 * n:
            raise ProfileError(f"curveType of {n} points does not fit its tag")
        if n == 0:
            return ToneCurve("identity")
        points = struct.unpack_from(f">{n}H", tag, 12)
        if n == 1:
            return ToneCurve("gamma", (points[0] / 256.0,))
        return ToneCurve("table", tuple(p / 65535.0 for p in points))
    if kind == b"para":
        if len(tag) < 12:
            raise ProfileError("truncated parametricCurveType")
        (function,) = struct.unpack_from(">H", tag, 8)
        if function not in _PARAMETRIC_COUNTS:
            raise ProfileError(f"parametric curve of unknown function type {function}")
        count = _PARAMETRIC_COUNTS[function]
        if len(tag) < 12 + 4 * count:
            raise ProfileError("truncated parametricCurveType")
        return ToneCurve("parametric", _s15(tag, 12, count), function)
    raise ProfileError(f"a tone curve of type {kind!r}")


def read_matrix_shaper(data: bytes, name: str = "") -> MatrixShaper | None:
    """The matrix/TRC model of ICC profile bytes; None when the profile has no such model (a
    LUT-based or CMYK profile).

    Raises:
        ProfileError: the bytes are not a well-formed profile, or its tags are malformed.
    """
    try:
        tags = _tags(data)
        space = data[16:20]
        name = name or space.decode("ascii", "replace").strip()
        if space == b"GRAY" and b"kTRC" in tags:
            grey = (_curve(tags[b"kTRC"]),)
            _check_curves(grey)
            return MatrixShaper(name, grey, None)
        needed = (b"rXYZ", b"gXYZ", b"bXYZ", b"rTRC", b"gTRC", b"bTRC")
        if space != b"RGB " or not all(t in tags for t in needed):
            return None
        colorants = np.array([_xyz(tags[t]) for t in needed[:3]], dtype=np.float64).T
        curves = tuple(_curve(tags[t]) for t in needed[3:])
    except struct.error as exc:
        raise ProfileError(f"truncated profile ({exc})") from exc
    if not np.all(np.isfinite(colorants)) or abs(np.linalg.det(colorants)) < 1e-6:
        raise ProfileError("its colorants are degenerate")
    _check_curves(curves)
    return MatrixShaper(name, curves, colorants)


def _check_curves(curves) -> None:
    """A tone curve must give finite values on [0, 1] (a zero gamma table is fine, a negative
    gamma is infinite at 0): what the bytes of a user's file say is checked, not trusted."""
    grid = np.linspace(0.0, 1.0, 257)
    with np.errstate(all="ignore"):
        if not all(np.all(np.isfinite(curve(grid))) for curve in curves):
            raise ProfileError("a tone curve is not finite on [0, 1]")


@functools.lru_cache(maxsize=1)
def srgb_colorants() -> np.ndarray:
    """(3, 3) D50 colorants of littlecms's built-in sRGB profile (the 8-bit path's target)."""
    from PIL import ImageCms

    data = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    shaper = read_matrix_shaper(data)
    assert shaper is not None and shaper.colorants is not None
    return shaper.colorants
