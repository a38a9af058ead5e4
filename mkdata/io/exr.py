"""Multi-layer OpenEXR files through OpenImageIO, following ``schemas/exr-v1.json``.

Layers are written as channels ``layer.channel`` (``observed.R``, ``visibility.Y``); the pixel type
of each layer (half or float) comes from the schema. Writes are atomic: a temporary file in the
same folder is renamed over the target, so a crash never leaves a partial EXR under its name.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mkdata import __version__
from mkdata.color import LINEAR_COLORSPACE
from mkdata.errors import SchemaError
from mkdata.io.files import default_file_mode
from mkdata.resources import load_schema

SCHEMA_FILE = "exr-v1.json"


def exr_schema() -> dict:
    return load_schema(SCHEMA_FILE)


@dataclass(frozen=True)
class ExrImage:
    """A read EXR: layers name -> (H, W, C) float32, and the header attributes."""

    layers: dict
    attributes: dict

    def provenance(self) -> dict:
        """The ``mkdata:`` attributes a rewrite of this file carries over: all but those
        :func:`write_exr` sets itself (schema, file kind, colour space, version)."""
        own = ("mkdata:schema", "mkdata:file", "mkdata:version", "mkdata:colorspace")
        return {
            k: v for k, v in self.attributes.items() if k.startswith("mkdata:") and k not in own
        }

    def layer(self, name: str) -> np.ndarray:
        if name not in self.layers:
            raise KeyError(f"layer {name!r} not in file (has {sorted(self.layers)})")
        return self.layers[name]


def _as_hwc(array: np.ndarray) -> np.ndarray:
    a = np.asarray(array, dtype=np.float32)
    return a[..., None] if a.ndim == 2 else a


def write_exr(
    path: str | Path,
    layers: dict[str, np.ndarray],
    *,
    kind: str,
    attributes: dict[str, str | int | float] | None = None,
) -> Path:
    """Write ``layers`` (name -> (H, W) or (H, W, C) float arrays) as one EXR of schema ``kind``.

    Raises:
        SchemaError: a layer is unknown to the schema, has the wrong channel count, or the layers
            differ in size.
    """
    import OpenImageIO as oiio

    spec_layers = exr_schema()["files"].get(kind)
    if spec_layers is None:
        raise SchemaError(f"unknown EXR file kind {kind!r}")
    spec_layers = spec_layers["layers"]
    names, formats, planes = [], [], []
    shape = None
    for name, array in layers.items():
        if name not in spec_layers:
            raise SchemaError(f"layer {name!r} is not in the {kind!r} layout of {SCHEMA_FILE}")
        a = _as_hwc(array)
        channels = spec_layers[name]["channels"]
        if a.shape[2] != len(channels):
            raise SchemaError(f"layer {name!r} has {a.shape[2]} channels, schema says {channels}")
        if shape is None:
            shape = a.shape[:2]
        elif a.shape[:2] != shape:
            raise SchemaError(f"layer {name!r} is {a.shape[:2]}, other layers are {shape}")
        pixel = oiio.HALF if spec_layers[name]["type"] == "half" else oiio.FLOAT
        names += [f"{name}.{c}" for c in channels]
        formats += [pixel] * len(channels)
        planes.append(a)
    if shape is None:
        raise SchemaError("no layers to write")
    data = np.ascontiguousarray(np.concatenate(planes, axis=2))
    spec = oiio.ImageSpec(shape[1], shape[0], data.shape[2], oiio.FLOAT)
    spec.channelnames = tuple(names)
    spec.channelformats = tuple(oiio.TypeDesc(f) for f in formats)
    spec.attribute("compression", "zip")
    header = {
        "mkdata:schema": "exr-v1",
        "mkdata:file": kind,
        "mkdata:colorspace": LINEAR_COLORSPACE,
        "mkdata:version": __version__,
        "oiio:ColorSpace": "lin_rec709",
        **(attributes or {}),
    }
    for key, value in header.items():
        spec.attribute(key, value if isinstance(value, (int, float)) else str(value))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".exr", dir=path.parent)
    os.fchmod(fd, default_file_mode())
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise _write_error(f"cannot open {path.name} for writing", oiio.geterror(), path)
        ok = out.write_image(data)
        closed = out.close()
        if not ok or closed is False:
            raise _write_error(f"cannot write {path.name}", oiio.geterror(), path)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _write_error(what: str, reason: str, path: Path) -> OSError:
    """An OSError with a reason: OpenImageIO's, or what the file system says (a full disk leaves
    OpenImageIO without a message)."""
    import errno
    import shutil

    if not reason:
        try:
            free = shutil.disk_usage(path.parent).free
        except OSError:
            free = None
        if free is not None and free < 64 * 1024 * 1024:
            return OSError(
                errno.ENOSPC, f"{what}: no space left on device ({free // 1024} KiB free)"
            )
        reason = "OpenImageIO gave no reason"
    return OSError(errno.EIO, f"{what}: {reason}")


def read_exr(path: str | Path) -> ExrImage:
    """Read every layer of an mkdata EXR as float32 (H, W, C) arrays (channels in schema order)."""
    import OpenImageIO as oiio

    path = Path(path)
    source = oiio.ImageInput.open(str(path))
    if source is None:
        raise SchemaError(f"cannot open EXR ({oiio.geterror() or 'not an EXR file'})", path)
    try:
        spec = source.spec()
        data = source.read_image(0, 0, 0, spec.nchannels, "float")
        attributes = {a.name: a.value for a in spec.extra_attribs}
    finally:
        source.close()
    if data is None:
        raise SchemaError(
            f"cannot read pixels ({oiio.geterror() or 'truncated or corrupt file'})", path
        )
    data = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    kind = attributes.get("mkdata:file")
    layout = exr_schema()["files"].get(kind, {}).get("layers", {})
    by_layer: dict[str, dict[str, np.ndarray]] = {}
    for i, full in enumerate(spec.channelnames):
        layer, _, channel = full.rpartition(".")
        by_layer.setdefault(layer or "", {})[channel] = data[..., i]
    layers = {}
    for layer, channels in by_layer.items():
        order = layout.get(layer, {}).get("channels") or sorted(channels)
        layers[layer] = np.stack([channels[c] for c in order if c in channels], axis=2)
    return ExrImage(layers=layers, attributes=attributes)


def validate_exr(path: str | Path) -> list[str]:
    """Problems of an EXR against the schema (an empty list when it conforms)."""
    image = read_exr(path)
    problems = []
    kind = image.attributes.get("mkdata:file")
    files = exr_schema()["files"]
    if image.attributes.get("mkdata:schema") != "exr-v1":
        problems.append("missing or wrong mkdata:schema attribute")
    if kind not in files:
        return problems + [f"unknown file kind {kind!r}"]
    for name, spec in files[kind]["layers"].items():
        if spec.get("optional"):
            continue
        if name not in image.layers:
            problems.append(f"missing layer {name!r}")
        elif image.layers[name].shape[2] != len(spec["channels"]):
            problems.append(f"layer {name!r} has {image.layers[name].shape[2]} channels")
    for name in image.layers:
        if name not in files[kind]["layers"]:
            problems.append(f"layer {name!r} is not in the schema")
    return problems
