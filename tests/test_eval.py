"""mkdata eval: synthetic ground truth, relighting, Table 1 and false makeup (small, fast runs)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mkdata.cli import app

TINY = str(Path(__file__).resolve().parent / "data" / "tiny-pipeline.toml")
runner = CliRunner()


@pytest.fixture(scope="module")
def bases(tmp_path_factory, portraits):
    folder = tmp_path_factory.mktemp("bases")
    (folder / "hopper.jpg").write_bytes(portraits["grace_hopper"].read_bytes())
    return folder


def test_eval_synthetic_reports_every_layer_against_the_truth(bases, tmp_path):
    out = tmp_path / "syn.json"
    result = runner.invoke(
        app,
        [
            "eval",
            "synthetic",
            "--bases",
            str(bases),
            "--n",
            "1",
            "--pipeline",
            TINY,
            "-o",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    summary = report["summary"]
    for key in (
        "albedo_rmse",
        "bare_rmse",
        "makeup_blend_rmse",
        "alpha_mae",
        "diffuse_shading_rmse",
        "specular_rmse",
        "light_angle_deg",
        "rerender_rmse",
    ):
        assert key in summary and summary[key]["n"] == 1
    # even the tiny preset recovers the albedo and the light roughly
    assert summary["albedo_rmse"]["median"] < 0.06
    assert summary["light_angle_deg"]["median"] < 20
    assert Path(report["cases"][0]["sheet"]).is_file()
    assert "data:image/png;base64," in out.with_suffix(".html").read_text()


def test_eval_relight_measures_the_spread_over_lightings(bases, tmp_path):
    out = tmp_path / "relight.json"
    result = runner.invoke(
        app,
        [
            "eval",
            "relight",
            "--bases",
            str(bases),
            "--faces",
            "1",
            "--lightings",
            "2",
            "--pipeline",
            TINY,
            "-o",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert 0 < report["summary"]["albedo_mutual_rmse"]["median"] < 0.1
    assert len(report["cases"][0]["light_angles_deg"]) == 2


@pytest.mark.parametrize("missing", ["matplotlib", "skimage"])
@pytest.mark.parametrize("command", ["synthetic", "relight"])
def test_without_the_packages_of_the_public_domain_portraits_it_says_what_to_install(
    bases, tmp_path, monkeypatch, missing, command
):
    """A plain ``pip install mkdata`` has neither matplotlib nor scikit-image (they are in the dev
    extra): the synthetic evaluations say so in one line before any work, not in a traceback."""
    for name in [m for m in sys.modules if m.split(".")[0] == missing]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, missing, None)  # import raises ImportError
    package = {"matplotlib": "matplotlib", "skimage": "scikit-image"}[missing]
    out = tmp_path / "report.json"
    args = ["eval", command, "--bases", str(bases), "--pipeline", TINY, "-o", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == [
        "mkdata: error: the public-domain portraits (grace_hopper.jpg, astronaut.png) come with "
        f"matplotlib and scikit-image, and {package} is not installed: pip install matplotlib "
        "scikit-image"
    ], result.output
    assert not out.exists()


def test_eval_real_and_false_makeup_build_a_folder_first(bases, tmp_path):
    out = tmp_path / "real.json"
    result = runner.invoke(
        app, ["eval", "real", str(bases), "--pipeline", TINY, "--workers", "0", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert report["n"] == 1
    for row in ("coarse_no_specular", "coarse", "refined", "final"):
        assert 0 < report["summary"][f"{row}_rmse"]["median"] < 0.3
    assert report["summary"]["refined_rmse"]["median"] < report["summary"]["coarse_rmse"]["median"]
    dataset = tmp_path / "real-dataset"
    assert (dataset / "catalog").exists()
    out2 = tmp_path / "fm.json"
    result = runner.invoke(app, ["eval", "false-makeup", str(dataset), "-o", str(out2)])
    assert result.exit_code == 0, result.output
    fm = json.loads(out2.read_text())
    assert fm["n"] == 1 and fm["labels_used"].startswith("unknown")
    assert 0 <= fm["summary"]["false_makeup"]["median"] <= 1
    # options that only a folder's build takes are named when a built dataset is given
    result = runner.invoke(
        app, ["eval", "false-makeup", str(dataset), "-o", str(out2), "--limit", "5"]
    )
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())
    assert f"mkdata: warning: {dataset} is a built dataset: --limit applies only" in said
    assert json.loads(out2.read_text())["n"] == 1
    result = runner.invoke(app, ["eval", "real", str(tmp_path / "missing"), "-o", str(out)])
    assert result.exit_code == 2
