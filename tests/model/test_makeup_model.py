"""Makeup models fitted on a dataset: kinds, held-out curves, metadata, CLI; reconstruction."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.dataset.catalog import read_catalog
from mkdata.dataset.model_fit import fit_dataset
from mkdata.errors import ConfigError
from mkdata.model.makeup_model import MakeupModel, compose, is_holdout

runner = CliRunner()


def test_alpha_model_composes_the_extraction_blend_exactly(synthetic_dataset):
    from mkdata.dataset.catalog import load_textures, read_catalog

    row = read_catalog(synthetic_dataset, "label == 'makeup'").iloc[0]
    t = load_textures(synthetic_dataset, row)
    chw = {k: v.transpose(2, 0, 1) for k, v in t.items()}
    feature = np.concatenate([chw["makeup_blend"], 1 - chw["alpha"]])
    np.testing.assert_allclose(compose("alpha", chw["bare"], feature), chw["albedo"], atol=2e-3)


@pytest.mark.parametrize("kind", ["residual", "alpha"])
def test_a_two_parameter_lipstick_family_needs_two_components(synthetic_dataset, kind):
    model = fit_dataset(synthetic_dataset, kind=kind, n_components=6, holdout=0.25)
    curve = {int(k): v for k, v in model.meta["holdout_rmse_by_k"].items()}
    assert len(model.meta["holdout_ids"]) >= 2
    assert not set(model.meta["holdout_ids"]) & set(model.meta["sample_ids"])
    assert curve[0] > 3 * curve[2], curve  # colour and opacity: two directions carry it
    assert curve[2] < 0.01 and curve[6] <= curve[2] + 1e-6
    assert model.pca.explained_variance_ratio_[:2].sum() > 0.95
    assert model.meta["uv_layout"] == "mp468-v1" and model.meta["peak_memory_bound_mib"] > 0


def test_albedo_model_is_a_prior_the_coarse_step_loads(synthetic_dataset, tmp_path):
    from mkdata.priors import load_albedo_prior
    from mkdata.uv.layout import load_layout, rasterize_layout

    model = fit_dataset(synthetic_dataset, kind="albedo", n_components=5, holdout=0)
    assert len(model.meta["sample_ids"]) == 30  # bare of the makeup samples + albedo of the others
    path = model.save(tmp_path / "albedo.npz")
    prior = load_albedo_prior(path, rasterize_layout(load_layout(), 64))
    assert prior.mean.shape == (3, 64, 64) and prior.basis.shape == (5, 3, 64, 64)


def test_save_load_info_and_uv_size(synthetic_dataset, tmp_path):
    model = fit_dataset(synthetic_dataset, kind="residual", n_components=3, uv_size=64, holdout=0)
    assert model.uv_size == 64
    loaded = MakeupModel.load(model.save(tmp_path / "m.npz"))
    assert loaded.kind == "residual" and loaded.n_components == 3
    np.testing.assert_array_equal(loaded.sample(2, random_state=0), model.sample(2, random_state=0))
    info = loaded.info()
    assert info["samples"] == 24 and len(info["explained_variance_ratio"]) == 3
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ConfigError):
        MakeupModel.load(tmp_path / "bad.npz")
    with pytest.raises(ConfigError, match="no ok samples"):
        fit_dataset(synthetic_dataset, where="label == 'nothing'")
    # one sample selected and held out: the error says where the samples went
    one = read_catalog(synthetic_dataset, where="label == 'makeup'")["id"].iloc[:1]
    with pytest.raises(ConfigError, match=r"1 ok for a residual model, 1 of them held out"):
        fit_dataset(synthetic_dataset, ids=list(one), holdout=0.999)
    # two selected and one of them held out: it says that --holdout 0 keeps both
    two = read_catalog(synthetic_dataset, where="label == 'makeup'")["id"]
    held = [i for i in two if is_holdout(i, 0.5)][:1]
    kept = [i for i in two if not is_holdout(i, 0.5)][:1]
    with pytest.raises(ConfigError, match=r"1 of them held out .*; --holdout 0 holds none out$"):
        fit_dataset(synthetic_dataset, ids=held + kept, holdout=0.5)
    assert fit_dataset(synthetic_dataset, ids=held + kept, holdout=0).info()["samples"] == 2


def test_cli_fit_info_sample(synthetic_dataset, tmp_path):
    out = tmp_path / "m.npz"
    result = runner.invoke(
        app,
        [
            "model",
            "fit",
            str(synthetic_dataset),
            "-o",
            str(out),
            "--kind",
            "alpha",
            "--components",
            "4",
        ],
    )
    assert result.exit_code == 0, result.output
    assert out.with_suffix(".components.png").is_file() and out.with_suffix(".curve.png").is_file()
    assert "fit alpha" in result.output  # the progress bar, once textures are read
    # a --where that selects nothing: the one-line error, and no empty bar drawn before it
    nothing = ["model", "fit", str(synthetic_dataset), "-o", str(tmp_path / "none.npz")]
    result = runner.invoke(app, [*nothing, "--where", "label == 'nothing'"])
    assert result.exit_code == 2 and "no ok samples" in result.output
    assert "fit residual" not in result.output, result.output
    # more components than the samples allow: the line says how many and why
    more = ["model", "fit", str(synthetic_dataset), "-o", str(tmp_path / "k.npz"), "--kind"]
    result = runner.invoke(app, [*more, "alpha", "--components", "400", "--holdout", "0"])
    assert result.exit_code == 0, result.output
    said = re.search(
        r"(\d+) components \(of --components 400: the most (\d+) training textures give\)",
        " ".join(result.output.split()),
    )
    assert (
        said
        and int(said[1]) == int(said[2]) - 1 == MakeupModel.load(tmp_path / "k.npz").n_components
    ), result.output
    result = runner.invoke(app, ["model", "info", str(out)])
    assert json.loads(result.output)["kind"] == "alpha"
    result = runner.invoke(app, ["model", "sample", str(out), "-n", "3", "-o", str(tmp_path / "s")])
    assert result.exit_code == 0, result.output
    from mkdata.io.exr import read_exr

    layers = read_exr(tmp_path / "s" / "sample_000.exr").layers
    assert {"albedo", "alpha", "makeup", "makeup_blend"} <= set(layers)
    assert (tmp_path / "s" / "samples.png").is_file()


def test_reconstruction_with_the_makeup_model_fits_lips_better(synthetic_dataset, hopper, layout):
    """A real unwrapped face wearing a lipstick of the model's family, fitted with and without."""
    from mkdata.config import load_pipeline
    from mkdata.makeup.synthetic import apply_makeup
    from mkdata.model.reconstruct import ReconstructSettings, fit_with_makeup
    from mkdata.priors import builtin_prior
    from mkdata.render.unwrap import UVTexture
    from mkdata.steps.unwrap import unwrap_loaded

    from .conftest import lipstick_look

    image, geometry = hopper
    config = load_pipeline("preview").with_overrides(uv_size=128)
    unwrapped = unwrap_loaded(image, geometry, config=config, layout=layout)
    texture = unwrapped.texture
    look = apply_makeup(
        torch.ones(3, 128, 128) * 0.5,
        lipstick_look(None, (0.6, 0.08, 0.25), 0.85),
        unwrapped.raster,
    )
    a = 1 - look.alpha
    shading = texture.observed.mean(0, keepdim=True) / 0.45
    made = texture.observed * (1 - a) + a * look.makeup * shading
    painted = UVTexture(
        **{**{f: getattr(texture, f) for f in texture.__dataclass_fields__}, "observed": made}
    )
    model = fit_dataset(synthetic_dataset, kind="residual", n_components=4, holdout=0)
    settings = ReconstructSettings(fit_size=64, iterations=400)
    prior = builtin_prior(unwrapped.raster)
    with_model = fit_with_makeup(painted, unwrapped.raster, prior, model, settings)
    without = fit_with_makeup(painted, unwrapped.raster, prior, None, settings)
    assert with_model.region_errors["lips"] < 0.8 * without.region_errors["lips"]
    assert with_model.codes is not None and with_model.codes.abs().sum() > 0


def test_cli_reconstruct_writes_the_comparison(synthetic_dataset, portraits, tmp_path):
    from pathlib import Path

    tiny = str(Path(__file__).resolve().parents[1] / "data" / "tiny-pipeline.toml")
    model = fit_dataset(synthetic_dataset, kind="alpha", n_components=3, holdout=0).save(
        tmp_path / "a.npz"
    )
    out = tmp_path / "rec"
    result = runner.invoke(
        app,
        [
            "reconstruct",
            str(portraits["grace_hopper"]),
            "--model",
            str(model),
            "-o",
            str(out),
            "--pipeline",
            tiny,
            "--iterations",
            "40",
        ],
    )
    assert result.exit_code == 0, result.output
    record = json.loads((out / "code.json").read_text())
    assert len(record["makeup_code"]) == 3 and record["kind"] == "alpha"
    assert set(record["photometric_error_by_region"]) >= {"lips", "eye_surrounds"}
    assert (out / "sheet.png").is_file() and (out / "render_with_model.png").is_file()


def test_a_truncated_model_file_is_one_line_everywhere(synthetic_dataset, tmp_path):
    """The landed hole: a truncated .npz gave a zipfile.BadZipFile traceback."""
    model = fit_dataset(synthetic_dataset, kind="albedo", n_components=2, holdout=0).save(
        tmp_path / "bare.npz"
    )
    data = model.read_bytes()
    for name, size in (("trunc.npz", len(data) // 2), ("head.npz", 30), ("empty.npz", 0)):
        bad = tmp_path / name
        bad.write_bytes(data[:size])
        for args in (
            ["model", "info", str(bad)],
            ["model", "sample", str(bad), "-o", str(tmp_path / "s")],
            ["extract", str(tmp_path), "--extractor", f"prior:{bad}"],
        ):
            result = runner.invoke(app, args)
            assert result.exit_code == 2, (args, result.output)
            assert name in result.output and "Traceback" not in result.output, result.output


def test_fit_dataset_is_still_importable_from_where_the_docs_used_to_say():
    import mkdata.model
    from mkdata.dataset.model_fit import fit_dataset as moved

    with pytest.warns(DeprecationWarning, match="moved to mkdata.dataset.fit_dataset"):
        from mkdata.model import fit_dataset
    assert fit_dataset is moved
    with pytest.raises(AttributeError):
        mkdata.model.no_such_name  # noqa: B018


def test_a_model_or_prior_with_nan_is_refused_in_one_line(synthetic_dataset, tmp_path):
    """A model file that reads but holds NaN (a broken fit, an edited file) would put NaN into
    every texture it makes: refused when read, naming the array."""
    import numpy as np

    model = fit_dataset(synthetic_dataset, kind="albedo", n_components=2, holdout=0).save(
        tmp_path / "bare.npz"
    )
    with np.load(model, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["components"] = arrays["components"].copy()
    arrays["components"].flat[0] = np.nan
    bad = tmp_path / "nan.npz"
    np.savez(bad, **arrays)
    for args in (
        ["model", "info", str(bad)],
        ["model", "sample", str(bad), "-o", str(tmp_path / "s")],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert "nan.npz: cannot use the model: components holds NaN" in result.output
    assert not (tmp_path / "s").exists()
