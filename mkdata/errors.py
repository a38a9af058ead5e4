"""Typed errors of mkdata.

Every error a user can cause by bad input derives from :class:`MkdataError`, names the file it is
about (``path``) and gives the reason in one line; the CLI prints ``str(error)`` and exits with
status 2 instead of a traceback.
"""

from __future__ import annotations

import math
from pathlib import Path


class MkdataError(Exception):
    """Base class: an input problem that mkdata reports in one line."""

    def __init__(self, reason: str, path: str | Path | None = None) -> None:
        self.reason = reason
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {reason}" if self.path else reason)


class ImageReadError(MkdataError):
    """The file cannot be decoded as an image (not an image, truncated, unsupported)."""


class ImageTooLargeError(MkdataError):
    """The image has more pixels than the configured limit (refused before decoding)."""


class FaceNotFoundError(MkdataError):
    """No face was detected in the image."""


class FaceTooSmallError(MkdataError):
    """The detected face is too small to texture."""


class FaceCutError(MkdataError):
    """The detected face is cut by the image border."""


class LabelMapError(MkdataError):
    """A segmentation label map does not fit its image or its label order."""


class LayoutError(MkdataError):
    """A UV layout file is malformed or has the wrong topology."""


class SchemaError(MkdataError):
    """Data does not follow the versioned contract in ``schemas/``."""


class ConfigError(MkdataError):
    """A pipeline preset or option is invalid."""


def check_number(
    option: str,
    value,
    *,
    at_least: float | None = None,
    above: float | None = None,
    at_most: float | None = None,
    below: float | None = None,
) -> None:
    """A one-line :class:`ConfigError` naming ``option`` unless ``value`` is a finite number
    within the bounds given: ``at_least <= value``, ``above < value``, ``value <= at_most``,
    ``value < below``. ``None`` (an option left out) passes. Comparisons alone let NaN through
    (every comparison with NaN is false), so finiteness is checked first."""
    if value is None:
        return
    bounds = [
        (at_least, ">=", lambda b: value >= b),
        (above, ">", lambda b: value > b),
        (at_most, "<=", lambda b: value <= b),
        (below, "<", lambda b: value < b),
    ]
    wanted = " and ".join(f"{sign} {b:g}" for b, sign, _ in bounds if b is not None)
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number) or not all(ok(b) for b, _, ok in bounds if b is not None):
        if isinstance(value, int) and wanted:
            raise ConfigError(f"{option} must be {wanted}, got {value}")
        rule = f"a finite number {wanted}" if wanted else "a finite number"
        raise ConfigError(f"{option} must be {rule}, got {value!r}")
