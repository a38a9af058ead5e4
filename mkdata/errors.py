"""Typed errors of mkdata.

Every error a user can cause by bad input derives from :class:`MkdataError`, names the file it is
about (``path``) and gives the reason in one line; the CLI prints ``str(error)`` and exits with
status 2 instead of a traceback.
"""

from __future__ import annotations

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
