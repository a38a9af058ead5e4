"""Minimal ICC v2 RGB matrix/TRC display profiles, written for the tests (no ICC file ships with
the test machines and Pillow only builds sRGB, Lab and XYZ profiles)."""

from __future__ import annotations

import struct

#: sRGB's colorants adapted to the D50 connection space (Bradford), as in the standard profile
SRGB_D50 = ((0.4361, 0.2225, 0.0139), (0.3851, 0.7169, 0.0971), (0.1431, 0.0606, 0.7141))
#: Display P3's colorants adapted to D50 (Bradford)
P3_D50 = ((0.5151, 0.2412, -0.0011), (0.2920, 0.6922, 0.0419), (0.1571, 0.0666, 0.7841))
D50 = (0.9642, 1.0, 0.8249)


def _s15(value: float) -> bytes:
    return struct.pack(">i", round(value * 65536))


def _xyz(xyz) -> bytes:
    return b"XYZ " + b"\0" * 4 + b"".join(_s15(v) for v in xyz)


def _curve(gamma: float) -> bytes:
    return b"curv" + b"\0" * 4 + struct.pack(">I", 1) + struct.pack(">H", round(gamma * 256))


def _description(text: str) -> bytes:
    ascii_text = text.encode("ascii") + b"\0"
    body = struct.pack(">I", len(ascii_text)) + ascii_text
    return b"desc" + b"\0" * 4 + body + b"\0" * 8 + b"\0" * 3 + b"\0" * 67


def parametric_curve(function: int, *params: float) -> bytes:
    """An ICC ``parametricCurveType`` of the given function type and parameters."""
    return b"para" + b"\0" * 4 + struct.pack(">HH", function, 0) + b"".join(_s15(v) for v in params)


def table_curve(values) -> bytes:
    """An ICC ``curveType`` table of values in [0, 1]."""
    points = [round(v * 65535) for v in values]
    return b"curv" + b"\0" * 4 + struct.pack(f">I{len(points)}H", len(points), *points)


def matrix_profile(
    name: str, colorants=SRGB_D50, gamma: float = 2.2, curve: bytes | None = None
) -> bytes:
    """An RGB display profile with the given (red, green, blue) D50 colorants and one tone curve
    for all channels (a power law of ``gamma``, or the ``curve`` tag given)."""
    trc = curve if curve is not None else _curve(gamma)
    return _profile(
        b"RGB ",
        [
            (b"desc", _description(name)),
            (b"wtpt", _xyz(D50)),
            (b"rXYZ", _xyz(colorants[0])),
            (b"gXYZ", _xyz(colorants[1])),
            (b"bXYZ", _xyz(colorants[2])),
            (b"rTRC", trc),
            (b"gTRC", trc),
            (b"bTRC", trc),
            (b"cprt", b"text" + b"\0" * 4 + b"public domain\0"),
        ],
    )


def grey_profile(name: str, gamma: float = 2.2) -> bytes:
    """A grey display profile with a power-law tone curve."""
    return _profile(
        b"GRAY",
        [
            (b"desc", _description(name)),
            (b"wtpt", _xyz(D50)),
            (b"kTRC", _curve(gamma)),
            (b"cprt", b"text" + b"\0" * 4 + b"public domain\0"),
        ],
    )


def _profile(space: bytes, tags: list) -> bytes:
    offset = 128 + 4 + 12 * len(tags)
    table, data = b"", b""
    for signature, body in tags:
        body += b"\0" * (-len(body) % 4)
        table += signature + struct.pack(">II", offset + len(data), len(body))
        data += body
    size = offset + len(data)
    header = (
        struct.pack(">I", size)
        + b"\0" * 4
        + struct.pack(">I", 0x02100000)
        + b"mntr"
        + space
        + b"XYZ "
        + b"\0" * 12
        + b"acsp"
        + b"\0" * 24
        + struct.pack(">I", 0)
        + b"".join(_s15(v) for v in D50)
        + b"\0" * 4
        + b"\0" * 44
    )
    assert len(header) == 128, len(header)
    return header + struct.pack(">I", len(tags)) + table + data


def png_with_profile(png: bytes, profile: bytes, name: bytes = b"icc") -> bytes:
    """PNG file bytes with an ``iCCP`` chunk holding ``profile`` inserted after the header."""
    import zlib

    body = name + b"\0\0" + zlib.compress(profile)
    chunk = (
        struct.pack(">I", len(body))
        + b"iCCP"
        + body
        + struct.pack(">I", zlib.crc32(b"iCCP" + body) & 0xFFFFFFFF)
    )
    end_of_header = 8 + 8 + 13 + 4  # signature, IHDR length and type, IHDR data, CRC
    return png[:end_of_header] + chunk + png[end_of_header:]
