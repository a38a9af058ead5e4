"""The face setup is resolved once and travels as data: it pickles whole, a build's tasks carry it,
and nothing finds a layout through the environment."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from mkdata.errors import ConfigError, LayoutError
from mkdata.face_setup import FaceSetup, GeometrySpec, resolve_face_setup
from mkdata.uv.layout import load_layout, register_layout


def test_setup_resolves_the_preset_layout_and_backend_once():
    setup = resolve_face_setup("preview", uv_size=128)
    assert setup.config.name == "preview" and setup.config.uv_size == 128
    assert setup.uv_layout == "mp468-v1" and setup.geometry == GeometrySpec("mediapipe", None)
    assert setup.prior is None  # the built-in regional prior, made per raster
    assert resolve_face_setup("preview", uv_size=256).key != setup.key
    assert resolve_face_setup("preview", uv_size=128).key == setup.key


def test_setup_pickles_whole_for_the_build_workers():
    setup = resolve_face_setup("eg2023")
    copy = pickle.loads(pickle.dumps(setup))
    assert isinstance(copy, FaceSetup) and copy.key == setup.key
    assert copy.config == setup.config
    np.testing.assert_array_equal(copy.layout.triangles, setup.layout.triangles)
    assert dict(copy.layout.holes).keys() == dict(setup.layout.holes).keys()
    assert copy.layout.meta["name"] == setup.layout.meta["name"]


def test_bad_face_model_options_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="mediapipe or flame"):
        resolve_face_setup("preview", face_model="bfm")
    with pytest.raises(ConfigError, match="--flame-dir"):
        resolve_face_setup("preview", face_model="flame")
    with pytest.raises(ConfigError, match="not a folder"):
        resolve_face_setup("preview", face_model="flame", flame_dir=tmp_path / "nothing")


def test_a_backend_layout_is_found_only_once_registered(monkeypatch):
    import mkdata.uv.layout as uv

    monkeypatch.setattr(uv, "_PROVIDERS", {})
    monkeypatch.setenv("MKDATA_FLAME_DIR", "/somewhere")  # the uv layer reads no environment
    with pytest.raises(LayoutError, match="registered in this process: none"):
        load_layout("flame2020")
    base = load_layout()
    register_layout("test-layout", lambda: base)
    assert load_layout("test-layout") is base
    with pytest.raises(LayoutError, match="cannot be replaced"):
        register_layout("mp468-v1", lambda: base)


def test_build_tasks_carry_the_setup_not_a_name(tmp_path, portraits, monkeypatch):
    """The workers get the resolved setup inside each task, and make nothing from a preset name."""
    from pathlib import Path

    import mkdata.config
    from mkdata.dataset import build as build_module
    from mkdata.dataset.build import BuildOptions, build_dataset

    tiny = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
    setup = resolve_face_setup(tiny)
    seen = []

    def execute(
        tasks, *args, function=None, **kwargs
    ):  # what a worker process gets: the pickled task
        for task in tasks:
            seen.append(task)
            yield (function or build_module.build_sample)(pickle.loads(pickle.dumps(task)))

    monkeypatch.setattr(build_module, "execute", execute)

    def no_lookups(*args, **kwargs):
        raise AssertionError("a worker looked a preset up by name")

    source = tmp_path / "src"
    source.mkdir()
    (source / "hopper.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    monkeypatch.setattr(mkdata.config, "load_pipeline", no_lookups)
    summary = build_dataset(
        source,
        tmp_path / "ds",
        BuildOptions(pipeline=tiny, setup=setup, workers=0, extractor="prior"),
    )
    assert summary.ok == 1
    assert seen and all(task["setup"] is setup for task in seen)
