"""The prior extractor with a bare-skin subspace (``--extractor prior:MODEL.npz``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.errors import ConfigError
from mkdata.makeup.bare_subspace import BareSubspace
from mkdata.makeup.prior_extractor import PriorExtractor
from mkdata.makeup.synthetic import Lipstick, MakeupSpec, apply_makeup
from mkdata.synthetic import skin_albedo
from mkdata.uv.layout import load_layout, rasterize_layout

SIZE = 128
#: a natural lip colour far darker and bluer than the built-in lip/skin ratio expects
PURPLE_LIPS = torch.tensor([0.55, 0.45, 0.95])


@pytest.fixture(scope="module")
def raster():
    return rasterize_layout(load_layout(), SIZE)


def purple_lipped(raster, seed):
    bare = skin_albedo(raster, np.random.default_rng(seed))
    bare[:, raster.masks["lips"]] *= PURPLE_LIPS[:, None]
    return bare.clamp(0, 1)


@pytest.fixture(scope="module")
def bare_model_file(raster, tmp_path_factory):
    """An albedo model fitted by mkdata model fit on the non-makeup samples of a dataset of
    purple-lipped bare faces (and some made-up ones, which the --where filter leaves out)."""
    from mkdata.dataset.textures import write_texture_dataset

    hwc = lambda x: x.permute(1, 2, 0).numpy()  # noqa: E731
    items = []
    for i in range(30):
        bare = purple_lipped(raster, 100 + i)
        made = apply_makeup(
            bare,
            MakeupSpec(lipstick=Lipstick((0.9, 0.1, 0.1), 0.9)) if i < 6 else MakeupSpec(),
            raster,
        )
        items.append(
            {
                "key": f"f{i}",
                "label": "makeup" if i < 6 else "non-makeup",
                "layers": {
                    "albedo": hwc(made.albedo),
                    "bare": hwc(made.bare),
                    "makeup": hwc(made.makeup),
                    "alpha": hwc(made.alpha),
                    "makeup_blend": hwc(made.makeup_blend),
                },
            }
        )
    root = tmp_path_factory.mktemp("bare-ds")
    dataset = write_texture_dataset(root / "ds", items, name="purple-lips")
    out = root / "bare.npz"
    result = CliRunner().invoke(
        app,
        [
            "model",
            "fit",
            str(dataset),
            "-o",
            str(out),
            "--kind",
            "albedo",
            "--where",
            "label == 'non-makeup'",
            "--components",
            "8",
            "--holdout",
            "0",
        ],
    )
    assert result.exit_code == 0, result.output
    return out


def test_projection_recovers_a_face_of_the_subspace(raster):
    g = torch.Generator().manual_seed(0)
    mean = torch.rand(3, SIZE, SIZE, generator=g) * 0.5
    basis = torch.randn(4, 3, SIZE, SIZE, generator=g) * 0.05
    space = BareSubspace("t", raster.layout.name, mean, basis)
    coeff = torch.tensor([1.0, -0.5, 0.3, 2.0])
    face = mean + torch.einsum("k,kchw->chw", coeff, basis)
    weight = torch.zeros(1, SIZE, SIZE)
    weight[:, : SIZE // 2] = 1  # half the texels are enough to find the coefficients
    got = space.project(face, weight, noise=1e-3)
    assert (got - face).abs().max() < 1e-3
    # MAP: with a large noise the prior wins and the estimate shrinks to the mean
    shrunk = space.project(face, weight, noise=100.0)
    assert (shrunk - mean).abs().max() < 0.05 * (face - mean).abs().max()


def test_a_subspace_over_some_regions_gives_its_projection_there_and_the_field_elsewhere(
    raster, bare_model_file
):
    space = BareSubspace.load(bare_model_file)
    albedo = purple_lipped(raster, 300)
    lips = raster.masks["lips"]
    plain = PriorExtractor().bare_prior(albedo, raster)[0]
    everywhere = PriorExtractor(bare_subspace=space).bare_prior(albedo, raster)[0]
    over_lips = PriorExtractor(bare_subspace=space, subspace_regions=("lips",))
    got = over_lips.bare_prior(albedo, raster)[0]
    assert torch.equal(got[:, lips], everywhere[:, lips])
    assert torch.equal(got[:, ~lips], plain[:, ~lips])
    assert not torch.equal(everywhere[:, ~lips], plain[:, ~lips])  # the two priors do differ


def test_subspace_removes_false_makeup_on_unusual_natural_lips(raster, bare_model_file):
    skin, lips = raster.masks["skin"], raster.masks["lips"]
    held_out = purple_lipped(raster, 7)  # not in the dataset
    plain = PriorExtractor().extract(held_out, raster)
    with_space = PriorExtractor(bare_subspace=BareSubspace.load(bare_model_file)).extract(
        held_out, raster
    )
    # the built-in lip/skin ratio calls purple lips lipstick, the subspace knows them
    assert float((1 - plain.alpha[0])[lips].mean()) > 0.3
    assert float((1 - with_space.alpha[0])[lips].mean()) < 0.05
    assert float((1 - with_space.alpha[0])[skin].mean()) < 0.01


def test_subspace_recovers_the_bare_lips_under_lipstick(raster, bare_model_file):
    lips = raster.masks["lips"]
    made = apply_makeup(
        purple_lipped(raster, 8), MakeupSpec(lipstick=Lipstick((0.85, 0.15, 0.2), 0.8)), raster
    )
    plain = PriorExtractor().extract(made.albedo, raster)
    with_space = PriorExtractor(bare_subspace=BareSubspace.load(bare_model_file)).extract(
        made.albedo, raster
    )
    err = lambda out: float((out.bare - made.bare)[:, lips].pow(2).mean().sqrt())  # noqa: E731
    assert float((1 - with_space.alpha[0])[lips].mean()) > 0.5  # the lipstick is found
    assert err(with_space) < 0.5 * err(plain)
    # the blend holds exactly whatever the prior
    blend = with_space.alpha * with_space.bare + (1 - with_space.alpha) * with_space.makeup
    assert (blend - made.albedo).abs()[:, raster.covered].max() < 1e-4


def test_bad_bare_models_are_refused(raster, bare_model_file, tmp_path):
    with pytest.raises(ConfigError, match="no such bare-skin model"):
        BareSubspace.load(tmp_path / "missing.npz")
    space = BareSubspace.load(bare_model_file)
    other = BareSubspace(space.name, "flame2020", space.mean, space.basis)
    with pytest.raises(ConfigError, match="UV layout"):
        PriorExtractor(bare_subspace=other).extract(purple_lipped(raster, 1), raster)


def test_cli_extract_with_a_bare_model(portraits, bare_model_file, tmp_path):
    from mkdata.io.exr import read_exr

    runner = CliRunner()
    out = tmp_path / "d"
    assert (
        runner.invoke(
            app, ["decompose", str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]
        ).exit_code
        == 0
    )
    result = runner.invoke(
        app, ["extract", str(out), "--extractor", f"prior:{tmp_path / 'nope.npz'}"]
    )
    assert result.exit_code == 2 and "no such bare-skin model" in result.output
    assert "bare" not in read_exr(out / "materials.exr").layers  # nothing was changed
    result = runner.invoke(app, ["extract", str(out), "--extractor", f"prior:{bare_model_file}"])
    assert result.exit_code == 0, result.output
    exr = read_exr(out / "materials.exr")
    assert exr.attributes["mkdata:extractor"] == f"prior:{bare_model_file}"
    assert {"bare", "alpha"} <= set(exr.layers)


def test_build_records_the_bare_model_by_content(bare_model_file, tmp_path):
    from mkdata.dataset.build import extractor_identity

    ident = extractor_identity(f"prior:{bare_model_file}")
    assert ident.startswith("prior:bare.npz:") and len(ident.split(":")[-1]) == 16
    copy = tmp_path / "bare.npz"
    copy.write_bytes(bare_model_file.read_bytes()[:-1] + b"x")  # same name, other content
    assert extractor_identity(f"prior:{copy}") != ident  # a changed model rebuilds the dataset
    with pytest.raises(ConfigError, match="no such bare-skin model"):
        extractor_identity(f"prior:{tmp_path / 'missing.npz'}")
