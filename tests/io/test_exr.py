"""EXR write/read round trips and schema checks."""

from __future__ import annotations

import numpy as np
import pytest

from mkdata.errors import SchemaError
from mkdata.io.exr import exr_schema, read_exr, validate_exr, write_exr


def test_round_trip_half(tmp_path, rng):
    observed = rng.random((16, 16, 3)).astype(np.float32)
    visibility = rng.random((16, 16)).astype(np.float32)
    path = write_exr(
        tmp_path / "uv.exr",
        {"observed": observed, "visibility": visibility},
        kind="uv",
        attributes={"mkdata:uv_layout": "mp468-v1"},
    )
    image = read_exr(path)
    np.testing.assert_allclose(image.layer("observed"), observed, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(image.layer("visibility")[..., 0], visibility, rtol=1e-3, atol=1e-4)
    assert image.attributes["mkdata:uv_layout"] == "mp468-v1"
    assert image.attributes["mkdata:colorspace"] == "lin_srgb"
    assert validate_exr(path) == []
    assert not [p for p in tmp_path.iterdir() if p.name != "uv.exr"], "temporary file left behind"


def test_channel_names_follow_the_schema(tmp_path):
    import OpenImageIO as oiio

    path = write_exr(
        tmp_path / "uv.exr",
        {"observed": np.zeros((4, 4, 3)), "visibility": np.zeros((4, 4))},
        kind="uv",
    )
    spec = oiio.ImageInput.open(str(path)).spec()
    expected = {
        f"{layer}.{c}"
        for layer, s in exr_schema()["files"]["uv"]["layers"].items()
        for c in s["channels"]
    }
    assert (
        set(spec.channelnames)
        == expected
        == {"observed.R", "observed.G", "observed.B", "visibility.Y"}
    )
    formats = spec.channelformats or [spec.format] * spec.nchannels  # empty when all channels agree
    assert {str(f) for f in formats} == {"half"}


def test_schema_violations(tmp_path):
    with pytest.raises(SchemaError, match="not in the 'uv' layout"):
        write_exr(tmp_path / "a.exr", {"albedo": np.zeros((4, 4, 3))}, kind="uv")
    with pytest.raises(SchemaError, match="2 channels"):
        write_exr(tmp_path / "a.exr", {"observed": np.zeros((4, 4, 2))}, kind="uv")
    with pytest.raises(SchemaError, match="other layers"):
        write_exr(
            tmp_path / "a.exr",
            {"observed": np.zeros((4, 4, 3)), "visibility": np.zeros((5, 5))},
            kind="uv",
        )
    assert not (tmp_path / "a.exr").exists()


def test_failed_write_keeps_the_previous_file(tmp_path):
    path = write_exr(
        tmp_path / "uv.exr",
        {"observed": np.ones((4, 4, 3)), "visibility": np.ones((4, 4))},
        kind="uv",
    )
    with pytest.raises(SchemaError):
        write_exr(
            path, {"observed": np.zeros((4, 4, 3)), "visibility": np.zeros((8, 8))}, kind="uv"
        )
    assert read_exr(path).layer("observed").min() == 1.0


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_exr_files_follow_the_umask_like_every_other_output(tmp_path, umask):
    import os
    import stat

    old = os.umask(umask)
    try:
        path = write_exr(
            tmp_path / f"m{umask:o}.exr",
            {"albedo": np.zeros((8, 8, 3), np.float32)},
            kind="materials",
        )
        png = tmp_path / f"p{umask:o}.txt"
        png.write_text("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(png.stat().st_mode) == 0o666 & ~umask


def test_a_failed_write_always_says_why(tmp_path, monkeypatch):
    """The landed hole: a full disk gave failed rows "cannot write ...exr: " with no reason."""
    import errno
    import shutil
    from collections import namedtuple

    from mkdata.io.exr import _write_error

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 4096, 4096))
    full = _write_error("cannot write materials.exr", "", tmp_path / "materials.exr")
    assert full.errno == errno.ENOSPC and "no space left on device" in str(full)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**12, 0, 10**12))
    other = _write_error("cannot write materials.exr", "", tmp_path / "materials.exr")
    assert str(other).endswith("OpenImageIO gave no reason")
    assert str(
        _write_error("cannot write m.exr", "disk quota exceeded", tmp_path / "m.exr")
    ).endswith(": disk quota exceeded")
