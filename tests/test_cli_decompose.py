"""`mkdata decompose` end to end, outputs checked against the schemas."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.io.exr import exr_schema, read_exr, validate_exr

runner = CliRunner()


@pytest.fixture(scope="module")
def decomposed(portraits, tmp_path_factory):
    out = tmp_path_factory.mktemp("decompose")
    result = runner.invoke(
        app, ["decompose", str(portraits["grace_hopper"]), "-o", str(out), "--pipeline", "preview"]
    )
    assert result.exit_code == 0, result.output
    return out


def test_materials_exr_has_every_layer(decomposed):
    assert validate_exr(decomposed / "materials.exr") == []
    exr = read_exr(decomposed / "materials.exr")
    required = [
        k for k, v in exr_schema()["files"]["materials"]["layers"].items() if not v.get("optional")
    ]
    assert set(required) <= set(exr.layers)
    assert exr.layer("albedo").shape == (256, 256, 3) and exr.layer("normal").shape == (256, 256, 3)
    assert exr.attributes["mkdata:pipeline"] == "preview"
    for name in required:
        assert (decomposed / "previews" / f"{name}.png").is_file()
    assert (decomposed / "sheet.png").is_file()


def test_lighting_and_metrics(decomposed):
    lighting = json.loads((decomposed / "lighting.json").read_text())
    assert len(lighting["sh_refined"]) == 3 and len(lighting["sh_refined"][0]) == 9
    assert len(lighting["light_stage"]["intensities"]) == 20
    assert abs(sum(x * x for x in lighting["light_direction_refined"]) - 1) < 1e-4
    metrics = json.loads((decomposed / "metrics.json").read_text())
    table = metrics["image_table1_srgb"]
    assert table["refined"]["rmse"] < table["coarse"]["rmse"]
    assert table["refined"]["ssim"] > table["coarse"]["ssim"]
    assert metrics["perceptual_loss"] == "structural" and metrics["completer"] == "mirror"


@pytest.mark.realdata
def test_real_makeup_portrait_meets_the_papers_table1(shared_data, tmp_path):
    image = shared_data / "mt-sample" / "images" / "makeup" / "XMY-014.png"
    seg = shared_data / "mt-sample" / "segs" / "makeup" / "XMY-014.png"
    result = runner.invoke(
        app,
        ["decompose", str(image), "-o", str(tmp_path), "--mask", str(seg), "--pipeline", "preview"],
    )
    assert result.exit_code == 0, result.output
    table = json.loads((tmp_path / "metrics.json").read_text())["image_table1_srgb"]
    assert table["refined"]["rmse"] < 0.055  # the paper's best RMSE on MT/LADN
