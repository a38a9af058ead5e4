"""`mkdata extract` and `mkdata run`: makeup layers added to materials.exr, teaser sheet."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from mkdata.cli import app
from mkdata.io.exr import read_exr, validate_exr
from mkdata.makeup.revision import extraction_revision

runner = CliRunner()


def test_extract_adds_layers_and_keeps_the_rest(portraits, tmp_path):
    out = tmp_path / "d"
    assert (
        runner.invoke(
            app, ["decompose", str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]
        ).exit_code
        == 0
    )
    before = read_exr(out / "materials.exr")
    result = runner.invoke(app, ["extract", str(out)])
    assert result.exit_code == 0, result.output
    after = read_exr(out / "materials.exr")
    assert validate_exr(out / "materials.exr") == []
    assert {"bare", "makeup", "alpha", "makeup_blend"} <= set(after.layers)
    np.testing.assert_array_equal(after.layer("albedo"), before.layer("albedo"))
    a, b, m, d = (after.layer(k) for k in ("alpha", "bare", "makeup", "albedo"))
    # the blend holds in the file, up to half-float storage
    assert np.abs(a * b + (1 - a) * m - d).max() < 5e-3
    assert after.attributes["mkdata:extractor"] == "prior"
    assert after.attributes["mkdata:extraction_revision"] == extraction_revision()


def test_extract_errors(tmp_path):
    result = runner.invoke(app, ["extract", str(tmp_path)])
    assert result.exit_code == 2 and "run mkdata decompose first" in result.output


def test_learned_extractor_not_available(portraits, tmp_path):
    out = tmp_path / "d"
    assert (
        runner.invoke(
            app, ["decompose", str(portraits["astronaut"]), "-o", str(out), "--pipeline", "preview"]
        ).exit_code
        == 0
    )
    result = runner.invoke(app, ["extract", str(out), "--extractor", "model.ckpt"])
    assert result.exit_code == 2 and "no such extractor checkpoint" in result.output
    assert "bare" not in read_exr(out / "materials.exr").layers  # nothing was changed


@pytest.mark.slow
def test_run_writes_everything(portraits, tmp_path):
    result = runner.invoke(
        app, ["run", str(portraits["grace_hopper"]), "-o", str(tmp_path), "--pipeline", "preview"]
    )
    assert result.exit_code == 0, result.output
    exr = read_exr(tmp_path / "materials.exr")
    assert {"albedo", "bare", "alpha", "makeup_blend", "reconstruction"} <= set(exr.layers)
    assert exr.attributes["mkdata:extraction_revision"] == extraction_revision()
    assert (tmp_path / "teaser.png").is_file() and (tmp_path / "lighting.json").is_file()


def test_run_portrait_reports_each_step_in_order(portraits):
    from pathlib import Path

    from mkdata.config import load_pipeline
    from mkdata.pipeline import run_portrait

    tiny = load_pipeline(str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml"))
    calls = []
    result = run_portrait(
        portraits["grace_hopper"], config=tiny, progress=lambda *call: calls.append(call)
    )
    stages = [stage for stage, _, _ in calls]
    # unwrap, the decomposition's stages as they go, then the extraction; each ends done
    assert stages[:2] == ["unwrap", "unwrap"] and stages[-2:] == ["extract", "extract"]
    middle = list(dict.fromkeys(stages[2:-2]))
    assert middle[0] == "coarse" and middle[-1] == "refine", middle
    for stage in ("unwrap", "coarse", "refine", "extract"):
        last = [c for c in calls if c[0] == stage][-1]
        assert last[1] == last[2] > 0, last
    assert result.made_up.alpha.shape[-1] == tiny.uv_size
